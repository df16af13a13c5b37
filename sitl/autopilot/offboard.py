"""Offboard inputs: setpoint messages and RC override turned into `NavTarget`s.

- SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT with the type_mask honoured (common.xml
  POSITION_TARGET_TYPEMASK: a set bit means "ignore"): position (with velocity feed-forward
  and yaw) when any position bit is clear, else velocity (with yaw or yaw rate). Frames: LOCAL_NED,
  LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD; global: AMSL, relative to home, above
  terrain. MAVSDK's `set_position_ned` is frame 1, type_mask 2552 (docs/peers.md).
- SET_ATTITUDE_TARGET (ATTITUDE_TARGET_TYPEMASK): quaternion + thrust, optional body rates.
- SET_ACTUATOR_CONTROL_TARGET group 0 (NaN read as 0, as MAVSDK sends it).
- RC_CHANNELS_OVERRIDE: the channels RCMAP_ROLL/PITCH/THROTTLE/YAW name (ArduPilot's default
  AETR order: 1-4), each read through its RCn_MIN/TRIM/MAX/REVERSED calibration as ArduPilot
  reads them (`mission_io.ardupilot_rc`); 0 and UINT16_MAX leave a channel as it was. An
  ArduPlane in MANUAL turns the sticks into elevons through its mixer (MIXING_GAIN,
  MIXING_OFFSET, MAN_EXPO_*), as written down in `mission_io.ardupilot_rc`.

`SetpointStream` keeps the arrival times (simulated) to decide whether OFFBOARD may be entered
(PX4: "setpoints must stream at > 2 Hz before entering") and whether the stream was lost.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.ardupilot_rc import (
    ANGLE_FULL_SCALE,
    THROTTLE_FULL_SCALE,
    ArduPlaneRcMapping,
    RcChannel,
    RcMappingError,
)
from mission_io.mission import GLOBAL_FRAMES
from mission_io.protocol.common import Message
from mission_io.rover4ws import STEER_FULL_SCALE_RAD, WHEEL_FULL_SCALE_RAD_S, Rover4wsCommand
from sitl.autopilot.modes import Behaviour, VehicleKind
from sitl.autopilot.vehicle import VehicleState
from sitl.errors import SetpointError
from sitl.onboard.targets import (
    ActuatorTarget,
    AttitudeTarget,
    Hold,
    NavTarget,
    PositionTarget,
    VelocityTarget,
)
from sitl.plants.rigid_body import euler_to_quaternion

Vector3 = tuple[float, float, float]
#: (frame, lat_deg, lon_deg, alt_m) -> local NED
GlobalToNed = Callable[[int, float, float, float], Vector3]

IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
_POSITION = IGNORE_X | IGNORE_Y | IGNORE_Z
_VELOCITY = IGNORE_VX | IGNORE_VY | IGNORE_VZ

ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE = 1, 2, 4
ATT_IGNORE_THROTTLE, ATT_IGNORE_ATTITUDE = 64, 128

LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                          mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                          mavlink.MAV_FRAME_BODY_FRD})

#: PX4: "> 2 Hz" — the last two setpoints no more than this apart, the last this recent
STREAM_PERIOD_MAX_S = 0.5


@dataclass(frozen=True, slots=True)
class Setpoint:
    target: NavTarget
    #: the state this answers (lockstep), µs of simulated time; None if unstamped
    stamp_us: int | None
    #: position setpoints persist (ArduPilot GUIDED); the others time out (GUID_TIMEOUT)
    persistent: bool


def _f(value: float) -> float:
    return float(value) if math.isfinite(value) else 0.0


def _rotate_yaw(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def position_target(msg: Message, s: VehicleState, to_ned: GlobalToNed) -> Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT as a target."""
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    here = s.position_ned_m
    yaw = s.yaw_rad
    use_pos = (mask & _POSITION) != _POSITION
    use_vel = (mask & _VELOCITY) != _VELOCITY
    if not use_pos and not use_vel:
        raise SetpointError("setpoint: acceleration-only targets are not supported")
    vel = (_f(msg.vx) if not mask & IGNORE_VX else 0.0,
           _f(msg.vy) if not mask & IGNORE_VY else 0.0,
           _f(msg.vz) if not mask & IGNORE_VZ else 0.0)
    if msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
        if frame not in GLOBAL_FRAMES:
            raise SetpointError(f"setpoint: frame {frame} is not a global frame")
        pos: Vector3 = here
        if use_pos:
            lat = msg.lat_int / 1e7 if not mask & IGNORE_X else s.lat_deg
            lon = msg.lon_int / 1e7 if not mask & IGNORE_Y else s.lon_deg
            n, e, d = to_ned(frame, lat, lon, float(msg.alt) if math.isfinite(msg.alt) else 0.0)
            pos = (n, e, d if not mask & IGNORE_Z and math.isfinite(msg.alt) else here[2])
    else:
        if frame not in LOCAL_FRAMES:
            raise SetpointError(f"setpoint: frame {frame} is not supported")
        # a NaN coordinate is taken as "ignored" (PX4: NaN = do not control that axis)
        x = float(msg.x) if not mask & IGNORE_X and math.isfinite(msg.x) else None
        y = float(msg.y) if not mask & IGNORE_Y and math.isfinite(msg.y) else None
        z = float(msg.z) if not mask & IGNORE_Z and math.isfinite(msg.z) else None
        # ArduPilot (Copter GUIDED docs): body frames are offsets from the vehicle along its
        # heading; LOCAL_OFFSET_NED offsets along north/east; LOCAL_NED is absolute.
        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                         mavlink.MAV_FRAME_BODY_FRD)
        offset = frame != mavlink.MAV_FRAME_LOCAL_NED
        if body:
            vn, ve = _rotate_yaw(vel[0], vel[1], yaw)
            vel = (vn, ve, vel[2])
        if offset:
            dx, dy = x or 0.0, y or 0.0
            if body:
                dx, dy = _rotate_yaw(dx, dy, yaw)
            pos = (here[0] + dx, here[1] + dy, here[2] + (z or 0.0))
        else:
            pos = (x if x is not None else here[0], y if y is not None else here[1],
                   z if z is not None else here[2])
    yaw_target = None if mask & IGNORE_YAW or not math.isfinite(msg.yaw) else float(msg.yaw)
    yaw_rate = (None if mask & IGNORE_YAW_RATE or not math.isfinite(msg.yaw_rate)
                else float(msg.yaw_rate))
    stamp = int(msg.time_boot_ms) * 1000
    if use_pos:
        return Setpoint(PositionTarget(pos, vel if use_vel else None, yaw_target), stamp, True)
    return Setpoint(VelocityTarget(vel, yaw_target, yaw_rate), stamp, False)


def attitude_target(msg: Message, s: VehicleState, last_thrust: float) -> Setpoint:
    mask = int(msg.type_mask)
    if mask & ATT_IGNORE_ATTITUDE:
        q = s.quaternion
    else:
        qw, qx, qy, qz = (float(v) for v in msg.q)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not math.isfinite(norm) or norm < 1e-6:
            raise SetpointError("setpoint: attitude quaternion is not a rotation")
        q = (qw / norm, qx / norm, qy / norm, qz / norm)
    thrust = last_thrust if mask & ATT_IGNORE_THROTTLE else _f(msg.thrust)
    rates: Vector3 | None = None
    if (mask & 7) != 7:
        rates = (_f(msg.body_roll_rate) if not mask & ATT_IGNORE_ROLL_RATE else 0.0,
                 _f(msg.body_pitch_rate) if not mask & ATT_IGNORE_PITCH_RATE else 0.0,
                 _f(msg.body_yaw_rate) if not mask & ATT_IGNORE_YAW_RATE else 0.0)
    target = AttitudeTarget(q, min(max(thrust, 0.0), 1.0), rates)
    return Setpoint(target, int(msg.time_boot_ms) * 1000, False)


def actuator_target(msg: Message) -> Setpoint:
    if int(msg.group_mlx) != 0:
        raise SetpointError(f"setpoint: actuator group {msg.group_mlx} is not used here")
    controls = tuple(_f(v) for v in msg.controls)
    return Setpoint(ActuatorTarget(controls), int(msg.time_usec), False)


class SetpointStream:
    """Arrival times of offboard setpoints (simulated seconds) and the latest one."""

    def __init__(self, period_max_s: float = STREAM_PERIOD_MAX_S) -> None:
        self.period_max_s = period_max_s
        self.latest: Setpoint | None = None
        self.last_s: float | None = None
        self.previous_s: float | None = None

    def add(self, setpoint: Setpoint, now_s: float) -> None:
        self.latest = setpoint
        self.previous_s, self.last_s = self.last_s, now_s

    def age_s(self, now_s: float) -> float:
        return math.inf if self.last_s is None else now_s - self.last_s

    def streaming(self, now_s: float) -> bool:
        """PX4's condition for OFFBOARD: setpoints arriving at > 2 Hz."""
        if self.last_s is None or self.previous_s is None:
            return False
        return (self.last_s - self.previous_s <= self.period_max_s
                and now_s - self.last_s <= self.period_max_s)

    def clear(self) -> None:
        self.latest = None
        self.last_s = self.previous_s = None


@dataclass(frozen=True, slots=True)
class Sticks:
    """RC sticks normalised: roll, pitch, yaw in [-1, 1] (right, nose up, right), throttle in
    [0, 1]: an angle channel's ArduPilot value over 4500, the throttle's percent over 100."""

    roll: float = 0.0
    pitch: float = 0.0
    throttle: float = 0.0
    yaw: float = 0.0


_CALIBRATED = RcChannel(1000, 1500, 2000)  # without RCn_* parameters (PX4): 1000-2000 us


@dataclass(frozen=True, slots=True)
class RcInputs:
    """How the autopilot reads RC pulses: which channel is which (RCMAP_*), each one's
    calibration (RCn_*), and an ArduPlane's MANUAL elevon chain (None: not a plane)."""

    roll_channel: int = 1
    pitch_channel: int = 2
    throttle_channel: int = 3
    yaw_channel: int = 4
    channels: tuple[RcChannel, ...] = (_CALIBRATED,) * 8  # channels 1..8
    plane: ArduPlaneRcMapping | None = None

    def channel(self, number: int) -> RcChannel:
        return self.channels[number - 1]


def rc_inputs(get: Callable[[str], float | None], plane: bool) -> RcInputs:
    """`RcInputs` from parameter values (`get(name)` None when the autopilot has no such
    parameter: the defaults then). SetpointError for a calibration ArduPilot would refuse."""
    def value(name: str, default: float) -> float:
        v = get(name)
        return default if v is None else v

    try:
        channels = tuple(
            RcChannel(round(value(f"RC{n}_MIN", 1000)), round(value(f"RC{n}_TRIM", 1500)),
                      round(value(f"RC{n}_MAX", 2000)), value(f"RC{n}_REVERSED", 0) != 0)
            for n in range(1, 9))
        roll, pitch, throttle, yaw = (round(value(f"RCMAP_{f}", d)) for f, d in (
            ("ROLL", 1), ("PITCH", 2), ("THROTTLE", 3), ("YAW", 4)))
        if not all(1 <= c <= 8 for c in (roll, pitch, throttle, yaw)):
            raise RcMappingError("RCMAP_* must name channels 1..8")
        mapping = None
        if plane:
            mapping = ArduPlaneRcMapping(
                channels[roll - 1], channels[pitch - 1], channels[throttle - 1], roll, pitch,
                throttle, value("MIXING_GAIN", 0.5), round(value("MIXING_OFFSET", 0)),
                value("MAN_EXPO_ROLL", 0.0), value("MAN_EXPO_PITCH", 0.0))
    except RcMappingError as exc:
        raise SetpointError(f"RC calibration: {exc}") from None
    return RcInputs(roll, pitch, throttle, yaw, channels, mapping)


def _pwm(msg: Message, channel: int) -> int:
    return int(getattr(msg, f"chan{channel}_raw"))


def sticks_from_override(msg: Message, previous: Sticks, rc: RcInputs = RcInputs()) -> Sticks:
    def angle(channel: int, old: float) -> float:
        pwm = _pwm(msg, channel)
        if pwm == 0 or pwm == 65535:
            return old
        # RC2: low = stick forward = nose down, high = back = nose up (ArduPilot's RC docs)
        return rc.channel(channel).angle_in(pwm) / ANGLE_FULL_SCALE

    pwm = _pwm(msg, rc.throttle_channel)
    throttle = previous.throttle if pwm in (0, 65535) else (
        rc.channel(rc.throttle_channel).range_in(pwm) / THROTTLE_FULL_SCALE)
    return Sticks(roll=angle(rc.roll_channel, previous.roll),
                  pitch=angle(rc.pitch_channel, previous.pitch), throttle=throttle,
                  yaw=angle(rc.yaw_channel, previous.yaw))


def manual_target(kind: VehicleKind, behaviour: Behaviour, sticks: Sticks,
                  s: VehicleState, hover_thrust: float = 0.5,
                  rc: RcInputs = RcInputs()) -> NavTarget:
    """What the sticks mean in a manual mode: plane MANUAL = surfaces and throttle, FBWA = bank
    and pitch angles (LIM_ROLL_CD 45 deg, 20 deg pitch); copter STABILIZE = lean angles (30 deg,
    ANGLE_MAX) and collective, yaw stick as a rate; rover MANUAL = steering (front axle) and
    wheel speed (the throttle stick centred: below 1500 reverses, as ArduRover's).
    `hover_thrust`: the copter's collective that hovers (mid stick)."""
    if kind is VehicleKind.ROVER4WS:
        speed = (2.0 * sticks.throttle - 1.0) * WHEEL_FULL_SCALE_RAD_S
        command = Rover4wsCommand(sticks.roll * STEER_FULL_SCALE_RAD, 0.0, speed, speed, speed,
                                  speed)
        return ActuatorTarget(tuple(command.to_controls()))
    if kind is VehicleKind.PLANE and behaviour is Behaviour.MANUAL:
        if rc.plane is not None:  # ArduPlane: expo and the elevon mixer
            surfaces = rc.plane.surfaces(sticks.roll * ANGLE_FULL_SCALE,
                                         sticks.pitch * ANGLE_FULL_SCALE,
                                         sticks.throttle * THROTTLE_FULL_SCALE)
            return ActuatorTarget(tuple(surfaces.to_controls()))
        # SET_ACTUATOR_CONTROL_TARGET's sense: aileron (+ roll right), elevator (+ nose up),
        # rudder, throttle
        return ActuatorTarget((sticks.roll, sticks.pitch, sticks.yaw, sticks.throttle))
    if behaviour is Behaviour.ALT_HOLD and kind is VehicleKind.COPTER:
        return Hold(s.position_ned_m, s.yaw_rad)
    max_roll = math.radians(45.0 if kind is VehicleKind.PLANE else 30.0)
    max_pitch = math.radians(20.0 if kind is VehicleKind.PLANE else 30.0)
    q = euler_to_quaternion(sticks.roll * max_roll, sticks.pitch * max_pitch, s.yaw_rad)
    if kind is VehicleKind.COPTER:
        # ArduCopter's throttle curve: mid-stick hovers (THR_MID), full stick is full thrust
        t = sticks.throttle
        thrust = (2.0 * hover_thrust * t if t <= 0.5
                  else hover_thrust + (t - 0.5) * 2.0 * (1.0 - hover_thrust))
        rates: Vector3 | None = (0.0, 0.0, sticks.yaw * math.radians(90.0))
    else:
        thrust, rates = sticks.throttle, None
    return AttitudeTarget((q[0], q[1], q[2], q[3]), thrust, rates)
