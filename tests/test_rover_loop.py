"""The 4WS rover's closed loop: `companion run --vehicle rover4ws` against the `sitl` rover in
lockstep (two processes, seeded), judged on the SITL's own recorded .tlog (`sitl --record`,
read with pymavlink; `rover_loop_support`), not on what the controller believes.

- Parcel F (the synthetic cloud at 100 points/m^2, `companion map synth` + `map build`, built
  once per session), ArduPilot: from a standstill at the mouth of lane 0 facing north, the
  route planned from there, its first two lanes and the headland turn between them (the
  paper's Fig. 18): exit 0, both lanes driven; the 1.5 x 1.0 m footprint never touches a
  row's canopy nor leaves the parcel; cross-track error on the lanes < 0.10 m RMS; steering
  within +-23 deg and 2 rad/s; the wheels within 8 rad/s; back in HOLD; the companion's own
  outputs (metrics, telemetry in the map's CRS, pictures, the route it planned) agree with
  the SITL's record, which tests the map CRS <-> local NED conversion end to end.
- Slip (the SITL's SLIP_FL..RR NAMED_VALUE_FLOATs): the same route driven again with every
  wheel at the CoG speed (`--controller equal-wheels`); the QP's slip far below it in the
  turn, and within eps between the wheels on the lanes.
- Other layouts the map builder handles, planned and driven the same way (rows at 37 deg, a
  1.8 m spacing, curved rows; PX4 on the curved one), from a standstill at lane 0's mouth in
  the start headland facing into it: the planner and controller are not tuned to Parcel F.
- The whole Parcel F route: `COMPANION_FULL_PARCEL=1` (not in CI: ~30 min of vehicle time).
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from field_support import into_lane_deg, mouth
from numpy.typing import NDArray
from planning_maps import map_dir as layout_map
from rover_loop_support import (
    Run,
    SitlRecord,
    Track,
    build_map,
    footprint_clearance,
    lane_errors,
    map_track,
    read_record,
    run_rover,
    steering_settled,
)

from companion.planning.mapdata import load_map
from companion.rover4ws import RoverGeometry
from mission_io.modes import Flavour, VehicleKind, mode_table

G = RoverGeometry()
FloatArray = NDArray[np.float64]
EPS = 5e-3  # the wheel QP's slip tolerance (WheelQpSettings.slip_tolerance)


@pytest.fixture(scope="session")
def parcel_f(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_map(tmp_path_factory.mktemp("parcel_f"), ["--density", "100", "--seed", "1"])


class Judged:
    """One run and what the SITL recorded of it, in the map's CRS."""

    def __init__(self, run: Run, map_dir: Path, lanes: int | None,
                 autopilot: str = "ardupilot") -> None:
        self.run = run
        self.autopilot = autopilot
        assert (run.out / "metrics.json").exists(), run.stderr
        self.metrics: dict[str, Any] = json.loads((run.out / "metrics.json").read_text())
        route_dir = run.out / "route"
        assert route_dir.is_dir(), f"exit {run.status}, planned no route: {run.stderr}"
        self.map = load_map(map_dir)
        assert self.map.crs is not None
        self.record: SitlRecord = read_record(run.tlog)
        self.track: Track = map_track(self.record, self.map.crs)
        self.route: dict[str, Any] = json.loads((route_dir / "route.json").read_text())
        self.lanes = lane_errors(self.route, self.track, lanes)

    def assert_drove_cleanly(self, lanes: int) -> None:
        """Exit 0; every lane reached end to end within 0.10 m RMS; the footprint off the
        rows and inside the parcel; steering and wheels within their limits."""
        run = self.run
        assert run.status == 0, run.stderr
        assert f"done: {lanes} lane(s) driven" in run.stdout
        assert len(self.lanes) == lanes
        for lane in self.lanes:
            assert lane.reached_end, lane
            assert lane.samples > 200, lane
            assert lane.rms_m < 0.10, lane
        rows = footprint_clearance(self.map, self.track, "row")
        outside = footprint_clearance(self.map, self.track, "outside")
        assert rows.min() > 0.0, f"the footprint touched a row: {rows.min():.3f} m"
        assert outside.min() > 0.0, f"the footprint left the parcel: {outside.min():.3f} m"
        act = self.record.actuators
        moving = act[act[:, 0] >= self._commanding_s()]
        assert np.abs(moving[:, 1:3]).max() <= G.max_steer_rad + 1e-6
        rate = np.abs(np.diff(moving[:, 1:3], axis=0)) / np.diff(moving[:, 0])[:, None]
        assert rate.max() <= G.max_steer_rate_rad_s * (1 + 1e-6)
        assert np.abs(moving[:, 3:7]).max() <= G.max_wheel_speed_rad_s + 1e-6
        assert self.record.commands_received > 1000
        # the route's mission went to the autopilot: the file's items but its header line,
        # and for PX4 but home too (PX4 takes no home item)
        mission = (run.out / "route" / "route.waypoints").read_text().splitlines()
        expected = len(mission) - (2 if self.autopilot == "px4" else 1)
        assert self.record.mission_counts == [expected]

    def _commanding_s(self) -> float:
        return float(self.metrics["rover"]["job"]["commanding_s"])

    def final_mode(self) -> int:
        return self.record.modes[-1][1]


@pytest.fixture(scope="module")
def fig18(parcel_f: Path, tmp_path_factory: pytest.TempPathFactory) -> Judged:
    vmap = load_map(parcel_f)
    out = tmp_path_factory.mktemp("fig18") / "out"
    run = run_rover(parcel_f, out, mouth(vmap, 0, "end"), args=("--lanes", "2"))
    return Judged(run, parcel_f, 2)


def test_fig18_two_lanes_and_a_headland_turn(fig18: Judged) -> None:
    fig18.assert_drove_cleanly(2)
    route = fig18.route
    assert route["start"]["source"] == "given"  # planned from where the rover stood
    kinds = [s["kind"] for s in route["segments"]]
    # from the mouth facing north: a transit onto the first lane, the lane, the turn, the lane
    first_two = kinds[:kinds.index("lane", kinds.index("lane") + 1) + 1]
    assert first_two.count("lane") == 2 and "turn" in first_two
    hold = mode_table(Flavour.ARDUPILOT, VehicleKind.ROVER4WS).number("HOLD")
    assert fig18.final_mode() == hold


def test_fig18_the_companion_measured_what_the_sitl_recorded(fig18: Judged) -> None:
    """metrics.json's lane errors and clearances are the SITL's, and telemetry.csv's map
    coordinates are the SITL's ODOMETRY converted independently (lat/lon, pyproj): the map CRS
    <-> local NED conversion, end to end, to the CSV's 0.1 mm."""
    rover = fig18.metrics["rover"]
    lanes = [s for s in rover["cross_track_m"]["segments"] if s["kind"] == "lane"]
    for mine, judged in zip(lanes, fig18.lanes, strict=True):
        assert mine["cross_track_m"]["rms"] == pytest.approx(judged.rms_m, abs=2e-3)
    rows = footprint_clearance(fig18.map, fig18.track, "row")
    assert rover["clearance"]["rows"]["min_clearance_m"] == pytest.approx(rows.min(), abs=5e-3)
    assert (rover["lanes"]["driven"], rover["lanes"]["of"]) == (2, 2)
    with open(fig18.run.out / "telemetry.csv", newline="") as f:
        rows_csv = list(csv.DictReader(f))
    assert len(rows_csv) == fig18.metrics["states"]["commanded"]
    t = np.array([float(r["time_s"]) for r in rows_csv])
    x = np.array([float(r["x_m"]) for r in rows_csv])
    y = np.array([float(r["y_m"]) for r in rows_csv])
    k = np.searchsorted(fig18.track.t_s, t - 1e-7)
    assert np.abs(fig18.track.t_s[k] - t).max() < 1e-6  # every step is a recorded state
    assert np.abs(fig18.track.x_m[k] - x).max() < 2e-4
    assert np.abs(fig18.track.y_m[k] - y).max() < 2e-4
    names = sorted(p.name for p in fig18.run.out.iterdir())
    assert names == ["metrics.json", "route", "run.tlog", "states.png", "steering.png",
                     "telemetry.csv", "track.png", "wheels.png"]
    assert sorted(p.name for p in (fig18.run.out / "route").iterdir()) == [
        "route.geojson", "route.json", "route.png", "route.waypoints"]
    steps = rover["controller_step_us"]
    assert steps["steps"] == len(rows_csv) and steps["cpu"]["median"] > 0.0


def test_slip_far_below_equal_wheel_speeds(fig18: Judged, parcel_f: Path,
                                           tmp_path_factory: pytest.TempPathFactory) -> None:
    """The same route (its route folder), every wheel at the CoG speed: in the headland turn the
    QP's wheels slip a small fraction of what equal speeds do (the rover climbs and crosses a
    24 % slope there, so the QP's slip is not 0: that part is traction and the crab); on the
    lanes, with the steering settled, the wheels agree within eps of each other."""
    qp = fig18.record.slip
    assert len(qp) > 1000, "the SITL published no SLIP_FL..RR"
    out = tmp_path_factory.mktemp("equal") / "out"
    vmap = load_map(parcel_f)
    equal_run = run_rover(parcel_f, out, mouth(vmap, 0, "end"),
                          args=("--lanes", "2", "--route", str(fig18.run.out / "route"),
                                "--controller", "equal-wheels"))
    assert equal_run.status in (0, 1), equal_run.stderr  # it may well lose the lane
    equal = read_record(equal_run.tlog)

    def turning(record: SitlRecord) -> np.ndarray:
        s = record.slip
        act = record.actuators
        k = np.clip(np.searchsorted(act[:, 0], s[:, 0]) - 1, 0, len(act) - 1)
        return np.asarray(np.abs(s[np.abs(act[k, 1]) > math.radians(5.0), 1:]).max(axis=1))

    ours, theirs = turning(fig18.record), turning(equal)
    assert len(ours) > 100 and len(theirs) > 100
    assert np.median(theirs) > 5.0 * np.median(ours)
    # lanes, steering settled over 0.5 s: each wheel against the mean within eps; and on
    # Parcel F's lanes (along the contour: no climbing) the slip itself
    wheels = lane_slip(fig18.record)
    assert len(wheels) > 500
    differential = np.abs(wheels - wheels.mean(axis=1, keepdims=True)).max(axis=1)
    assert differential.max() <= EPS
    assert np.median(np.abs(wheels).max(axis=1)) <= EPS


def lane_slip(record: SitlRecord) -> FloatArray:
    """The SITL's four slip ratios (rows: fl fr rl rr) where the rover drove straight on (both
    axles within 5 deg of straight, the wheels above 2 rad/s) with the steering settled (it
    moved less than 0.5 deg over the 0.5 s before)."""
    s, act = record.slip, record.actuators
    k = np.clip(np.searchsorted(act[:, 0], s[:, 0]) - 1, 0, len(act) - 1)
    straight = ((np.abs(act[k, 1:3]) < math.radians(5.0)).all(axis=1)
                & steering_settled(act, s[:, 0]) & (np.abs(act[k, 3:7]).min(axis=1) > 2.0))
    return np.asarray(s[straight, 1:], float)


@pytest.mark.parametrize(("layout", "autopilot"), [("angle_37", "ardupilot"),
                                                   ("spacing_1_8", "ardupilot"),
                                                   ("curved", "px4")])
def test_other_layouts(layout: str, autopilot: str, tmp_path: Path) -> None:
    folder = layout_map(layout)
    vmap = load_map(folder)
    run = run_rover(folder, tmp_path / "out", mouth(vmap, 0, "start"),
                    heading_deg=into_lane_deg(vmap, 0, "start"), autopilot=autopilot,
                    args=("--lanes", "2"))
    judged = Judged(run, folder, 2, autopilot)
    judged.assert_drove_cleanly(2)
    # the wheels agree within eps on the lanes (where these lanes climb, the slip itself is
    # the ~3 % traction takes, the same at every wheel)
    wheels = lane_slip(judged.record)
    assert len(wheels) > 300
    assert np.abs(wheels - wheels.mean(axis=1, keepdims=True)).max() <= EPS
    hold = mode_table(Flavour(autopilot), VehicleKind.ROVER4WS).number(
        "AUTO.LOITER" if autopilot == "px4" else "HOLD")
    assert judged.final_mode() == hold


@pytest.mark.skipif(os.environ.get("COMPANION_FULL_PARCEL") != "1",
                    reason="the whole Parcel F route (~30 min of vehicle time): "
                           "COMPANION_FULL_PARCEL=1")
def test_the_whole_parcel(parcel_f: Path, tmp_path: Path) -> None:
    vmap = load_map(parcel_f)
    run = run_rover(parcel_f, tmp_path / "out", mouth(vmap, 0, "end"), timeout_s=3600.0)
    lanes = len(vmap.lanes)
    judged = Judged(run, parcel_f, None)
    judged.assert_drove_cleanly(lanes)


def test_put_down_facing_75_deg_off_a_narrow_lane(tmp_path: Path) -> None:
    """Standing at the mouth of a 1.8 m-spacing lane facing 75 deg (clockwise) off it, where
    the route once could not be planned (exit 1): the rover turns onto the lane in the
    headland and drives two lanes cleanly, judged on the SITL's record."""
    folder = layout_map("spacing_1_8")
    vmap = load_map(folder)
    run = run_rover(folder, tmp_path / "out", mouth(vmap, 0, "start"),
                    heading_deg=(into_lane_deg(vmap, 0, "start") + 75.0) % 360.0,
                    args=("--lanes", "2"))
    judged = Judged(run, folder, 2)
    judged.assert_drove_cleanly(2)
    assert judged.route["segments"][0]["kind"] == "transit"
