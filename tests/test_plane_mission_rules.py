"""The rules of the plane's AUTO, one by one, on the recorded track: ArduPlane's waypoint
acceptance (turn distance, finish line, the leg from where the last item ended) and
NAV_LOITER_TO_ALT (radius and direction from param2, done at the altitude, then lined up)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_autopilot_support import Message, arm, command, latlon, make, mission, set_mode, upload

from mission_io.mission import MissionItem
from sitl.autopilot import Autopilot, Flavour, VehicleKind
from sitl.autopilot.navigation import GoTo, LoiterAt, past_finish_line, turn_distance_m
from sitl.onboard.targets import Loiter

REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT


def test_turn_distance_and_finish_line() -> None:
    assert turn_distance_m(30.0, 45.0, 0.0) == 0.0  # straight on: the finish line only
    assert turn_distance_m(30.0, 45.0, math.pi) == 30.0  # WP_RADIUS when L1 is longer
    assert turn_distance_m(30.0, 20.0, -math.pi / 2) == 20.0  # the L1 distance when shorter
    assert turn_distance_m(30.0, 45.0, math.radians(45.0)) == pytest.approx(15.0)
    origin, target = (0.0, 0.0, 0.0), (100.0, 0.0, 0.0)
    assert not past_finish_line((99.9, 50.0, 0.0), origin, target)
    assert past_finish_line((100.0, -50.0, 0.0), origin, target)


def item(ap: Autopilot, command_id: int, north_m: float, east_m: float, alt_m: float,
         param2: float = 0.0, param3: float = 0.0, param4: float = 0.0) -> MissionItem:
    lat, lon = latlon(ap, north_m, east_m)
    return MissionItem(0, REL, command_id, param2=param2, param3=param3, param4=param4,
                       x=lat, y=lon, z=alt_m)


def fly_auto(ap: Autopilot, body: list[MissionItem], seconds: float
             ) -> tuple[list[Message], dict[int, tuple[float, ...]], np.ndarray]:
    """Fly `body`; returns the messages, the state when each item was reached (time, north,
    east, down, course rad, and the north, east where the next item's leg starts: NaN if it
    has none) and the track (time, north, east, down, vn, ve)."""
    upload(ap, mission(ap, body))
    out = arm(ap) + set_mode(ap, "AUTO") + command(ap, mavlink.MAV_CMD_MISSION_START)
    reached: dict[int, tuple[float, ...]] = {}
    rows = []
    for _ in range(round(seconds / ap.clock.dt_s)):
        step = ap.step()
        out += step
        s = ap.state()
        n, e, d = s.position_ned_m
        vn, ve, _ = s.velocity_ned_m_s
        rows.append((s.time_s, n, e, d, vn, ve))
        for m in step:
            if m.get_type() == "MISSION_ITEM_REACHED":
                runner = ap.runner
                proc = runner._proc if runner is not None else None
                origin = (proc.origin_ned_m if isinstance(proc, GoTo)
                          and proc.origin_ned_m is not None else (math.nan, math.nan))
                reached[m.seq] = (s.time_s, n, e, d, math.atan2(ve, vn), origin[0],
                                  origin[1])
    assert not ap.crashed
    return out, reached, np.array(rows)


def test_a_straight_on_waypoint_is_reached_at_its_finish_line() -> None:
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT)
    body = [MissionItem(0, REL, 22, z=30.0), item(ap, 16, 300.0, 0.0, 40.0),
            item(ap, 16, 500.0, 0.0, 40.0), item(ap, 16, 700.0, 0.0, 40.0),
            item(ap, 16, 700.0, 300.0, 40.0)]
    _, reached, _ = fly_auto(ap, body, 90.0)
    # items 2 and 3 lie on one line with the next leg: passed, not cut 30 m (WP_RADIUS) early
    assert 500.0 <= reached[3][1] < 502.0
    # item 4 turns 90 degrees onto the next leg: reached a turn distance (30 m) before it
    assert 665.0 < reached[4][1] < 675.0
    # the first leg starts where the take-off climb ended, not at the launch point
    climb_end = reached[1]
    assert math.hypot(climb_end[1], climb_end[2]) > 100.0
    assert (climb_end[5], climb_end[6]) == pytest.approx(climb_end[1:3], abs=2.0)
    # ... so its finish line is crossed at the waypoint, not while the plane is still far off
    assert reached[2][1] >= 298.0


def test_loiter_to_alt_reads_param2_and_ends_at_its_altitude_then_lines_up() -> None:
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT)
    # param2 -60: a 60 m circle counter-clockwise; param3, which other loiters read as their
    # radius, is ignored; param4 1: leave from the exit point
    loiter = item(ap, 31, 400.0, 0.0, 90.0, param2=-60.0, param3=25.0, param4=1.0)
    body = [MissionItem(0, REL, 22, z=30.0), loiter, item(ap, 16, 400.0, 800.0, 90.0)]
    _, reached, track = fly_auto(ap, body, 240.0)
    start = reached[1][0]
    done = reached[2]
    # it climbed 60 m in the circle: the item was not done on reaching the circle
    assert done[0] - start > 20.0
    assert abs((ap.home.ned_m[2] - done[3]) - 90.0) < 5.0  # at its altitude, ArduPlane's 5 m
    # counter-clockwise seen from above, on a 60 m circle
    centre = np.array([400.0, 0.0])
    circling = track[(track[:, 0] > start + 15.0) & (track[:, 0] < done[0])]
    rel = circling[:, 1:3] - centre
    turning = rel[:, 0] * circling[:, 5] - rel[:, 1] * circling[:, 4]
    assert np.all(turning < 0.0)
    radius = np.linalg.norm(rel, axis=1)
    assert np.median(radius) == pytest.approx(60.0, abs=8.0)
    # it left heading for the next waypoint, within ArduPlane's 10 degrees (plus 10 a lap)
    bearing = math.atan2(800.0 - done[2], 400.0 - done[1])
    laps = (done[0] - start) / (2 * math.pi * 60.0 / 12.0)
    error = abs(math.remainder(done[4] - bearing, 2 * math.pi))
    assert error <= math.radians(10.0 * (1 + math.floor(laps))) + 0.05
    # and the next leg starts from the exit point (xtrack)
    assert math.hypot(done[5] - done[1], done[6] - done[2]) < 2.0


@pytest.mark.parametrize(("param2", "param3", "clockwise"), [
    (60.0, -1.0, True), (-45.0, 1.0, False), (0.0, -1.0, True)])
def test_loiter_to_alt_direction_comes_from_param2_alone(param2: float, param3: float,
                                                          clockwise: bool) -> None:
    ap = make(VehicleKind.PLANE, Flavour.ARDUPILOT, null=True)
    upload(ap, mission(ap, [item(ap, 31, 400.0, 0.0, 90.0, param2=param2, param3=param3)]))
    set_mode(ap, "AUTO")  # not armed: the mission's first item is started, nothing flies
    command(ap, mavlink.MAV_CMD_MISSION_START)
    runner = ap.runner
    assert runner is not None
    runner.update(ap.state())
    proc = runner._proc
    assert isinstance(proc, LoiterAt)
    target = proc._target
    assert isinstance(target, Loiter)
    assert target.clockwise is clockwise
    assert target.radius_m == (abs(param2) or ap.params.get("WP_LOITER_RAD"))
