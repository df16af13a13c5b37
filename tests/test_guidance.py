"""Waypoint guidance (Capello et al. 2013) and the terrain ramp (paper Eq. 1-7): hand-computed
cases, phase switching, and a kinematic vehicle flown through routes with and without wind."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.guidance import (
    GuidanceError,
    GuidanceSettings,
    Phase,
    Waypoint,
    WaypointGuidance,
    cross_track_m,
    ramp_height_m,
)
from companion.guidance.route import route_from_mission
from companion.guidance.waypoints import cte_bound, wrap_pi
from mission_io.geo import GeoPoint, ned_from_geodetic
from mission_io.mission import Mission, MissionItem

coord = st.floats(-2000.0, 2000.0)


def test_cross_track_of_known_points() -> None:
    north_leg = (Waypoint(0, 0, 0), Waypoint(100, 0, 0))
    assert cross_track_m(*north_leg, 50.0, 10.0) == pytest.approx(10.0)  # east of a north leg
    assert cross_track_m(*north_leg, 50.0, -4.0) == pytest.approx(-4.0)
    east_leg = (Waypoint(0, 0, 0), Waypoint(0, 100, 0))  # m = dE/dN is infinite here
    assert cross_track_m(*east_leg, -3.0, 20.0) == pytest.approx(3.0)  # south = right of east
    diagonal = (Waypoint(0, 0, 0), Waypoint(100, 100, 0))
    assert cross_track_m(*diagonal, 0.0, 10.0) == pytest.approx(10.0 / math.sqrt(2.0))


@given(coord, coord, coord, coord, coord, coord)
def test_cross_track_is_the_papers_eq_1_2(n_i: float, e_i: float, n_j: float, e_j: float,
                                          n: float, e: float) -> None:
    if abs(n_j - n_i) < 1.0:
        return  # Eq. 2's slope m = dE/dN needs a leg that is not east-west
    m = (e_j - e_i) / (n_j - n_i)  # Eq. 2
    paper = abs(e - m * n - (e_i - m * n_i)) / math.sqrt(m * m + 1.0)  # Eq. 1
    ours = cross_track_m(Waypoint(n_i, e_i, 0), Waypoint(n_j, e_j, 0), n, e)
    assert abs(ours) == pytest.approx(paper, rel=1e-9, abs=1e-6)


def test_ramp_between_waypoint_heights() -> None:
    start, end = Waypoint(0, 0, 100.0), Waypoint(120, 160, 110.0)  # 200 m apart
    assert ramp_height_m(start, end, 0.0, 0.0) == pytest.approx(100.0)
    assert ramp_height_m(start, end, 30.0, 40.0) == pytest.approx(102.5)  # d = 50 m
    assert ramp_height_m(start, end, 120.0, 160.0) == pytest.approx(110.0)
    assert ramp_height_m(start, end, 240.0, 320.0) == pytest.approx(110.0)  # held at the end


def test_cte_bound_shrinks_towards_the_end_of_the_leg() -> None:
    s = GuidanceSettings(cte_bound_m=4.0, min_cte_bound_m=1.0)
    assert cte_bound(s, 1.0) == 4.0
    assert cte_bound(s, 0.5) == 2.0
    assert cte_bound(s, 0.1) == 1.0
    assert cte_bound(s, -0.3) == 1.0


def test_turn_rate_limit_is_a_coordinated_turn_at_the_bank_limit() -> None:
    s = GuidanceSettings(speed_m_s=12.0, max_bank_rad=math.radians(30.0))
    assert s.turn_rate_rad_s == pytest.approx(9.80665 * math.tan(math.radians(30.0)) / 12.0)


@pytest.mark.parametrize("kwargs", [{"speed_m_s": 0.0}, {"acceptance_radius_m": -1.0},
                                    {"max_bank_rad": 2.0}, {"min_cte_bound_m": 9.0},
                                    {"lookahead_m": math.nan}])
def test_settings_are_validated(kwargs: dict[str, float]) -> None:
    with pytest.raises(GuidanceError):
        GuidanceSettings(**kwargs)


def test_needs_waypoints_and_finite_ones() -> None:
    with pytest.raises(GuidanceError):
        WaypointGuidance([])
    with pytest.raises(GuidanceError):
        Waypoint(math.nan, 0.0, 0.0)


class Kinematic:
    """A point that flies at its airspeed along its heading, plus wind; the heading follows
    the reference with a first-order lag and a turn-rate limit (a stand-in autopilot)."""

    def __init__(self, north_m: float, east_m: float, yaw_rad: float, speed_m_s: float,
                 wind_ne_m_s: tuple[float, float] = (0.0, 0.0)) -> None:
        self.north_m, self.east_m, self.yaw_rad = north_m, east_m, yaw_rad
        self.speed_m_s = speed_m_s
        self.wind = wind_ne_m_s

    def step(self, yaw_ref_rad: float, max_rate_rad_s: float, dt_s: float) -> None:
        rate = max(-max_rate_rad_s, min(max_rate_rad_s, 2.0 * wrap_pi(yaw_ref_rad - self.yaw_rad)))
        self.yaw_rad = wrap_pi(self.yaw_rad + rate * dt_s)
        self.north_m += (self.speed_m_s * math.cos(self.yaw_rad) + self.wind[0]) * dt_s
        self.east_m += (self.speed_m_s * math.sin(self.yaw_rad) + self.wind[1]) * dt_s

    @property
    def course_rad(self) -> float:
        return math.atan2(self.speed_m_s * math.sin(self.yaw_rad) + self.wind[1],
                          self.speed_m_s * math.cos(self.yaw_rad) + self.wind[0])


def fly(guidance: WaypointGuidance, vehicle: Kinematic, dt_s: float = 0.02,
        max_s: float = 600.0, with_course: bool = True
        ) -> list[tuple[float, float, float, Phase, int, float, float]]:
    """(north, east, yaw_ref, phase, target, cte, h_ref) per step until guidance is done."""
    track = []
    rate = guidance.settings.turn_rate_rad_s * 1.2
    for _ in range(int(max_s / dt_s)):
        ref = guidance.update(vehicle.north_m, vehicle.east_m, vehicle.yaw_rad, dt_s,
                              vehicle.course_rad if with_course else None)
        track.append((vehicle.north_m, vehicle.east_m, ref.yaw_rad, ref.phase, ref.target,
                      ref.cross_track_m, ref.height_m))
        if ref.phase is Phase.DONE:
            return track
        vehicle.step(ref.yaw_rad, rate, dt_s)
    raise AssertionError("guidance never finished the route")


SNAKE = [Waypoint(0, 0, 100), Waypoint(600, 0, 120), Waypoint(600, 150, 120),
         Waypoint(0, 150, 100)]


def test_phases_in_order_and_every_waypoint_reached() -> None:
    guidance = WaypointGuidance(SNAKE)
    track = fly(guidance, Kinematic(-150.0, -60.0, 0.0, 12.0))
    phases = [row[3] for row in track]
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == [Phase.APPROACH, Phase.TURN, Phase.STRAIGHT, Phase.TURN, Phase.STRAIGHT,
                     Phase.TURN, Phase.STRAIGHT, Phase.DONE]
    for index, wp in enumerate(SNAKE):
        closest = min(math.hypot(n - wp.north_m, e - wp.east_m) for n, e, *_ in track)
        assert closest < 35.0, f"waypoint {index} missed by {closest:.1f} m"


def test_turn_ends_within_five_degrees_of_the_leg() -> None:
    guidance = WaypointGuidance(SNAKE)
    vehicle = Kinematic(-150.0, -60.0, 0.0, 12.0)  # not lined up: the first turn shows
    previous = Phase.APPROACH
    checked = 0
    for _ in range(20000):
        ref = guidance.update(vehicle.north_m, vehicle.east_m, vehicle.yaw_rad, 0.02)
        if previous is Phase.TURN and ref.phase is Phase.STRAIGHT:
            start, end = SNAKE[ref.target - 1], SNAKE[ref.target]
            leg = math.atan2(end.east_m - start.east_m, end.north_m - start.north_m)
            assert abs(wrap_pi(vehicle.yaw_rad - leg)) < math.radians(5.0)
            checked += 1
        previous = ref.phase
        if ref.phase is Phase.DONE:
            break
        vehicle.step(ref.yaw_rad, guidance.settings.turn_rate_rad_s * 1.2, 0.02)
    assert checked == 3


def test_heading_reference_respects_the_turn_rate_limit() -> None:
    guidance = WaypointGuidance(SNAKE)
    track = fly(guidance, Kinematic(-100.0, 0.0, math.pi, 12.0))  # starts facing away
    step = guidance.settings.turn_rate_rad_s * 0.02
    yaws = [row[2] for row in track]
    assert max(abs(wrap_pi(b - a)) for a, b in itertools.pairwise(yaws)) <= step + 1e-12


def leg_cte_rms(track: list[tuple[float, float, float, Phase, int, float, float]],
                leg: int) -> tuple[float, float]:
    """RMS and worst CTE on a leg's middle half, where the turn has settled."""
    start, end = SNAKE[leg - 1], SNAKE[leg]
    length = math.hypot(end.north_m - start.north_m, end.east_m - start.east_m)
    ctes = [cte for n, e, _, phase, target, cte, _ in track
            if target == leg and phase is Phase.STRAIGHT
            and 0.25 < math.hypot(n - start.north_m, e - start.east_m) / length < 0.75]
    assert ctes, f"leg {leg} never flown straight"
    return math.sqrt(sum(c * c for c in ctes) / len(ctes)), max(abs(c) for c in ctes)


@pytest.mark.parametrize("wind", [(0.0, 0.0), (0.0, 1.0), (0.7, -0.7), (0.0, 3.0), (-2.0, 2.0)])
def test_cross_track_error_on_the_legs_stays_small(wind: tuple[float, float]) -> None:
    settings = GuidanceSettings(cte_bound_m=3.0)
    track = fly(WaypointGuidance(SNAKE, settings), Kinematic(-150.0, 0.0, 0.0, 12.0, wind))
    for leg in (1, 3):
        rms, worst = leg_cte_rms(track, leg)
        assert rms < 3.0 and worst < 4.0, (leg, wind, rms, worst)


def test_without_the_course_a_crosswind_leaves_a_standing_error() -> None:
    """What the crab correction is for: heading-only steering in a 3 m/s crosswind."""
    track = fly(WaypointGuidance(SNAKE), Kinematic(-150.0, 0.0, 0.0, 12.0, (0.0, 3.0)),
                with_course=False)
    rms, _ = leg_cte_rms(track, 1)
    assert rms > 8.0


def test_height_reference_is_the_ramp_on_each_leg() -> None:
    track = fly(WaypointGuidance(SNAKE), Kinematic(-150.0, 0.0, 0.0, 12.0))
    for n, e, _, phase, target, _, h in track:
        if phase is Phase.APPROACH:
            assert h == SNAKE[0].height_m
        elif phase is not Phase.DONE:
            assert h == pytest.approx(ramp_height_m(SNAKE[target - 1], SNAKE[target], n, e))
    heights = [row[6] for row in track]
    assert min(heights) == 100 and max(heights) == 120


def test_a_missed_acceptance_circle_still_ends_the_leg() -> None:
    # radius 5 m and a 40 m offset: the vehicle passes the waypoint abeam and must go on
    guidance = WaypointGuidance([Waypoint(0, 0, 0), Waypoint(300, 0, 0), Waypoint(300, 300, 0)],
                                GuidanceSettings(acceptance_radius_m=5.0, cte_bound_m=60.0,
                                                 min_cte_bound_m=50.0))
    guidance.phase, guidance.target = Phase.STRAIGHT, 1
    ref = guidance.update(301.0, 40.0, 0.0, 0.02)
    assert (ref.phase, ref.target) == (Phase.TURN, 2)


FLY_BY = GuidanceSettings(fly_by_radius_m=15.0, turn_lookahead_m=50.0)


def test_a_fly_by_leg_ends_where_its_turn_meets_the_next_leg() -> None:
    # a 90 deg corner: R tan(45 deg) = 15 m before it; straight on through a collinear
    # waypoint: at its square line (tan 0 = 0)
    corner = [Waypoint(0, 0, 0), Waypoint(100, 0, 0), Waypoint(100, 100, 0)]
    guidance = WaypointGuidance(corner, FLY_BY)
    guidance.start_at(1)
    assert guidance.update(84.9, 0.0, 0.0, 0.02).target == 1
    assert guidance.update(85.1, 0.0, 0.0, 0.02).target == 2
    straight = WaypointGuidance([Waypoint(0, 0, 0), Waypoint(100, 0, 0), Waypoint(200, 0, 0)],
                                FLY_BY)
    straight.start_at(1)
    assert straight.update(99.9, 0.0, 0.0, 0.02).target == 1
    assert straight.update(100.1, 0.0, 0.0, 0.02).target == 2
    # a reversal is capped at 120 deg: R tan(60 deg) = 26 m
    back = WaypointGuidance([Waypoint(0, 0, 0), Waypoint(100, 0, 0), Waypoint(0, 10, 0)],
                            FLY_BY)
    back.start_at(1)
    lead = 15.0 * math.tan(math.radians(60.0))
    assert back.update(100.0 - lead - 0.1, 0.0, 0.0, 0.02).target == 1
    assert back.update(100.0 - lead + 0.1, 0.0, 0.0, 0.02).target == 2


def test_a_fly_by_turn_aims_at_the_line_ahead_then_goes_straight() -> None:
    # 20 m left of a leg due north, flying north: the turn aims 50 m ahead on the line
    guidance = WaypointGuidance([Waypoint(0, 0, 0), Waypoint(500, 0, 0)], FLY_BY)
    guidance.start_at(1)
    ref = guidance.update(100.0, -20.0, 0.0, 0.02)
    assert ref.phase is Phase.TURN
    assert ref.target_yaw_rad == pytest.approx(math.atan2(20.0, 50.0))
    # on the line (within the CTE bound) and on its heading: straight
    ref = guidance.update(200.0, -1.0, 0.0, 0.02)
    assert ref.phase is Phase.STRAIGHT and ref.target_yaw_rad == pytest.approx(0.0)


@pytest.mark.parametrize("kwargs", [{"fly_by_radius_m": -1.0}, {"turn_lookahead_m": 0.0},
                                    {"fly_by_radius_m": math.nan}])
def test_fly_by_settings_are_validated(kwargs: dict[str, float]) -> None:
    with pytest.raises(GuidanceError):
        GuidanceSettings(**kwargs)


def _item(seq: int, command: int, frame: int = 3, lat: float = 0.0, lon: float = 0.0,
          alt: float = 0.0) -> MissionItem:
    return MissionItem(seq, frame, command, x=lat, y=lon, z=alt)


def test_route_from_a_mission_by_frame_up_to_land_start() -> None:
    home = GeoPoint(44.6150, 7.9244, 250.0)
    items = [
        _item(0, 16, 0, home.lat_deg, home.lon_deg, home.alt_m),  # home row
        _item(1, 22, 3, 0.0, 0.0, 50.0),  # take-off: no position of its own
        _item(2, 16, 3, 44.6160, 7.9244, 150.0),  # relative to home
        _item(3, 206, 2),  # DO_SET_CAM_TRIGG_DIST: not a waypoint
        _item(4, 16, 0, 44.6160, 7.9260, 420.0),  # AMSL
        _item(5, 16, 10, 44.6150, 7.9260, 150.0),  # above terrain
        _item(6, 189, 2),  # DO_LAND_START
        _item(7, 16, 3, 44.6150, 7.9250, 30.0),
        _item(8, 21, 3, home.lat_deg, home.lon_deg, 0.0),
    ]
    mission = Mission.from_items(items, home_at_seq0=True)
    route = route_from_mission(mission, home, home_amsl_m=250.0,
                               terrain_amsl_m=lambda lat, lon: 260.0)
    assert [p.seq for p in route] == [2, 4, 5]
    assert [p.waypoint.height_m for p in route] == [400.0, 420.0, 410.0]
    ned = ned_from_geodetic(GeoPoint(44.6160, 7.9244, home.alt_m), home)
    assert route[0].waypoint.north_m == pytest.approx(ned.north_m)
    assert route[0].waypoint.north_m == pytest.approx(111.1, abs=0.5)  # 0.001 deg of latitude
    with pytest.raises(GuidanceError, match="item 5: terrain-relative"):
        route_from_mission(mission, home, home_amsl_m=250.0)
