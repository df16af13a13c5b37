"""The copter through the autopilot, sans-I/O and with the real onboard controller: take-off,
landing and RTL as MAVSDK commands them (docs/peers.md), offboard position and attitude
setpoints."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_autopilot_support import (
    ack,
    arm,
    command,
    height_m,
    make,
    of_type,
    run,
    send,
    set_mode,
    texts,
)

from sitl.autopilot import Autopilot, Flavour, VehicleKind

NAN = math.nan
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
POSITION_MASK = 2552  # MAVSDK set_position_ned: position + yaw


def take_off(ap: Autopilot, altitude_m: float) -> None:
    """As MAVSDK's set_takeoff_altitude + arm + takeoff do it, per flavour."""
    if ap.flavour is Flavour.PX4:
        send(ap, mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", altitude_m,
                                                   mavlink.MAV_PARAM_TYPE_REAL32))
        assert ack(arm(ap), mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == ACCEPTED
        assert ack(command(ap, TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN), TAKEOFF) == ACCEPTED
        assert ap.mode.name == "AUTO.TAKEOFF"
    else:
        assert ack(set_mode(ap, "GUIDED"), mavlink.MAV_CMD_DO_SET_MODE) == ACCEPTED
        assert ack(arm(ap), mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == ACCEPTED
        assert ack(command(ap, TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m), TAKEOFF) == ACCEPTED
    run(ap, 30.0, until=lambda a: height_m(a) > altitude_m - 0.3)
    assert height_m(ap) == pytest.approx(altitude_m, abs=0.5)


def position_setpoint(ap: Autopilot, n: float, e: float, d: float, yaw: float = 0.0) -> object:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        ap.clock.time_boot_ms, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_MASK, n, e, d,
        0, 0, 0, 0, 0, 0, yaw, 0)


def stream(ap: Autopilot, make_msg: object, seconds: float, rate_hz: float = 20.0) -> None:
    """Send a setpoint at `rate_hz` (simulated) for `seconds`, stepping in between."""
    assert callable(make_msg)
    steps = round(1.0 / (rate_hz * ap.clock.dt_s))
    for _ in range(round(seconds * rate_hz)):
        send(ap, make_msg())
        run(ap, steps * ap.clock.dt_s)


@pytest.mark.parametrize("flavour", list(Flavour))
def test_take_off_reaches_the_altitude_and_holds(flavour: Flavour) -> None:
    ap = make(VehicleKind.COPTER, flavour)
    take_off(ap, 5.0)
    out = run(ap, 5.0)
    assert height_m(ap) == pytest.approx(5.0, abs=0.3)
    n, e, _ = ap.state().position_ned_m
    assert math.hypot(n, e) < 0.5
    assert ap.mode.name == ("AUTO.LOITER" if flavour is Flavour.PX4 else "GUIDED")
    assert of_type(out, "EXTENDED_SYS_STATE")[-1].landed_state == \
        mavlink.MAV_LANDED_STATE_IN_AIR


@pytest.mark.parametrize("flavour", list(Flavour))
def test_land_switches_mode_touches_down_and_disarms(flavour: Flavour) -> None:
    ap = make(VehicleKind.COPTER, flavour)
    take_off(ap, 4.0)
    nan_or_0 = NAN if flavour is Flavour.PX4 else 0.0
    replies = command(ap, mavlink.MAV_CMD_NAV_LAND, nan_or_0, nan_or_0, nan_or_0, NAN,
                      nan_or_0, nan_or_0, nan_or_0)
    assert ack(replies, mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    assert ap.mode.name == ("AUTO.LAND" if flavour is Flavour.PX4 else "LAND")
    out = run(ap, 10.0)
    assert mavlink.MAV_LANDED_STATE_LANDING in {
        m.landed_state for m in of_type(out, "EXTENDED_SYS_STATE")}
    run(ap, 30.0, until=lambda a: not a.armed)
    assert not ap.armed and ap.vehicle.on_ground and not ap.crashed
    assert of_type(run(ap, 1.0), "EXTENDED_SYS_STATE")[-1].landed_state == \
        mavlink.MAV_LANDED_STATE_ON_GROUND


def test_takeoff_refused_when_disarmed_or_not_guided() -> None:
    ap = make(VehicleKind.COPTER, Flavour.ARDUPILOT)
    replies = command(ap, TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
    assert ack(replies, TAKEOFF) == mavlink.MAV_RESULT_FAILED and "armed" in texts(replies)[0]
    arm(ap)  # STABILIZE
    replies = command(ap, TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
    assert ack(replies, TAKEOFF) == mavlink.MAV_RESULT_FAILED and "GUIDED" in texts(replies)[0]
    px4 = make(VehicleKind.COPTER, Flavour.PX4)
    assert ack(command(px4, TAKEOFF, *[NAN] * 7), TAKEOFF) == mavlink.MAV_RESULT_DENIED


@pytest.mark.parametrize("flavour", list(Flavour))
def test_offboard_position_then_rtl_home(flavour: Flavour) -> None:
    rtl = ("RTL_ALT", 1000.0) if flavour is Flavour.ARDUPILOT else ("RTL_RETURN_ALT", 10.0)
    ap = make(VehicleKind.COPTER, flavour, params=(rtl,))
    take_off(ap, 5.0)
    target = (15.0, -10.0, -7.0)
    if flavour is Flavour.PX4:
        # PX4 refuses OFFBOARD until setpoints stream at > 2 Hz
        send(ap, position_setpoint(ap, *target))
        assert ack(set_mode(ap, "OFFBOARD"), mavlink.MAV_CMD_DO_SET_MODE) != ACCEPTED
        stream(ap, lambda: position_setpoint(ap, *target), 0.3)
        assert ack(set_mode(ap, "OFFBOARD"), mavlink.MAV_CMD_DO_SET_MODE) == ACCEPTED
    else:
        stream(ap, lambda: position_setpoint(ap, *target), 0.2)
        assert ap.mode.name == "GUIDED"
    stream(ap, lambda: position_setpoint(ap, *target, yaw=math.pi / 2), 15.0)
    assert math.dist(ap.state().position_ned_m, target) < 0.5
    assert ap.state().yaw_rad == pytest.approx(math.pi / 2, abs=0.1)
    replies = command(ap, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert ack(replies, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    assert ap.mode.name == ("AUTO.RTL" if flavour is Flavour.PX4 else "RTL")
    peak = 0.0
    for _ in range(600):
        run(ap, 0.1)
        peak = max(peak, height_m(ap))
        if not ap.armed:
            break
    assert peak == pytest.approx(10.0, abs=0.7)  # climbed to the return altitude
    assert not ap.armed and not ap.crashed
    n, e, _ = ap.state().position_ned_m
    assert math.hypot(n, e) < 1.0


@pytest.mark.parametrize("flavour", list(Flavour))
def test_offboard_attitude_setpoint_leans_the_copter(flavour: Flavour) -> None:
    ap = make(VehicleKind.COPTER, flavour)
    take_off(ap, 8.0)
    roll = math.radians(10.0)
    q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]

    def attitude() -> object:
        return mavlink.MAVLink_set_attitude_target_message(
            ap.clock.time_boot_ms, 1, 1, 7, q, 0, 0, 0, 0.21)

    stream(ap, attitude, 0.3)
    if flavour is Flavour.PX4:
        assert ack(set_mode(ap, "OFFBOARD"), mavlink.MAV_CMD_DO_SET_MODE) == ACCEPTED
    else:
        assert ack(set_mode(ap, "GUIDED"), mavlink.MAV_CMD_DO_SET_MODE) == ACCEPTED
    east = ap.state().position_ned_m[1]
    stream(ap, attitude, 2.0)
    s = ap.state()
    assert s.euler_rad[0] == pytest.approx(roll, abs=math.radians(2))
    assert s.position_ned_m[1] > east + 0.5  # leaning right drifts east (yaw 0)


def test_global_and_velocity_setpoints_then_guided_timeout() -> None:
    ap = make(VehicleKind.COPTER, Flavour.ARDUPILOT)
    take_off(ap, 5.0)
    lat, lon = ap.terrain.frame.to_geodetic(-8.0, 6.0)

    def global_target() -> object:
        return mavlink.MAVLink_set_position_target_global_int_message(
            ap.clock.time_boot_ms, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0xDF8,
            round(lat * 1e7), round(lon * 1e7), 7.0, 0, 0, 0, 0, 0, 0, 0, 0)

    stream(ap, global_target, 12.0)
    assert math.dist(ap.state().position_ned_m, (-8.0, 6.0, -7.0)) < 0.5

    def velocity() -> object:  # 1 m/s north, position ignored (type_mask 0xDC7)
        return mavlink.MAVLink_set_position_target_local_ned_message(
            ap.clock.time_boot_ms, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0xDC7, 0, 0, 0, 1.0, 0,
            0, 0, 0, 0, 0, 0)

    stream(ap, velocity, 3.0)
    assert ap.state().velocity_ned_m_s[0] == pytest.approx(1.0, abs=0.15)
    out = run(ap, 5.0)  # GUID_TIMEOUT (3 s): ArduCopter stops and holds, still GUIDED
    assert ap.mode.name == "GUIDED" and any("timeout" in t for t in texts(out))
    assert ap.state().groundspeed_m_s < 0.2


@pytest.mark.parametrize("flavour", list(Flavour))
def test_do_reposition_flies_there(flavour: Flavour) -> None:
    from test_autopilot_support import command_int
    ap = make(VehicleKind.COPTER, flavour)
    take_off(ap, 5.0)
    lat, lon = ap.terrain.frame.to_geodetic(12.0, -4.0)
    cmd = mavlink.MAV_CMD_DO_REPOSITION
    replies = command_int(ap, cmd, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 1, 0, NAN,
                          lat, lon, 6.0)
    assert ack(replies, cmd) == ACCEPTED
    assert ap.mode.name == ("AUTO.LOITER" if flavour is Flavour.PX4 else "GUIDED")
    run(ap, 15.0)
    assert math.dist(ap.state().position_ned_m, (12.0, -4.0, -6.0)) < 0.5


def test_do_set_home_moves_home_and_the_ardupilot_home_item() -> None:
    from test_autopilot_support import mission, upload

    from mission_io.mission import MissionItem, MissionType
    ap = make(VehicleKind.COPTER, Flavour.ARDUPILOT)
    upload(ap, mission(ap, [MissionItem(0, 3, 22, z=5.0)]))
    lat, lon = ap.terrain.frame.to_geodetic(30.0, 40.0)
    replies = command(ap, mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, 275.0)
    assert ack(replies, mavlink.MAV_CMD_DO_SET_HOME) == ACCEPTED
    home = of_type(replies, "HOME_POSITION")[0]
    # COMMAND_LONG carries lat/lon as float32: ~4e-6 degrees at 44 degrees
    assert home.latitude == pytest.approx(lat * 1e7, abs=50)
    assert home.longitude == pytest.approx(lon * 1e7, abs=50) and home.altitude == 275000
    assert home.x == pytest.approx(30.0, abs=0.5) and home.z == pytest.approx(-5.0)
    item0 = ap.mission_server.stored[MissionType.MISSION][0]
    assert item0.x == pytest.approx(lat, abs=1e-5) and item0.z == pytest.approx(275.0)
