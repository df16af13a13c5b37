"""The quadrotor controller's output as MAVLink messages (pymavlink's ardupilotmega dialect):
pure functions for the loop runner to send, stamped with the state's time.

Two paths, so one companion flies both autopilot flavours:

* **SET_ACTUATOR_CONTROL_TARGET** (id 139, group 0): the wrench itself, normalised by the
  Q4T's actuator contract (`mission_io.quadrotor`: roll, pitch, yaw torque in [−1, 1] of
  their full scales, thrust in [0, 1] of 4·T_max), straight to the autopilot's allocation.
  PX4 before 1.14 (and our SITL) take it in OFFBOARD. A real PX4 >= 1.14 ignores it (control
  allocation replaced the mixers) and ArduPilot never took it: use the attitude path there.

* **SET_ATTITUDE_TARGET** (id 82): the plan's attitude one step ahead as a quaternion (w, x,
  y, z; NED -> body FRD, ZYX Euler), its body rates and the collective. How the autopilots
  read it (their source, read):
  - ArduCopter GUIDED (`GCS_MAVLINK_Copter::handle_message_set_attitude_target`,
    ArduCopter/GCS_MAVLink_Copter.cpp; `ModeGuided::set_angle`, `angle_control_run`,
    mode_guided.cpp): ignored outside GUIDED; the throttle-ignore bit (64) makes it stop
    (`init`); the body rates are used all three (as the attitude's rate feed-forward) or
    none — a mixed mask stops it too; a quaternion not of unit length (±1e-3) stops it. The
    thrust field is a **climb rate** by default: 0.5 holds the altitude (its own vertical
    controller), 0.5..1 climbs up to WPNAV_SPEED_UP (default 250 cm/s), 0..0.5 descends up to
    WPNAV_SPEED_DN (default 150 cm/s). With GUID_OPTIONS bit 3 (8, "SetAttitudeTarget
    interprets Thrust As Thrust") it is the collective in [−1, 1] → `set_throttle_out`,
    which the motor layer linearises (MOT_THST_EXPO) to thrust over the motors' maximum.
    The command times out after GUID_TIMEOUT (3 s).
  - PX4 OFFBOARD (`MavlinkReceiver::handle_message_set_attitude_target`,
    src/modules/mavlink/mavlink_receiver.cpp): with the attitude bit (128) clear, the
    quaternion and the thrust (`fill_thrust`: thrust_body[2] = −thrust for a multicopter,
    normalised to the maximum thrust as THR_MDL_FAC models the motors) become the attitude
    setpoint; of the rates only the yaw rate is used (as the yaw feed-forward); with the
    attitude bit set, the three rates and the thrust become a rate setpoint.
  So `ThrustMeaning.NORMALISED` is PX4 and ArduCopter with GUID_OPTIONS bit 3;
  `ThrustMeaning.CLIMB_RATE` is ArduCopter's default, for which the plan's climb rate is
  sent (the autopilot then holds its own altitude loop; the MPC's thrust is not used).
  type_mask 0 (attitude, all three rates, thrust) is valid for both; without rates, 7.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.control.copter_mpc import CopterCommand
from companion.control.errors import ControlSettingsError
from mission_io import quadrotor as contract

#: ATTITUDE_TARGET_TYPEMASK (common.xml): a set bit means "ignore"
IGNORE_BODY_RATES = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                     | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                     | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
#: ArduCopter's defaults of WPNAV_SPEED_UP / WPNAV_SPEED_DN (AC_WPNav.cpp), m/s
ARDUCOPTER_SPEED_UP_M_S = 2.5
ARDUCOPTER_SPEED_DOWN_M_S = 1.5


class ThrustMeaning(enum.Enum):
    NORMALISED = "normalised"  # collective / full scale: PX4; ArduCopter with GUID_OPTIONS 8
    CLIMB_RATE = "climb_rate"  # ArduCopter GUIDED's default


@dataclass(frozen=True)
class AttitudeTargetSettings:
    """How the attitude path encodes the thrust field, and whether rates are sent.
    `thrust_full_scale_n`: the collective the autopilot's thrust 1.0 gives (the four motors'
    maximum); `speed_up_m_s` / `speed_down_m_s`: the autopilot's WPNAV_SPEED_UP / _DN."""

    thrust: ThrustMeaning = ThrustMeaning.NORMALISED
    thrust_full_scale_n: float = contract.THRUST_FULL_SCALE_N
    speed_up_m_s: float = ARDUCOPTER_SPEED_UP_M_S
    speed_down_m_s: float = ARDUCOPTER_SPEED_DOWN_M_S
    body_rates: bool = True

    def __post_init__(self) -> None:
        for name in ("thrust_full_scale_n", "speed_up_m_s", "speed_down_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ControlSettingsError(f"AttitudeTargetSettings.{name} must be > 0")


def quaternion_from_euler(roll_rad: float, pitch_rad: float,
                          yaw_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the ZYX Euler angles: q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ), the rotation
    body -> NED (the MAVLink attitude quaternion's convention)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def actuator_control_target(command: CopterCommand, time_usec: int, target_system: int,
                            target_component: int
                            ) -> mavlink.MAVLink_set_actuator_control_target_message:
    """SET_ACTUATOR_CONTROL_TARGET group 0 with the wrench normalised by the contract
    (clipped to its ranges)."""
    return mavlink.MAVLink_set_actuator_control_target_message(
        int(time_usec), 0, target_system, target_component,
        command.actuator_command().to_controls())


def thrust_field(command: CopterCommand, settings: AttitudeTargetSettings) -> float:
    """The SET_ATTITUDE_TARGET thrust value for `command` (module docstring)."""
    if settings.thrust is ThrustMeaning.NORMALISED:
        return min(max(command.thrust_n / settings.thrust_full_scale_n, 0.0), 1.0)
    climb = command.climb_rate_m_s  # ArduCopter's mapping, inverted
    value = (0.5 + climb / (2.0 * settings.speed_up_m_s) if climb >= 0.0
             else 0.5 + climb / (2.0 * settings.speed_down_m_s))
    return min(max(value, 0.0), 1.0)


def attitude_target(command: CopterCommand, time_boot_ms: int, target_system: int,
                    target_component: int, settings: AttitudeTargetSettings | None = None
                    ) -> mavlink.MAVLink_set_attitude_target_message:
    """SET_ATTITUDE_TARGET: the plan's next attitude, body rates (unless
    `settings.body_rates` is off) and the thrust field as `settings.thrust` says."""
    s = settings or AttitudeTargetSettings()
    q = quaternion_from_euler(command.roll_rad, command.pitch_rad, command.yaw_rad)
    rates = ((command.roll_rate_rad_s, command.pitch_rate_rad_s, command.yaw_rate_rad_s)
             if s.body_rates else (0.0, 0.0, 0.0))
    return mavlink.MAVLink_set_attitude_target_message(
        int(time_boot_ms), target_system, target_component, 0 if s.body_rates else
        IGNORE_BODY_RATES, list(q), rates[0], rates[1], rates[2], thrust_field(command, s))
