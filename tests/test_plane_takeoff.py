"""The plane's hand launch on sloping ground (Parcel F rises 25 % to the north): thrown towards
where the flight goes, or the operator's heading, turned clear of ground that rises faster than
it climbs (or refused, for an operator's heading), and on the recorded track it clears the
terrain all the way up to the take-off altitude, from the default home and from two others."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from flight_support import Flight, fly
from survey_support import PARCEL_F
from test_autopilot_support import arm, make, set_mode, texts

from mission_io.cli import main as mission_io_main
from mission_io.mission import Mission
from mission_io.waypoints import read_waypoints
from sitl.autopilot import Autopilot, Flavour, VehicleKind
from sitl.autopilot.launch import CLIMB_GRADIENT, TERRAIN_ALLOWANCE, plan_launch, terrain_rise
from sitl.cli import UsageError, parse_args, settings_from_args
from sitl.environment import parcel_f_hillside
from sitl.plants.fixed_wing import FixedWing

#: clearance over the ground the climb keeps (the launch leaves the hand 2 m up)
MARGIN_M = 1.5


def climb_rows(track: np.ndarray, home_down_m: float, takeoff_alt_m: float) -> np.ndarray:
    """The rows from the launch until the plane is up at the take-off altitude (its
    tolerance, 2 m, as the take-off's end)."""
    airborne = np.flatnonzero(track[:, 6] < 0.5)
    assert len(airborne), "never launched"
    first = airborne[0]
    up = np.flatnonzero(home_down_m - track[first:, 3] >= takeoff_alt_m - 2.0)
    assert len(up), "never reached the take-off altitude"
    return track[first:first + up[0] + 1]


def launch_course_deg(rows: np.ndarray) -> float:
    """The ground course over the first two seconds of the climb."""
    dn, de = rows[200, 1] - rows[0, 1], rows[200, 2] - rows[0, 2]
    return math.degrees(math.atan2(de, dn)) % 360.0


def angle_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def takeoff_mode(ap: Autopilot, seconds: float = 30.0) -> tuple[np.ndarray, list[str]]:
    out = arm(ap) + set_mode(ap, "TAKEOFF" if ap.flavour is Flavour.ARDUPILOT
                             else "AUTO.TAKEOFF")
    rows = []
    for _ in range(round(seconds / ap.clock.dt_s)):
        out += ap.step()
        s = ap.state()
        rows.append((s.time_s, *s.position_ned_m, s.height_agl_m, float(ap.armed),
                     float(s.on_ground)))
    return np.array(rows), texts(out)


def test_takeoff_mode_from_the_default_home_turns_off_the_fall_line() -> None:
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT, terrain=parcel_f_hillside())
    assert ap.state().yaw_rad == 0.0  # it stands facing north: straight up the slope
    track, said = takeoff_mode(ap)
    assert not ap.crashed, said
    assert "Takeoff: launching on 300 deg (rising ground)" in said
    rows = climb_rows(track, ap.home.ned_m[2], ap.takeoff_altitude_m())
    assert rows[:, 4].min() >= MARGIN_M  # clear of the hill all the way up
    course = launch_course_deg(rows)
    assert angle_deg(course, 300.0) < 3.0
    # the heading chosen is the nearest to north whose ground rises at most half the climb
    ground = ap.terrain.height_m
    assert terrain_rise(ground, 0.0, 0.0, math.radians(300.0), 200.0) <= \
        TERRAIN_ALLOWANCE * CLIMB_GRADIENT
    assert terrain_rise(ground, 0.0, 0.0, math.radians(305.0), 200.0) > \
        TERRAIN_ALLOWANCE * CLIMB_GRADIENT
    assert ap.mode.name == "LOITER"  # ArduPlane: TAKEOFF done, loiter at the altitude


def survey_from(home: str, tmp_path: Path) -> tuple[Mission, Path]:
    out = tmp_path / "survey.waypoints"
    args = ["survey", str(PARCEL_F), "--camera", "rededge", "--height-m", "150", "--terrain",
            "parcel-f", "--out", str(out)]
    if home:
        args += ["--home", home]
    assert mission_io_main(args) == 0
    return read_waypoints(out), out


@pytest.mark.parametrize("home", ["", "44.6158,7.9259", "44.6141,7.9232"])
def test_auto_takeoff_of_a_survey_clears_the_hill(home: str, tmp_path: Path) -> None:
    """The survey planner's take-off direction from each home (mission-io survey --home):
    the SITL launches towards its NAV_TAKEOFF point and climbs clear of the ground."""
    mission, _ = survey_from(home, tmp_path)
    flight: Flight = fly(mission, terrain=parcel_f_hillside(), limit_s=40.0)
    assert not flight.ap.crashed, flight.texts()
    assert 1 in flight.reached()  # NAV_TAKEOFF done: at the take-off altitude
    takeoff = mission.items[1]
    rows = climb_rows(flight.track, flight.ap.home.ned_m[2], takeoff.z - mission.items[0].z)
    assert rows[:, 4].min() >= MARGIN_M
    assert np.all(np.diff(rows[50:, 4]) > -0.05)  # climbing away from the ground
    n, e = flight.ned(takeoff)
    assert angle_deg(launch_course_deg(rows), math.degrees(math.atan2(e, n)) % 360) < 3.0
    assert not any("Takeoff" in t for t in flight.texts())  # the planned heading was clear


def test_an_operators_heading_is_flown_as_given_or_refused() -> None:
    # thrown down the slope (south-south-west) as told
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT, terrain=parcel_f_hillside(),
              home_heading_deg=200.0)
    assert math.degrees(ap.state().yaw_rad) % 360 == pytest.approx(200.0)
    track, said = takeoff_mode(ap)
    assert not ap.crashed and not any("Takeoff" in t for t in said)
    rows = climb_rows(track, ap.home.ned_m[2], ap.takeoff_altitude_m())
    assert angle_deg(launch_course_deg(rows), 200.0) < 2.0
    assert rows[:, 4].min() >= MARGIN_M
    # told to throw it up the hill: the launch is refused, said once, the plane stays put
    ap = make(VehicleKind.PLANE, Flavour.PX4, terrain=parcel_f_hillside(), home_heading_deg=0.0)
    track, said = takeoff_mode(ap, 10.0)
    assert said.count("Takeoff refused: ground rises 25% on 0 deg") == 1
    assert not ap.crashed and ap.armed and ap.vehicle.on_ground
    assert np.all(track[:, 6] == 1.0)


def test_flat_ground_launches_the_way_the_plane_stands() -> None:
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT, yaw0_deg=45.0)
    track, said = takeoff_mode(ap)
    assert not any("Takeoff" in t for t in said)
    rows = climb_rows(track, ap.home.ned_m[2], ap.takeoff_altitude_m())
    assert angle_deg(launch_course_deg(rows), 45.0) < 2.0
    # thrown climbing: it gains height from the first second
    assert rows[100, 4] > rows[0, 4] + 0.8


def plane_ground(gradient_north: float, gradient_east: float) -> Callable[[float, float], float]:
    def ground(north_m: float, east_m: float) -> float:
        return 100.0 + gradient_north * north_m + gradient_east * east_m
    return ground


def test_the_plan_turns_to_the_nearest_clear_heading_or_refuses() -> None:
    allowed = TERRAIN_ALLOWANCE * CLIMB_GRADIENT
    ground = plane_ground(0.2, 0.0)  # 20 % up to the north
    plan = plan_launch(ground, 0.0, 0.0, 0.0, False, 30.0)
    # the rise on heading psi is 0.2 cos(psi): the nearest clear one is acos(allowed / 0.2)
    expected = math.degrees(math.acos(allowed / 0.2))
    assert plan.turned and not plan.refused
    assert expected <= abs(math.degrees(plan.heading_rad)) < expected + 5.0
    assert plan.terrain_rise <= allowed
    assert plan.flight_path_rad == pytest.approx(math.atan(CLIMB_GRADIENT))
    given = plan_launch(ground, 0.0, 0.0, 0.0, True, 30.0)
    assert given.refused and given.heading_rad == 0.0
    assert given.reason == "Takeoff refused: ground rises 20% on 0 deg"
    flat = plan_launch(plane_ground(0.0, 0.0), 0.0, 0.0, 1.0, True, 30.0)
    assert not flat.refused and not flat.turned and flat.heading_rad == 1.0
    wall = plan_launch(lambda n, e: 100.0 + 0.5 * math.hypot(n, e), 0.0, 0.0, 0.0, False, 30.0)
    assert wall.refused and wall.reason == "Takeoff refused: no launch heading clears ground"


def test_home_takes_a_heading_on_the_command_line() -> None:
    base = ["--vehicle", "plane", "--autopilot", "ardupilot", "--connect", "udpin:127.0.0.1:0"]
    s = settings_from_args(parse_args([*base, "--home", "44.6153,7.9253,,260",
                                       "--terrain", "parcel-f"]))
    assert (s.home_lat_deg, s.home_lon_deg, s.home_alt_m, s.home_heading_deg) == (
        44.6153, 7.9253, None, 260.0)
    s = settings_from_args(parse_args([*base, "--home", "-35.36,149.16,584,-90"]))
    assert (s.home_lat_deg, s.home_alt_m, s.home_heading_deg) == (-35.36, 584.0, 270.0)
    s = settings_from_args(parse_args([*base, "--home", "-35.36,149.16"]))
    assert s.home_heading_deg is None and s.home_alt_m is None
    for bad in ("1,2,3,4,5", "1,2,,x", "1,,3,4", "95,2", "1,2,3,inf"):
        with pytest.raises(UsageError, match="--home"):
            settings_from_args(parse_args([*base, "--home", bad]))


def test_the_launch_state_is_the_plants_climbing_trim() -> None:
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT)
    gamma = math.atan(CLIMB_GRADIENT)
    ap.vehicle.hand_launch(12.0, math.radians(30.0), gamma, 2.0)
    s = ap.state()
    vn, ve, vd = s.velocity_ned_m_s
    assert math.hypot(vn, ve, vd) == pytest.approx(12.0, rel=1e-6)
    assert -vd / math.hypot(vn, ve) == pytest.approx(CLIMB_GRADIENT, rel=1e-6)
    assert math.degrees(math.atan2(ve, vn)) == pytest.approx(30.0, abs=1e-6)
    assert s.height_agl_m == pytest.approx(2.0)
    # the plant's own steady climb: at its trim inputs nothing but the position changes
    plant = FixedWing(ap.vehicle.nominal_params)
    _, u = plant.trim(12.0, gamma, position_ned_m=s.position_ned_m,
                      heading_rad=math.radians(30.0))
    x = ap.vehicle.x
    x_next = plant.step(0.0, x, u)
    np.testing.assert_allclose(x_next[3:], x[3:], atol=1e-6)
