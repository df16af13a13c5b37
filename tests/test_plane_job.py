"""The plane's companion job end to end: `companion run --vehicle plane` flies the Parcel F
survey (`mission-io survey` at 150 m, 12 m/s, over the parcel-f hillside) against the `sitl`
plane in lockstep, both flavours (PX4 OFFBOARD + SET_ACTUATOR_CONTROL_TARGET, ArduPlane
MANUAL + RC_CHANNELS_OVERRIDE), with the TRMPC, judged on the SITL's own recording
(tests/plane_support.py).

Without wind: every lane flown, its photos where planned, height above the terrain, airspeed
and heading within ±10 % of their references on the lanes, the inputs within ±20 % of full
travel about the SITL plant's own trim, lane cross-track RMS < 5 m, no crash, exit 0; the
same at two lower heights (GSD 41 mm/px at 59 m, and 100 m: the paper's Fig. 12), PX4.

In the paper's ~1 m/s turbulence (the SITL's Dryden gusts, `--turbulence 1`: at 150 m their
slow part is a wind wandering 1-4 m/s over tens of seconds) what holds is asserted: the job
done, no crash, the height above the terrain within ±10 %, the airspeed averaged over 1 s
within ±10 %, the ground track along each lane within ±10 % (of a half turn), every photo
taken at the trigger distance. What does NOT hold there (measured, docs/control.md §10): the
cross-track RMS (5-11 m), the nose's heading against the lane (up to 40°: the crab, plus a
standing heading error of the MPC), the inputs against the SITL's trim (up to 125 % of ±20 %).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from plane_support import (
    JobRun,
    LaneJudged,
    Recording,
    fly_job,
    judge_lanes,
    metrics,
    photos_off_lanes,
    plan_parcel_f,
    read_recording,
)

HEIGHT_M = 150.0
TRIGGER_M = 15.0  # RedEdge at 150 m, 85 % front overlap (the survey's own numbers)
CASES = {
    "px4-calm": ("px4", ()),
    "ardupilot-calm": ("ardupilot", ()),
    "px4-turbulence": ("px4", ("--turbulence", "1")),
    "ardupilot-turbulence": ("ardupilot", ("--turbulence", "1")),
}
Flown = tuple[str, JobRun, Recording]


@pytest.fixture(scope="module")
def parcel_f_150(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return plan_parcel_f(tmp_path_factory.mktemp("plan"), "--height-m", str(HEIGHT_M))


@pytest.fixture(scope="module", params=list(CASES))
def flown(request: pytest.FixtureRequest, parcel_f_150: Path,
          tmp_path_factory: pytest.TempPathFactory) -> Flown:
    autopilot, sitl_args = CASES[request.param]
    run = fly_job(parcel_f_150, tmp_path_factory.mktemp(request.param) / "out", autopilot,
                  sitl_args=sitl_args)
    return request.param, run, read_recording(run)


def test_the_job_ends_done_and_in_the_autopilots_hands(flown: Flown) -> None:
    _, run, rec = flown
    assert run.status == 0, run.stderr
    assert "companion run: done: survey flown; landed and disarmed" in run.stdout
    assert not any(t.startswith("CRASH") for t in rec.texts), rec.texts
    m = metrics(run)
    survey = m["survey"]
    assert survey["controller"] == "trmpc"
    assert survey["takeover_route_index"] == 1  # on the first lane's run-in
    assert survey["handback_s"] > survey["takeover_s"]
    # lockstep throughout: every state answered, none lost
    assert m["states"]["received"] == m["states"]["answered"] > 5000
    assert m["misses"] == {"superseded": 0, "gaps": 0}
    for name in ("run.tlog", "telemetry.csv", "metrics.json", "track_3d.png",
                 "references.png", "inputs.png"):
        assert (run.out / name).stat().st_size > 0, name


def test_every_lane_within_the_bounds(flown: Flown) -> None:
    case, run, rec = flown
    lanes = judge_lanes(run, rec, HEIGHT_M)
    assert len(lanes) == 2
    calm = case.endswith("calm")
    for k, lane in enumerate(lanes):
        print(f"{case} lane {k}: {lane.describe()}")
        assert lane.height_ratio <= 0.1  # height above the terrain within ±10 % of 150 m
        assert lane.mean_airspeed_ratio <= 0.1  # within ±10 % of 12 m/s
        assert lane.course_ratio <= 0.1  # along the lane within ±10 % of a half turn
        if calm:
            assert lane.covered_m >= lane.length_m - 3.0  # the whole stretch, along it
            assert lane.rms_cross_track_m < 5.0
            assert lane.airspeed_ratio <= 0.1  # every sample
            assert lane.heading_ratio <= 0.1  # the nose too: no wind, no crab
            assert max(lane.input_ratio) <= 1.0  # within ±20 % of travel about the trim


def test_photos_where_planned(flown: Flown) -> None:
    case, run, rec = flown
    lanes = judge_lanes(run, rec, HEIGHT_M)
    # one photo at each camera-on waypoint and one every trigger distance of ground to the
    # stretch's end: 10 per 142 m stretch
    assert len(rec.photos) == sum(math.floor(lane.length_m / TRIGGER_M) + 1 for lane in lanes)
    if not case.endswith("calm"):
        return  # in turbulence the track (and the photos) stray off the line: see above
    check_photos(run, rec, lanes, TRIGGER_M)


def check_photos(run: JobRun, rec: Recording, lanes: list[LaneJudged], trigger_m: float
                 ) -> None:
    for k, lane in enumerate(lanes):
        assert abs(lane.photo_start_m) < 2.0, k  # at the camera-on waypoint
        assert lane.photo_spacing_m[0] >= trigger_m - 1.0, k
        assert lane.photo_spacing_m[1] <= trigger_m + 1.0, k
        assert lane.photo_end_gap_m < trigger_m + 1.0, k  # to the end of the stretch
        # (photos are by ground distance along the track: a wavering track may take one
        # photo fewer than the straight line would)
        assert lane.photos >= math.floor(lane.length_m / trigger_m), k
    assert photos_off_lanes(run, rec) == 0


# the paper's Fig. 12: lower heights (GSD 41 mm/px, and one between), PX4, no wind; at
# 12 m/s 85 % front overlap needs a faster trigger there (the survey says how fast)
LOWER = {"gsd-41mm": (("--gsd-m", "0.041", "--trigger-hz", "3"), 59.04, 5.904, 5),
         "height-100m": (("--height-m", "100", "--trigger-hz", "2"), 100.0, 10.0, 3)}


@pytest.fixture(scope="module", params=list(LOWER))
def lower(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
          ) -> tuple[str, JobRun, Recording]:
    args = LOWER[request.param][0]
    tmp = tmp_path_factory.mktemp(request.param)
    run = fly_job(plan_parcel_f(tmp, *args), tmp / "out", "px4")
    return request.param, run, read_recording(run)


def test_lower_heights(lower: tuple[str, JobRun, Recording]) -> None:
    case, run, rec = lower
    _, height_m, trigger_m, lanes_planned = LOWER[case]
    assert run.status == 0, run.stderr
    assert not any(t.startswith("CRASH") for t in rec.texts), rec.texts
    lanes = judge_lanes(run, rec, height_m)
    assert len(lanes) == lanes_planned
    for k, lane in enumerate(lanes):
        print(f"{case} lane {k}: {lane.describe()}")
        assert lane.covered_m >= lane.length_m - 3.0
        assert lane.rms_cross_track_m < 5.0
        assert lane.height_ratio <= 0.1  # ±10 % of 59 m is ±5.9 m
        assert lane.airspeed_ratio <= 0.1
        assert lane.heading_ratio <= 0.1
        assert max(lane.input_ratio) <= 1.0
    check_photos(run, rec, lanes, trigger_m)


# TRMPC vs plain MPC, same wind, same mismatch: the SITL plane 10 % heavier with 10 % less of
# every aerodynamic coefficient, in 1 m/s turbulence (docs/control.md §10 has 3 m/s too)
MISMATCH = ("--turbulence", "1", "--param", "SIM_MASS_SCALE=1.1", "--param",
            "SIM_AERO_SCALE=0.9")


@pytest.fixture(scope="module", params=["trmpc", "mpc"])
def mismatched(request: pytest.FixtureRequest, parcel_f_150: Path,
               tmp_path_factory: pytest.TempPathFactory) -> tuple[str, JobRun, Recording]:
    run = fly_job(parcel_f_150, tmp_path_factory.mktemp(f"heavy-{request.param}") / "out",
                  "px4", request.param, sitl_args=MISMATCH)
    return request.param, run, read_recording(run)


def test_on_a_mismatched_plant_the_tube_flies_on_where_the_plain_mpc_crashes(
        mismatched: tuple[str, JobRun, Recording]) -> None:
    controller, run, rec = mismatched
    crashed = any(t.startswith("CRASH") for t in rec.texts)
    m = metrics(run)
    print(controller, run.stderr.strip().splitlines()[-1:], rec.texts,
          m["survey"]["fallbacks"], m["survey"].get("whole_survey", {}).get("fallback_steps"))
    if controller == "trmpc":
        assert run.status == 0 and not crashed, run.stderr
        for lane in judge_lanes(run, rec, HEIGHT_M):
            assert lane.height_ratio <= 0.1  # within its ±10 % height bound throughout
    else:
        # its QPs infeasible on most steps; its fallback, the shifted plan open loop, does
        # not bring it back: it sinks into the hillside under the companion's control
        assert run.status == 1 and crashed
        assert "disarmed during the survey" in run.stderr
