"""COMMAND_LONG / COMMAND_INT handlers: every command gets a COMMAND_ACK.

Unknown commands get MAV_RESULT_UNSUPPORTED (the `CommandServer` default); a command the
vehicle cannot do now gets DENIED or FAILED with a STATUSTEXT saying why; a handler that raises
gets FAILED (never a crash). Results follow the autopilots: ArduCopter answers a take-off while
disarmed or outside GUIDED with FAILED (`do_user_takeoff` returns false), PX4 with DENIED.

Parameters follow `mission_io.protocol.command`'s rules: every parameter a handler reads is
checked, and a NaN, infinite or out-of-range one gets DENIED with a STATUSTEXT naming it, except
where common.xml gives NaN a meaning ("use the current/default value"; cited at each use). What
a handler does not read (Empty/Reserved params, and yaw, radius, speed type, throttle, last
item, fence types, response target, which this SITL does not model) is ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.mission import GLOBAL_FRAMES
from mission_io.protocol.command import (
    FORCE_ARM_MAGIC,
    INT32_MAX,
    MAX_MESSAGE_ID,
    CommandReply,
    bad_param,
    finite_in,
    whole_number,
)
from mission_io.protocol.common import Message
from sitl.autopilot.modes import Behaviour, Flavour, VehicleKind
from sitl.autopilot.navigation import GoTo
from sitl.autopilot.telemetry import HEARTBEAT

if TYPE_CHECKING:
    from sitl.autopilot.core import Autopilot

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
REPOSITION_CHANGE_MODE = 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
MAX_ALT_M = 10_000.0  # |altitude| and take-off height: more is garbage for these vehicles
MAX_SPEED_M_S = 100.0  # DO_CHANGE_SPEED / DO_REPOSITION: likewise


@dataclass(frozen=True, slots=True)
class Args:
    """A command's parameters with positions decoded: COMMAND_INT's x/y are degE7 in global
    frames; COMMAND_LONG's param5/6 are degrees (frame: global, AMSL, unless the command
    says otherwise)."""

    p1: float
    p2: float
    p3: float
    p4: float
    x: float
    y: float
    z: float
    frame: int
    is_int: bool

    @classmethod
    def of(cls, msg: Message) -> Args:
        if msg.get_type() == "COMMAND_INT":
            scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
            return cls(msg.param1, msg.param2, msg.param3, msg.param4, _scaled(msg.x, scale),
                       _scaled(msg.y, scale), msg.z, int(msg.frame), True)
        return cls(msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                   msg.param7, mavlink.MAV_FRAME_GLOBAL, False)


def _scaled(value: int, scale: float) -> float:
    # COMMAND_INT x/y: INT32_MAX is "use the current value" (common.xml COMMAND_INT), as NaN
    return math.nan if value == INT32_MAX else value / scale


def _failed(text: str) -> CommandReply:
    return CommandReply(FAILED, (), text)


def register_commands(ap: Autopilot) -> None:
    """Bind the handlers to one autopilot's CommandServer."""
    ardupilot = ap.flavour is Flavour.ARDUPILOT
    px4 = not ardupilot

    def refused(text: str) -> CommandReply:
        return CommandReply.denied(text)

    def arm_disarm(msg: Message) -> CommandReply:
        a = Args.of(msg)
        # common.xml: param1 "Values not equal to 0 or 1 are invalid"; param2 is 0 or 21196,
        # NaN the default 0 (MAVSDK sends NaN in the params it does not set, to PX4)
        if a.p1 not in (0, 1):
            return bad_param("Arm/disarm", 1, "arm", a.p1)
        if not (math.isnan(a.p2) or a.p2 in (0, FORCE_ARM_MAGIC)):
            return bad_param("Arm/disarm", 2, "force", a.p2)
        force = a.p2 == FORCE_ARM_MAGIC
        problem = ap.arm(force) if a.p1 == 1 else ap.disarm(force)
        # ArduPilot answers a failed pre-arm check with FAILED, PX4 with DENIED... both tell
        # why in a STATUSTEXT; MAVSDK maps either to an error.
        if problem:
            return CommandReply(FAILED if ardupilot else DENIED, (), problem)
        return CommandReply.accepted()

    def set_mode(msg: Message) -> CommandReply:
        a = Args.of(msg)
        if whole_number(a.p1, 0, 255) is None:
            return bad_param("Set mode", 1, "base mode", a.p1)
        if whole_number(a.p2, 0, 2**32 - 1) is None:
            return bad_param("Set mode", 2, "custom mode", a.p2)
        # PX4's sub mode; NaN is the default, none (MAVSDK's unset params); ArduPilot ignores it
        if px4 and not math.isnan(a.p3) and whole_number(a.p3, 0, 255) is None:
            return bad_param("Set mode", 3, "sub mode", a.p3)
        entry = ap.modes.decode_set_mode(a.p1, a.p2, a.p3)
        if entry is None:
            return refused(f"Unknown mode {a.p2:g}/{a.p3:g}")
        problem = ap.set_mode(entry)
        if problem:
            return refused(problem)
        # PX4 and ArduPilot take arm/disarm from base_mode's safety bit only via the arm command
        return CommandReply.accepted()

    def takeoff(msg: Message) -> CommandReply:
        a = Args.of(msg)
        if ap.kind is VehicleKind.ROVER4WS:
            return CommandReply(mavlink.MAV_RESULT_UNSUPPORTED, (), "Rover cannot take off")
        # param7: PX4 AMSL, ArduPilot above home. NaN: the default take-off altitude (the
        # spec's "default value"; MAVSDK sends NaN to PX4, which then uses MIS_TAKEOFF_ALT)
        height_m = ap.takeoff_altitude_m()
        if not math.isnan(a.z):
            height_m = a.z - ap.terrain.frame.origin_alt_m if px4 else a.z
            if not 0 < height_m <= MAX_ALT_M:
                return bad_param("Takeoff", 7, "altitude", a.z)
        if not ap.armed:
            return CommandReply(FAILED if ardupilot else DENIED, (),
                                "Takeoff denied: not armed")
        if not ap.vehicle.on_ground and ap.kind is VehicleKind.COPTER and ardupilot:
            return _failed("Takeoff denied: already flying")
        s = ap.state()
        if px4:
            down = (ap.home.ned_m[2] - height_m if math.isnan(a.z)
                    else ap.terrain.frame.origin_alt_m - a.z)
            ap.run_procedure(ap.takeoff_procedure(s, down), ap.modes.by_name("AUTO.TAKEOFF"))
            return CommandReply.accepted()
        # ArduPilot: a take-off to param7 metres above home, in GUIDED (copter, plane)
        if ap.behaviour is not Behaviour.GUIDED and not (
                ap.kind is VehicleKind.PLANE and ap.behaviour is Behaviour.TAKEOFF):
            return _failed("Takeoff: switch to GUIDED first")
        ap.run_procedure(ap.takeoff_procedure(s, ap.home.ned_m[2] - height_m))
        return CommandReply.accepted()

    def land(msg: Message) -> CommandReply:
        if not ap.modes.has(Behaviour.LAND):
            return CommandReply(mavlink.MAV_RESULT_UNSUPPORTED, (),
                                f"{ap.kind.value}: no LAND mode")
        if not ap.armed or ap.vehicle.on_ground:
            return refused("Land: not flying")
        problem = ap.set_mode(ap.modes.for_behaviour(Behaviour.LAND))
        return refused(problem) if problem else CommandReply.accepted()

    def rtl(msg: Message) -> CommandReply:
        problem = ap.set_mode(ap.modes.for_behaviour(Behaviour.RTL))
        return refused(problem) if problem else CommandReply.accepted()

    def set_home(msg: Message) -> CommandReply:
        a = Args.of(msg)
        from sitl.autopilot.core import Home
        if a.p1 not in (0, 1):  # common.xml: "Values not equal to 0 or 1 are invalid"
            return bad_param("Set home", 1, "use current", a.p1)
        if a.p1 == 1:
            ap.set_home_here(ap.state())
            return CommandReply.accepted()
        for index, label, value, limit in ((5, "latitude", a.x, 90.0),
                                           (6, "longitude", a.y, 180.0),
                                           (7, "altitude", a.z, MAX_ALT_M)):
            if not finite_in(value, -limit, limit):
                return bad_param("Set home", index, label, value)
        if a.x == 0 and a.y == 0:
            return refused("Set home: bad location")
        frame = a.frame if a.is_int else mavlink.MAV_FRAME_GLOBAL
        ned = ap.global_to_ned(frame, a.x, a.y, a.z)
        amsl = ap.terrain.frame.origin_alt_m - ned[2]
        ap.set_home(Home(a.x, a.y, amsl, ned))
        return CommandReply.accepted()

    def mission_start(msg: Message) -> CommandReply:
        a = Args.of(msg)
        # param1, the first item: NaN (the default, MAVSDK's unset) or 0 resume where it was
        first = None if math.isnan(a.p1) else whole_number(a.p1, 0, INT32_MAX)
        if first is None and not math.isnan(a.p1):
            return bad_param("Mission start", 1, "first item", a.p1)
        if ap.runner is None:
            return refused("Mission start: no mission")
        first = first or None
        if first is not None and first >= len(ap.runner.items):
            return refused(f"Mission start: no item {first}")
        if ap.behaviour is not Behaviour.AUTO:
            problem = ap.set_mode(ap.modes.for_behaviour(Behaviour.AUTO))
            if problem:
                return refused(problem)
        ap.start_mission(first)
        return CommandReply.accepted()

    def set_mission_current(msg: Message) -> CommandReply:
        # common.xml: param1 the item, -1 the current one; param2 reset, 0 or 1 (NaN: the
        # default, 0). "The command will ACK with MAV_RESULT_FAILED if the sequence number is
        # out of range (including if there is no mission item)."
        a = Args.of(msg)
        seq = whole_number(a.p1, -1, INT32_MAX)
        if seq is None:
            return bad_param("Set current", 1, "item", a.p1)
        if not (math.isnan(a.p2) or a.p2 in (0, 1)):
            return bad_param("Set current", 2, "reset", a.p2)
        if a.p2 == 1:
            return _failed("Set current: reset not supported")
        if seq == -1:
            seq = ap.runner.current_seq if ap.runner is not None else -1
        if not ap.set_mission_current(seq):
            return _failed(f"Set current: no mission item {seq}")
        return CommandReply.accepted(ap.mission_current_message())

    def change_speed(msg: Message) -> CommandReply:
        a = Args.of(msg)
        speed = a.p2
        # -1: no change, -2: the default (common.xml); NaN: no change (the spec's "current")
        if speed == -2:
            ap.speed_override_m_s = None
        elif speed > 0 and finite_in(speed, 0, MAX_SPEED_M_S):
            ap.speed_override_m_s = speed
        elif not (speed == -1 or math.isnan(speed)):
            return bad_param("Change speed", 2, "speed", speed)
        if ap.runner is not None:
            ap.runner.speed_m_s = ap.speed_override_m_s
        for proc in ap.active_goto():
            if isinstance(proc, GoTo) and ap.speed_override_m_s is not None:
                proc.speed_m_s = ap.speed_override_m_s
        return CommandReply.accepted()

    def reposition(msg: Message) -> CommandReply:
        a = Args.of(msg)
        # param1 speed: < 0 (or NaN, or 0) the default; param2 flags: NaN none; param5-7: NaN
        # keeps the current latitude/longitude/altitude (common.xml MAV_CMD: NaN "to use the
        # component's current yaw or latitude"; PX4 does so for DO_REPOSITION)
        if math.isinf(a.p1) or a.p1 > MAX_SPEED_M_S:
            return bad_param("Reposition", 1, "speed", a.p1)
        flags = 0 if math.isnan(a.p2) else whole_number(a.p2, 0, 2**24)
        if flags is None:
            return bad_param("Reposition", 2, "flags", a.p2)
        for index, label, value, limit in ((5, "latitude", a.x, 90.0),
                                           (6, "longitude", a.y, 180.0),
                                           (7, "altitude", a.z, MAX_ALT_M)):
            if not (math.isnan(value) or finite_in(value, -limit, limit)):
                return bad_param("Reposition", index, label, value)
        if not ap.armed:
            return refused("Reposition: not armed")
        s = ap.state()
        frame = a.frame if a.is_int else mavlink.MAV_FRAME_GLOBAL
        lat, lon = (s.lat_deg, s.lon_deg) if math.isnan(a.x) or math.isnan(a.y) else (a.x, a.y)
        alt = a.z
        if math.isnan(a.z):
            frame, alt = mavlink.MAV_FRAME_GLOBAL, s.alt_amsl_m
        target = ap.global_to_ned(frame, lat, lon, alt)
        speed = a.p1 if a.p1 > 0 else ap.defaults.cruise_speed_m_s
        change_mode = flags & REPOSITION_CHANGE_MODE
        # PX4: DO_REPOSITION flies to the point in AUTO.LOITER (hold there); ArduPilot: GUIDED
        wanted = Behaviour.HOLD if px4 else Behaviour.GUIDED
        if ap.behaviour is not wanted:
            if not change_mode and ardupilot:
                return refused("Reposition: switch to GUIDED first")
            problem = ap.set_mode(ap.modes.for_behaviour(wanted))
            if problem:
                return refused(problem)
        ap.run_procedure(GoTo(target, s.position_ned_m, speed, ap.defaults, hold_s=math.inf))
        return CommandReply.accepted()

    def set_message_interval(msg: Message) -> CommandReply:
        a = Args.of(msg)
        msg_id = whole_number(a.p1, 0, MAX_MESSAGE_ID)
        if msg_id is None:
            return bad_param("Set msg interval", 1, "message id", a.p1)
        # param2 (µs): -1 off, 0 the default rate, NaN the default too (the spec's "default
        # value"); at most INT32_MAX, what MESSAGE_INTERVAL can report
        interval = 0.0 if math.isnan(a.p2) else a.p2
        if not (interval == -1 or finite_in(interval, 0, INT32_MAX)):
            return bad_param("Set msg interval", 2, "interval", a.p2)
        if msg_id == HEARTBEAT:
            return CommandReply.accepted()  # the link sends it at 1 Hz of wall time
        if not ap.streams.set_interval(msg_id, interval, ap.clock.time_usec):
            return refused(f"No stream for message {msg_id}")
        return CommandReply.accepted()

    def get_message_interval(msg: Message) -> CommandReply:
        a = Args.of(msg)
        msg_id = whole_number(a.p1, 0, 0xFFFF)  # MESSAGE_INTERVAL.message_id is a uint16
        if msg_id is None:
            return bad_param("Get msg interval", 1, "message id", a.p1)
        interval = ap.streams.interval_us(msg_id)
        return CommandReply.accepted(mavlink.MAVLink_message_interval_message(msg_id, interval))

    def capabilities(msg: Message) -> CommandReply:
        a = Args.of(msg)
        if a.p1 not in (0, 1):  # common.xml: "Values not equal to 0 or 1 are invalid"
            return bad_param("Capabilities", 1, "version", a.p1)
        return CommandReply.accepted(ap.autopilot_version()) if a.p1 else CommandReply.accepted()

    def get_home(msg: Message) -> CommandReply:
        return CommandReply.accepted(ap.home_position_message())

    def fence_enable(msg: Message) -> CommandReply:
        a = Args.of(msg)
        # common.xml: 0 disable, 1 enable, 2 disable the floor only (this SITL has no floor)
        if a.p1 not in (0, 1, 2):
            return bad_param("Fence enable", 1, "enable", a.p1)
        if a.p1 == 2:
            return CommandReply.accepted()
        if ardupilot:
            ap.params.set("FENCE_ENABLE", a.p1)
        else:
            ap.params.set("GF_ACTION", 2 if a.p1 else 0)
        return CommandReply.accepted()

    def cam_trigger_distance(msg: Message) -> CommandReply:
        a = Args.of(msg)
        # param1 the distance (0 stops), param3 1: a photo at once (common.xml); param4 the
        # camera (0 all: this one); param2, the shutter integration time, is not modelled
        if not finite_in(a.p1, 0.0, 10_000.0):
            return bad_param("Camera trigger distance", 1, "distance", a.p1)
        if not (math.isnan(a.p3) or a.p3 in (0, 1)):
            return bad_param("Camera trigger distance", 3, "trigger", a.p3)
        ap.set_camera_trigger_distance(a.p1, a.p3 == 1)
        return CommandReply.accepted()

    table = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: arm_disarm,
        mavlink.MAV_CMD_DO_SET_MODE: set_mode,
        mavlink.MAV_CMD_NAV_TAKEOFF: takeoff,
        mavlink.MAV_CMD_NAV_LAND: land,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: rtl,
        mavlink.MAV_CMD_DO_SET_HOME: set_home,
        mavlink.MAV_CMD_MISSION_START: mission_start,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: set_mission_current,
        mavlink.MAV_CMD_DO_CHANGE_SPEED: change_speed,
        mavlink.MAV_CMD_DO_REPOSITION: reposition,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: set_message_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: get_message_interval,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: capabilities,
        mavlink.MAV_CMD_GET_HOME_POSITION: get_home,
        mavlink.MAV_CMD_DO_FENCE_ENABLE: fence_enable,
        mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST: cam_trigger_distance,
    }
    for command, handler in table.items():
        ap.commands.register(command, handler)

