"""The quadrotor's in-row flight in wind on a plant its model does not know, closed loop:
`companion run --vehicle copter --map` against `sitl --vehicle copter --lockstep` with a steady
wind (`--wind`), Dryden turbulence and the SITL's plant 10 % heavier with 10 % less drag
(`--param SIM_MASS_SCALE=1.1 --param SIM_AERO_SCALE=0.9`), judged on the SITL's own recorded
.tlog (pymavlink).

The failure this guards (docs/control_copter.md §11): on curved rows in a 3 m/s crosswind
every MPC step fell back to the relaxed QP from the take-off and the vehicle crashed ≈ 2 s
after OFFBOARD — the reference started at the first leg's heading, 157° off the yaw the
vehicle stood on, and the model's heading frame was the reference's, so the tilt that holds
against the wind had the wrong sign. Each case flies few lanes (CI cost): the curved block's
first two, Parcel F's first, with the issue's bounds (issue 10, "Closed loop"): 1.5 m ± 0.15 m
above the DEM and 3 m/s ± 10 % on the lanes, ≥ 1 m from the row axes below canopy top + 1 m,
the wrench within its limits, landed within 0.5 m of home; and the full QP (no fallback) from
the hand-over through the take-off.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from copter_flight_support import SITL_HOME_YAW_RAD, Flight, SitlTrack, fly, sitl_track
from planning_maps import map_dir

from companion.control.copter_metrics import CopterFlightMetrics, flight_metrics
from companion.control.copter_mpc import CopterPlanSource, design_copter
from companion.guidance.copter_reference import CopterPhase

MISMATCH = (("SIM_MASS_SCALE", 1.1), ("SIM_AERO_SCALE", 0.9))

# (map, lanes, mean wind m/s, wind from deg (across the rows), turbulence m/s, seed)
CASES = {
    # the curved block's rows run along 15°: the wind across them, steady
    "curved-3ms-crosswind": ("curved", 2, 3.0, 105.0, 0.0, 11),
    # Parcel F's along 104°: across them, with gusts of 1 m/s (sigma)
    "parcel_f-3ms-turbulence-1ms": ("parcel_f", 1, 3.0, 194.0, 1.0, 12),
}

Flown = tuple[Flight, SitlTrack, CopterFlightMetrics]


@pytest.fixture(scope="module", params=list(CASES))
def flown(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Flown:
    name, lanes, wind, wind_from, turbulence, seed = CASES[request.param]
    out = tmp_path_factory.mktemp("copter-wind") / request.param
    flight = fly(map_dir(name), out, "px4", lanes, wind_m_s=wind, wind_from_deg=wind_from,
                 turbulence_m_s=turbulence, seed=seed, sitl_params=MISMATCH)
    assert flight.status == 0, flight.stderr
    track = sitl_track(flight)
    plan = flight.plan
    metrics = flight_metrics(track.states, track.inputs, track.reference_index,
                             plan.reference, plan.rows, plan.ground, design_copter())
    return flight, track, metrics


def _phase(flight: Flight, track: SitlTrack) -> np.ndarray:
    reference = flight.plan.reference
    return np.asarray(reference.phase[np.clip(track.reference_index, 0,
                                              reference.phase.size - 1)])


def test_the_hand_over_starts_inside_the_constraints_and_stays_on_the_full_qp(
        flown: Flown) -> None:
    flight, track, _ = flown
    steps = np.load(flight.out / "flight.npz")
    plans = steps["plan_source"]
    qp = list(CopterPlanSource).index(CopterPlanSource.QP)
    # the companion's reference (as it recorded it) starts at the yaw the vehicle stood on,
    # and is the one these tests judge the track against (to the home's resolution in
    # HOME_POSITION: 1e-7 degree, about a centimetre)
    first = float(steps["reference_yaw_rad"][0])
    assert abs(math.remainder(first - SITL_HOME_YAW_RAD, 2 * math.pi)) < 1e-6
    assert np.allclose(steps["reference_position_ned_m"],
                       flight.plan.reference.trajectory.position_ned_m, atol=0.02)
    assert abs(math.remainder(track.states[0, 8] - first, 2 * math.pi)) < math.radians(2.0)
    # the QP with every constraint from the hand-over on (before the fix: the relaxed QP
    # from the first step, then the crash): its first second all of it, and all but a few
    # steps to the first lane (a gust of the 1 m/s turbulence in the climb may push a step
    # out of the constraints; which one depends on when OFFBOARD began, so on the load)
    phase = _phase(flight, track)
    first_lane = int(np.argmax(phase == int(CopterPhase.LANE)))
    assert np.count_nonzero(phase[:first_lane] == int(CopterPhase.TAKEOFF)) > 50
    assert np.all(plans[:50] == qp)
    assert np.mean(plans[:first_lane] != qp) <= 0.05
    # and on all but a few steps of the flight (where a lane ends into its turn)
    assert np.mean(plans != qp) <= 0.03
    assert flight.metrics["flight"]["fallbacks"] == int(np.sum(plans != qp))


def test_it_flies_every_lane_at_1_5_m_above_the_terrain_and_3_m_s(flown: Flown) -> None:
    flight, track, m = flown
    lanes = len(flight.plan.route.passes)
    assert m.lane_steps * 0.02 > 0.8 * lanes * 30.0 / 3.0  # every lane (rows >= 30 m)
    assert m.lane_height_error_max_m <= 0.15
    assert m.lane_speed_min_m_s >= 2.7 and m.lane_speed_max_m_s <= 3.3
    # the height above the DEM itself beside the rows (the SITL's positions)
    plan = flight.plan
    lane = _phase(flight, track) == int(CopterPhase.LANE)
    n, e, d = track.states[lane, 0], track.states[lane, 1], track.states[lane, 2]
    agl = plan.reference.origin_alt_m - d - plan.ground(n, e)
    beside = np.zeros(n.size, dtype=bool)
    for row in plan.rows:
        dist, _, along = row.project(n, e)
        beside |= along & (dist <= 1.5)
    assert np.count_nonzero(beside) > 500
    assert np.max(np.abs(agl[beside] - 1.5)) <= 0.15


def test_clear_of_the_rows_within_the_limits_and_landed_at_home(flown: Flown) -> None:
    flight, track, m = flown
    assert m.min_row_distance_m >= 1.0
    assert m.return_min_clearance_m is not None and m.return_min_clearance_m >= 1.0
    assert m.input_limit_ratio_max <= 1.0 + 1e-9
    design = design_copter()
    assert m.motor_thrust_min_n >= design.params.min_thrust_per_motor_n - 1e-6
    assert m.motor_thrust_max_n <= design.params.max_thrust_per_motor_n + 1e-6
    controls = np.array([s.controls[:4] for s in track.setpoints])
    assert controls.shape[0] > 2000 and np.all(np.abs(controls) <= 1.0)
    assert "back home and landed" in flight.stdout and "disarmed" in flight.stdout
    assert flight.metrics["mode_changes"][-1]["armed"] is False
    last = track.all_states[-1]  # the SITL's last state: on the ground at home, upright
    assert np.hypot(last[0], last[1]) <= 0.5 and abs(last[2]) < 0.2
    assert abs(last[6]) < math.radians(10.0) and abs(last[7]) < math.radians(10.0)
    assert m.landing_distance_m <= 0.5
