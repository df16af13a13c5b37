"""The quadrotor's reference from a 2D route and a DEM, and the return leg's clearance over
the rows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.guidance import (
    CanopyRow,
    CopterPhase,
    CopterReference,
    CopterReferenceSettings,
    Ground,
    GuidanceError,
    Waypoint,
    build_copter_reference,
    leg_clearance,
    terrain_ground,
)
from companion.guidance.synthetic import SyntheticVineyard, synthetic_vineyard
from mission_io.geo import LocalFrame
from mission_io.terrain import PARCEL_F_LAT_DEG, PARCEL_F_LON_DEG, ParcelFHillside


@pytest.fixture(scope="module")
def vineyard() -> SyntheticVineyard:
    return synthetic_vineyard()


@pytest.fixture(scope="module")
def reference(vineyard: SyntheticVineyard) -> CopterReference:
    return build_copter_reference(vineyard.route_ne_m, vineyard.ground, rows=vineyard.rows)


def _flat(height_m: float = 100.0) -> Ground:
    def ground(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        return np.full(np.shape(north_m), height_m)
    return ground


def test_takes_off_and_lands_at_home_at_rest(reference: CopterReference,
                                             vineyard: SyntheticVineyard) -> None:
    tr = reference.trajectory
    home = vineyard.route_ne_m[0]
    for k in (0, -1):
        np.testing.assert_allclose(tr.position_ned_m[k, :2], home, atol=1e-9)
        assert reference.height_m[k] == pytest.approx(reference.ground_m[k], abs=1e-6)
        np.testing.assert_allclose(tr.velocity_ned_m_s[k], 0.0, atol=1e-9)
    assert tr.position_ned_m[0, 2] == pytest.approx(0.0)  # home is the frame's origin
    takeoff = reference.phase_mask(CopterPhase.TAKEOFF)
    assert np.any(takeoff)
    assert np.max(np.abs(tr.position_ned_m[takeoff, :2] - home)) <= 1e-9  # straight up
    land = reference.phase_mask(CopterPhase.LAND)
    assert np.max(np.abs(tr.position_ned_m[land, :2] - home)) <= 1e-6
    # the landing slows down for the last metre
    low = land & (tr.height_agl_m < 0.9)
    assert np.max(np.abs(tr.velocity_ned_m_s[low, 2])) <= 0.3 + 1e-6


def test_lanes_at_height_above_the_terrain_and_speed(reference: CopterReference,
                                                     vineyard: SyntheticVineyard) -> None:
    tr = reference.trajectory
    lane = reference.phase_mask(CopterPhase.LANE)
    north = tr.position_ned_m[:, 0]
    between = lane & (north >= 0.0) & (north <= vineyard.row_length_m)
    assert np.count_nonzero(between) > 1000
    # the terrain ramp, densified to 2 cm, then smoothed: 1.5 m above the DEM within 3 cm
    assert np.max(np.abs(tr.height_agl_m[between] - 1.5)) <= 0.03
    speed = np.linalg.norm(tr.velocity_ned_m_s, axis=1)
    assert np.max(speed) <= 3.0 + 1e-6
    np.testing.assert_allclose(speed[between], 3.0, atol=0.01)  # 3 m/s along the slope
    # the lanes are where the route put them, mid-way between the rows
    lanes_e = vineyard.row_east_m[:-1] + 1.25
    assert np.max(np.min(np.abs(tr.position_ned_m[between, 1, None] - lanes_e[None]),
                         axis=1)) <= 1e-6
    assert len(reference.waypoints) > len(vineyard.route_ne_m)  # densified on the dome


def test_yaw_along_the_path_and_the_turns_within_limits(reference: CopterReference) -> None:
    tr = reference.trajectory
    s = CopterReferenceSettings()
    v = tr.velocity_ned_m_s
    horizontal = np.hypot(v[:, 0], v[:, 1])
    moving = horizontal > 0.5
    heading = np.arctan2(v[moving, 1], v[moving, 0])
    error = (tr.yaw_rad[moving] - heading + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(error)) <= math.radians(3.0)
    turn = reference.phase_mask(CopterPhase.TURN)
    a = tr.acceleration_ned_m_s2
    lateral = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(horizontal, 1e-9)
    assert np.max(lateral[turn & moving]) <= s.max_lateral_acceleration_m_s2 * 1.1
    assert np.max(np.linalg.norm(a, axis=1)) <= 2.5  # what a 15° tilt gives, with margin
    assert np.max(np.abs(tr.yaw_rate_rad_s)) <= 1.3


def test_return_is_a_straight_diagonal_at_three_metres(reference: CopterReference,
                                                       vineyard: SyntheticVineyard,
                                                       ) -> None:
    tr = reference.trajectory
    start, end = reference.return_leg
    route = vineyard.route_ne_m
    assert (start.north_m, start.east_m) == pytest.approx(tuple(route[-1]))
    assert (end.north_m, end.east_m) == pytest.approx(tuple(route[0]))
    g = vineyard.ground
    assert start.height_m - float(g(np.array(start.north_m), np.array(start.east_m))) == \
        pytest.approx(3.0)
    assert end.height_m - float(g(np.array(end.north_m), np.array(end.east_m))) == \
        pytest.approx(3.0)
    ret = reference.phase_mask(CopterPhase.RETURN)
    p = tr.position_ned_m[ret, :2]
    d = np.array([end.north_m - start.north_m, end.east_m - start.east_m])
    d /= np.linalg.norm(d)
    offset = p - np.array([start.north_m, start.east_m])
    assert np.max(np.abs(offset[:, 0] * d[1] - offset[:, 1] * d[0])) <= 1e-3  # on the line
    # it crosses the vineyard and clears every row it overflies
    c = reference.return_clearance
    assert c is not None and c.rows_overflown >= 2
    assert c.min_clearance_m >= CopterReferenceSettings().min_return_clearance_m
    assert reference.return_height_agl_m == 3.0  # no raise needed here


def test_the_return_height_is_raised_until_the_rows_are_cleared() -> None:
    """Canopy 2.6 m tall: at 3 m the return passes 0.4 m over it, short of the 1 m asked;
    the climb goes higher until it clears."""
    v = synthetic_vineyard(canopy_top_agl_m=2.6)
    (n0, e0), (n1, e1) = v.route_ne_m[-1], v.route_ne_m[0]
    low = leg_clearance(Waypoint(float(n0), float(e0), 0.0), Waypoint(float(n1), float(e1), 0.0),
                        v.rows, lambda n, e: v.ground(n, e) - 3.0)
    assert low.min_clearance_m < 1.0 and low.row_index is not None
    ref = build_copter_reference(v.route_ne_m, v.ground, rows=v.rows)
    assert ref.return_height_agl_m > 3.0
    assert ref.return_clearance is not None
    assert ref.return_clearance.min_clearance_m == pytest.approx(1.01, abs=1e-6)


def test_clearance_over_a_row_on_flat_ground() -> None:
    row = CanopyRow(np.array([[10.0, -5.0], [10.0, 5.0]]), np.array([1.8, 2.2]), 0.3)
    ground = _flat(100.0)
    leg = (Waypoint(0.0, 1.0, 103.0), Waypoint(20.0, 1.0, 103.0))
    c = leg_clearance(*leg, [row], ground)
    # over the row at east 1: the top interpolated along it, 1.8 + 0.6 × 0.4 = 2.04 m
    assert c.min_clearance_m == pytest.approx(3.0 - 2.04, abs=1e-6)
    assert c.row_clearance_m == pytest.approx(c.min_clearance_m)
    assert c.terrain_clearance_m == pytest.approx(3.0)
    assert (c.row_index, c.rows_overflown) == (0, 1)
    assert c.at_ne_m[0] == pytest.approx(10.0, abs=0.35)
    beside = leg_clearance(Waypoint(0.0, 6.0, 103.0), Waypoint(20.0, 6.0, 103.0), [row],
                           ground)  # past the row's end
    assert beside.row_clearance_m is None and beside.rows_overflown == 0
    assert beside.min_clearance_m == pytest.approx(3.0)


def test_a_reversal_is_turned_on_the_spot() -> None:
    route = np.array([[0.0, 0.0], [20.0, 0.0], [0.0, 0.3]])
    ref = build_copter_reference(route, _flat())
    tr = ref.trajectory
    speed = np.linalg.norm(tr.velocity_ned_m_s[:, :2], axis=1)
    at_corner = np.linalg.norm(tr.position_ned_m[:, :2] - [20.0, 0.0], axis=1) < 1e-6
    assert np.any(at_corner)
    assert np.max(speed[at_corner]) < 1e-3  # stopped (a central difference at the ends)
    turned = tr.yaw_rad[at_corner]
    assert abs(turned.max() - turned.min()) > math.radians(170)


@pytest.mark.parametrize(("route", "message"), [
    (np.array([[0.0, 0.0], [1.0, 1.0], [np.nan, 2.0]]), "route point 2"),
    (np.array([[0.0, 0.0], [0.0, 0.0]]), "two distinct points"),
    (np.zeros((3, 3)), "K × 2"),
])
def test_bad_routes_are_guidance_errors(route: np.ndarray, message: str) -> None:
    with pytest.raises(GuidanceError, match=message):
        build_copter_reference(route, _flat())


def test_bad_settings_are_guidance_errors() -> None:
    with pytest.raises(GuidanceError, match="speed_m_s"):
        CopterReferenceSettings(speed_m_s=0.0)


def test_terrain_ground_reads_a_mission_io_terrain() -> None:
    lat = sum(PARCEL_F_LAT_DEG) / 2
    lon = sum(PARCEL_F_LON_DEG) / 2
    frame = LocalFrame(lat, lon, 0.0)
    terrain = ParcelFHillside()
    ground = terrain_ground(terrain, frame)
    heights = ground(np.array([0.0, 30.0]), np.array([0.0, -20.0]))
    lat2, lon2 = frame.to_geodetic(30.0, -20.0)
    assert heights[0] == pytest.approx(terrain.height_m(lat, lon))
    assert heights[1] == pytest.approx(terrain.height_m(lat2, lon2))
