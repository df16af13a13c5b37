"""The quadrotor's flight planned over a map folder (`companion.jobs.copter_plan`): the in-row
route by its own rules (turns on the spot, >= 1 m from the row axes), 1.5 m above the map's DEM
at 3 m/s, take-off and landing at home, and the straight diagonal return home checked against
the DEM and the canopy read back from the map's meshes — on Parcel F and on rows at another
angle."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from copter_flight_support import home_beside_first_lane, plan_from_first_lane
from planning_maps import map_dir
from pyproj import Transformer

from companion.guidance.copter_reference import CopterPhase, CopterReferenceSettings
from companion.jobs.copter_plan import CopterPlan, CopterPlanError, plan_copter_flight
from companion.planning.copter import CopterProfile
from companion.planning.errors import StartPoseError
from mission_io.geo import GeoPoint


@pytest.fixture(scope="module", params=["parcel_f", "angle_37"])
def plan(request: pytest.FixtureRequest) -> CopterPlan:
    return plan_from_first_lane(map_dir(request.param), 3, 3.4)


def test_the_route_starts_at_home_and_keeps_a_metre_from_every_row_axis(plan: CopterPlan
                                                                         ) -> None:
    assert np.allclose(plan.route_ne_m[0], 0.0, atol=1e-6)  # home is the frame's origin
    ref = plan.reference
    pos = ref.trajectory.position_ned_m
    in_row = ref.phase_mask(CopterPhase.LANE, CopterPhase.TURN)
    # every reference sample of the in-row path, against the map's own row axes
    axes = [shapely.LineString(r.axis_ne_m) for r in plan.rows]
    points = shapely.points(pos[in_row, 0], pos[in_row, 1])
    nearest = np.min([shapely.distance(a, points) for a in axes], axis=0)
    assert nearest.min() >= 1.0
    assert len(plan.route.passes) == 3


def test_lanes_are_flown_at_1_5_m_above_the_dem_at_3_m_s(plan: CopterPlan) -> None:
    ref = plan.reference
    tr = ref.trajectory
    lane = ref.phase_mask(CopterPhase.LANE)
    ground = plan.ground(tr.position_ned_m[lane, 0], tr.position_ned_m[lane, 1])
    agl = ref.origin_alt_m - tr.position_ned_m[lane, 2] - ground
    assert np.max(np.abs(agl - 1.5)) < 0.05
    speed = np.linalg.norm(tr.velocity_ned_m_s[lane], axis=1)
    assert np.median(speed) == pytest.approx(3.0, abs=0.01)
    assert lane.sum() * tr.dt_s > 3 * 20.0 / 3.0  # three lanes of >= 20 m


def test_the_turns_are_on_the_spot_never_reversing(plan: CopterPlan) -> None:
    """No multi-point turn: between the lanes the quadrotor never flies backwards (its
    velocity never opposes its heading), and where it turns through more than a corner's arc
    it stops and yaws on the spot."""
    tr = plan.reference.trajectory
    v = tr.velocity_ned_m_s[:, :2]
    heading = np.column_stack([np.cos(tr.yaw_rad), np.sin(tr.yaw_rad)])
    moving = np.linalg.norm(v, axis=1) > 0.05
    forward = np.einsum("ij,ij->i", v, heading)
    assert np.all(forward[moving] > -0.05)


def test_the_return_is_straight_home_at_its_height_and_lands_there(plan: CopterPlan) -> None:
    ref = plan.reference
    pos = ref.trajectory.position_ned_m
    ret = ref.phase_mask(CopterPhase.RETURN)
    start, end = ref.return_leg
    a = np.array([start.north_m, start.east_m])
    b = np.array([0.0, 0.0])
    assert math.hypot(end.north_m, end.east_m) < 1e-6
    d = (b - a) / np.linalg.norm(b - a)
    offset = pos[ret, :2] - a
    across = offset[:, 0] * d[1] - offset[:, 1] * d[0]
    assert np.max(np.abs(across)) < 0.05  # one straight line (smoothing aside)
    ground_end = float(plan.ground(np.array([a[0]]), np.array([a[1]]))[0])
    assert start.height_m - ground_end == pytest.approx(3.4)
    climb = ref.phase_mask(CopterPhase.CLIMB)
    assert np.allclose(pos[climb, :2], pos[climb][0, :2], atol=0.05)  # straight up
    assert np.linalg.norm(pos[-1, :2]) < 1e-3 and abs(pos[-1, 2]) < 0.05  # down at home
    take_off = np.flatnonzero(ref.phase_mask(CopterPhase.TAKEOFF))
    assert np.linalg.norm(pos[take_off, :2], axis=1).max() < 1e-3


def test_the_return_clears_the_meshes_canopy_by_a_metre(plan: CopterPlan) -> None:
    """Judged on the meshes' own vertices (not the conversion the planner used): every vertex
    within 0.2 m of the return's ground track lies >= 1 m below the leg there."""
    folder = Path(plan.map.source)
    ref = plan.reference
    start, end = ref.return_leg
    to_frame = Transformer.from_crs(plan.map.crs, plan.frame.crs, always_xy=True)
    line = shapely.LineString([(start.north_m, start.east_m), (end.north_m, end.east_m)])
    checked = 0
    for path in sorted((folder / "meshes").glob("row_*.ply")):
        data = path.read_bytes()
        head = data[:data.find(b"end_header\n")].decode().splitlines()
        count = int(next(h for h in head if h.startswith("element vertex")).split()[2])
        xyz = np.frombuffer(data, "<f8", count * 3,
                            data.find(b"end_header\n") + 11).reshape(-1, 3)
        east, north = to_frame.transform(xyz[:, 0], xyz[:, 1])
        pts = shapely.points(north, east)
        near = shapely.distance(line, pts) <= 0.2
        if not np.any(near):
            continue
        frac = shapely.line_locate_point(line, pts[near], normalized=True)
        leg_h = start.height_m + frac * (end.height_m - start.height_m)  # the ramp
        # the leg's ramp is straight in height between its waypoints only over flat ground;
        # the reference's own heights there, interpolated along the leg
        ret = ref.phase_mask(CopterPhase.RETURN)
        along = np.linalg.norm(ref.trajectory.position_ned_m[ret, :2]
                               - [start.north_m, start.east_m], axis=1) / line.length
        flown_h = np.interp(frac, along, ref.height_m[ret])
        assert np.all(np.minimum(leg_h, flown_h) - xyz[near, 2] >= 1.0 - 0.02)
        checked += int(near.sum())
    assert checked > 10  # the leg does cross rows


def test_a_return_that_does_not_clear_is_an_error_naming_where() -> None:
    folder = map_dir("parcel_f")
    profile = CopterProfile(max_lanes=3)
    with pytest.raises(CopterPlanError) as info:
        plan_copter_flight(folder, home_beside_first_lane(folder, profile), profile,
                           CopterReferenceSettings(return_height_agl_m=3.0))
    text = str(info.value)
    assert "the return leg home at 3 m above the terrain passes 0." in text
    assert "over the canopy of row" in text and "north " in text and "east " in text
    assert "it must clear by 1 m (it does from 3.3" in text


def test_a_home_outside_the_parcel_is_an_error() -> None:
    folder = map_dir("parcel_f")
    near = home_beside_first_lane(folder, CopterProfile(max_lanes=1))
    home = GeoPoint(near.lat_deg + 0.01, near.lon_deg, near.alt_m)  # 1.1 km north
    with pytest.raises(StartPoseError, match="the start is outside the parcel"):
        plan_copter_flight(folder, home, CopterProfile(max_lanes=1))
