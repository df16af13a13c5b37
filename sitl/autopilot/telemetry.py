"""Telemetry: which messages stream at what rate (MAV_CMD_SET_MESSAGE_INTERVAL), which can be
asked for once (MAV_CMD_REQUEST_MESSAGE), and how each one is built from the vehicle's state.

`Telemetry` is one autopilot's registry of all that; `StreamScheduler` its rates; the functions
below build each message from plain values. Rates run on simulated time (integer microseconds,
so no drift and the same schedule in every run). A message is encoded only when it is due; the
due check per step is one integer compare against the earliest due time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.protocol.command import CommandServer
from mission_io.protocol.common import Message
from sitl.autopilot.modes import Behaviour, Flavour, VehicleKind
from sitl.autopilot.vehicle import Battery, VehicleState
from sitl.plants.rigid_body import rotation_body_to_ned

if TYPE_CHECKING:
    from sitl.autopilot.core import Autopilot

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
VFR_HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
TERRAIN_REPORT = mavlink.MAVLINK_MSG_ID_TERRAIN_REPORT
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
ACTUATOR_OUTPUT_STATUS = mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
WHEEL_DISTANCE = mavlink.MAVLINK_MSG_ID_WHEEL_DISTANCE
NAV_CONTROLLER_OUTPUT = mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT
NAMED_VALUE_FLOAT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT

#: Default rates (Hz) at boot; 0 = off until asked for. HEARTBEAT is sent by the link itself
#: (1 Hz of wall-clock time, so MAVSDK's 3 s link-loss timer never fires at a speed-up).
DEFAULT_RATES_HZ: dict[int, float] = {
    SYS_STATUS: 1.0,
    SYSTEM_TIME: 1.0,
    GPS_RAW_INT: 2.0,
    ATTITUDE: 10.0,
    ATTITUDE_QUATERNION: 10.0,
    LOCAL_POSITION_NED: 10.0,
    GLOBAL_POSITION_INT: 10.0,
    MISSION_CURRENT: 1.0,
    VFR_HUD: 4.0,
    TERRAIN_REPORT: 1.0,
    BATTERY_STATUS: 1.0,
    HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 1.0,
    ODOMETRY: 10.0,
    ACTUATOR_OUTPUT_STATUS: 0.0,
    WHEEL_DISTANCE: 0.0,
    NAV_CONTROLLER_OUTPUT: 2.0,
    NAMED_VALUE_FLOAT: 0.0,  # the rover's wheel slip (`wheel_slip`)
}
_NEVER = 1 << 62
#: the gated state of a lockstep run, at the closed loop's rate
LOCKSTEP_ODOMETRY_HZ = 50.0

_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_TERRAIN
)
# (major, minor, patch) reported in AUTOPILOT_VERSION: recent releases of each
_VERSIONS = {Flavour.ARDUPILOT: (4, 5, 7), Flavour.PX4: (1, 15, 0)}


def initial_rates(kind: VehicleKind, lockstep: bool,
                  overrides: Mapping[int, float] | None = None) -> dict[int, float]:
    """The boot rates (Hz) of a vehicle: `DEFAULT_RATES_HZ`, the rover's wheel and actuator
    feedback, ODOMETRY at the closed loop's rate in lockstep, then `overrides`."""
    rates = dict(DEFAULT_RATES_HZ)
    if kind is VehicleKind.ROVER4WS:
        rates[WHEEL_DISTANCE] = 10.0
        rates[ACTUATOR_OUTPUT_STATUS] = 10.0
        rates[NAMED_VALUE_FLOAT] = 10.0
    if lockstep:
        rates[ODOMETRY] = LOCKSTEP_ODOMETRY_HZ
    rates.update(overrides or {})
    return rates


class Telemetry:
    """One autopilot's telemetry registry: its streams and their rates, the messages a ground
    station may request once, and the builder of each from the autopilot's state."""

    def __init__(self, ap: Autopilot, rates_hz: Mapping[int, float]) -> None:
        self._ap = ap
        self.streams = StreamScheduler(dict(rates_hz))

    def provide(self, commands: CommandServer) -> None:
        """Register every message this vehicle can build for MAV_CMD_REQUEST_MESSAGE."""
        provide = commands.provide_message
        provide(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, self.autopilot_version)
        provide(mavlink.MAVLINK_MSG_ID_HEARTBEAT, self.heartbeat_message)
        for msg_id in self.streams.streams:
            if msg_id != NAMED_VALUE_FLOAT:  # many values under one id: a stream only
                provide(msg_id, self._builder(msg_id))

    def _builder(self, msg_id: int) -> Callable[[], Message | None]:
        return lambda: self.build(msg_id)

    def collect(self, now_us: int, out: list[Message]) -> bool:
        """Append the messages due at `now_us` to `out`; True if ODOMETRY was among them."""
        due = self.streams.due(now_us)
        for msg_id in due:
            if msg_id == NAMED_VALUE_FLOAT:
                out.extend(self.named_values())
                continue
            msg = self.build(msg_id)
            if msg is not None:
                out.append(msg)
        return ODOMETRY in due

    def named_values(self) -> list[Message]:
        """The NAMED_VALUE_FLOAT stream: the rover's per-wheel slip as its plant computes it
        (`sitl.plants.rover4ws.WheelSlip`): SLIP_FL, SLIP_FR, SLIP_RL, SLIP_RR the
        longitudinal slip ratios, SLIPA_FL .. SLIPA_RR the lateral slip angles (rad)."""
        ap = self._ap
        if ap.kind is not VehicleKind.ROVER4WS:
            return []
        slip = ap.vehicle.plant.slip(ap.vehicle.x)
        return wheel_slip(ap.clock.time_boot_ms, slip.ratio, slip.angle_rad)

    def heartbeat_fields(self) -> dict[str, int]:
        """mav_type, autopilot, base_mode, custom_mode, system_status of our HEARTBEAT."""
        ap = self._ap
        b = ap.behaviour
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if b is not Behaviour.MANUAL:
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if b in (Behaviour.MANUAL, Behaviour.STABILIZE, Behaviour.ALT_HOLD):
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if b in (Behaviour.GUIDED, Behaviour.AUTO, Behaviour.RTL, Behaviour.LAND,
                 Behaviour.TAKEOFF, Behaviour.HOLD, Behaviour.CIRCLE):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if b in (Behaviour.AUTO, Behaviour.RTL, Behaviour.LAND, Behaviour.TAKEOFF):
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if ap.crashed:
            status = mavlink.MAV_STATE_EMERGENCY
        elif ap.failsafe.active:
            status = mavlink.MAV_STATE_CRITICAL
        elif ap.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return {"mav_type": ap.kind.mav_type, "autopilot": ap.flavour.mav_autopilot,
                "base_mode": base, "custom_mode": ap.mode.custom_mode,
                "system_status": status}

    def heartbeat_message(self) -> Message:
        f = self.heartbeat_fields()
        return mavlink.MAVLink_heartbeat_message(f["mav_type"], f["autopilot"], f["base_mode"],
                                                 f["custom_mode"], f["system_status"], 3)

    def autopilot_version(self) -> Message:
        ap = self._ap
        major, minor, patch = _VERSIONS[ap.flavour]
        version = major << 24 | minor << 16 | patch << 8 | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        encoding = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                    if ap.flavour is Flavour.ARDUPILOT
                    else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES | encoding, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            ap.system_id)

    def home_position(self) -> Message:
        ap = self._ap
        h = ap.home
        return home_position(h.lat_deg, h.lon_deg, h.alt_amsl_m, h.ned_m, ap.clock.time_usec)

    def build(self, msg_id: int) -> Message | None:
        """One telemetry message built now (None if this vehicle has no such stream)."""
        ap = self._ap
        clock = ap.clock
        if msg_id == ODOMETRY:
            return odometry(clock.time_usec, ap.state())
        if msg_id == ATTITUDE:
            return attitude(clock.time_boot_ms, ap.state())
        if msg_id == ATTITUDE_QUATERNION:
            return attitude_quaternion(clock.time_boot_ms, ap.state())
        if msg_id == GLOBAL_POSITION_INT:
            return global_position_int(clock.time_boot_ms, ap.state(), ap.home.alt_amsl_m)
        if msg_id == LOCAL_POSITION_NED:
            return local_position_ned(clock.time_boot_ms, ap.state())
        if msg_id == VFR_HUD:
            return vfr_hud(ap.state())
        if msg_id == SYS_STATUS:
            fs = ap.failsafe
            status = Status(armable=not ap.armed and not ap.arm_problem(),
                            fence_enabled=fs.fence_enabled(),
                            fence_breached=fs.fence_breached,
                            gps_ok=ap.time_s >= ap.settings.gps_fix_delay_s,
                            terrain_ok=ap.state().terrain_known)
            return sys_status(ap.vehicle.battery, status)
        if msg_id == BATTERY_STATUS:
            low, critical = ap.failsafe.battery_levels(ap.vehicle.battery)
            return battery_status(ap.vehicle.battery, low, critical)
        if msg_id == SYSTEM_TIME:
            unix_us = round(ap.settings.unix_boot_s * 1e6) + clock.time_usec
            return system_time(unix_us, clock.time_boot_ms)
        if msg_id == GPS_RAW_INT:
            return gps_raw_int(clock.time_usec, ap.state(),
                               ap.time_s >= ap.settings.gps_fix_delay_s)
        if msg_id == HOME_POSITION:
            return self.home_position()
        if msg_id == EXTENDED_SYS_STATE:
            return extended_sys_state(ap.landed_state())
        if msg_id == MISSION_CURRENT:
            return ap.mission_current_message()
        if msg_id == TERRAIN_REPORT:
            return terrain_report(ap.state())
        if msg_id == ACTUATOR_OUTPUT_STATUS:
            return actuator_output_status(clock.time_usec, ap.vehicle.actuator_outputs())
        if msg_id == NAV_CONTROLLER_OUTPUT:
            nav_status = getattr(ap.vehicle.controller, "nav_status", None)
            return nav_controller_output(nav_status()) if nav_status is not None else None
        if msg_id == WHEEL_DISTANCE:
            if ap.kind is not VehicleKind.ROVER4WS:
                return None
            return wheel_distance(clock.time_usec, list(ap.vehicle.odometer_m))
        return None


class StreamScheduler:
    """Per-message intervals in µs of simulated time and their next due times."""

    def __init__(self, rates_hz: dict[int, float]) -> None:
        self._default_us = {msg_id: _interval_us(rate) for msg_id, rate in rates_hz.items()}
        self._interval_us = dict(self._default_us)
        self._next_us: dict[int, int] = {m: 0 for m, i in self._interval_us.items() if i > 0}
        self._earliest_us = 0 if self._next_us else _NEVER

    @property
    def streams(self) -> frozenset[int]:
        return frozenset(self._interval_us)

    def interval_us(self, msg_id: int) -> int:
        """Current interval (µs); -1 when the stream is off, 0 for an unknown message."""
        value = self._interval_us.get(msg_id)
        if value is None:
            return 0
        return value if value > 0 else -1

    def set_interval(self, msg_id: int, interval_us: float, now_us: int) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default, > 0 sets.
        False for a message this vehicle cannot stream."""
        if msg_id not in self._interval_us or not math.isfinite(interval_us):
            return False
        if interval_us == 0:
            value = self._default_us[msg_id]
        elif interval_us < 0:
            value = 0
        else:
            value = max(int(interval_us), 1000)  # at most 1 kHz
        self._interval_us[msg_id] = value
        if value > 0:
            self._next_us[msg_id] = now_us  # the first one goes out at once
        else:
            self._next_us.pop(msg_id, None)
        self._earliest_us = min(self._next_us.values(), default=_NEVER)
        return True

    def due(self, now_us: int) -> list[int]:
        """Messages due at `now_us` (advances their schedule)."""
        if now_us < self._earliest_us:
            return []
        out = []
        earliest = _NEVER
        for msg_id, next_us in self._next_us.items():
            if now_us >= next_us:
                out.append(msg_id)
                interval = self._interval_us[msg_id]
                next_us += interval
                if next_us <= now_us:  # fell behind (a long lockstep stall): no burst
                    next_us = now_us + interval
                self._next_us[msg_id] = next_us
            if next_us < earliest:
                earliest = next_us
        self._earliest_us = earliest
        return out


def _interval_us(rate_hz: float) -> int:
    return 0 if rate_hz <= 0 else round(1e6 / rate_hz)


# --------------------------------------------------------------------------- builders

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_TERRAIN
)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


@dataclass(frozen=True, slots=True)
class Status:
    """What SYS_STATUS says beyond the battery: pre-arm checks passing, the fence."""

    armable: bool
    fence_enabled: bool
    fence_breached: bool
    gps_ok: bool
    terrain_ok: bool = True  # over the terrain (the DEM covers the vehicle's position)


def sys_status(battery: Battery, status: Status) -> Message:
    present = SENSORS | PREARM | (GEOFENCE if status.fence_enabled else 0)
    health = SENSORS | (PREARM if status.armable else 0)
    if not status.gps_ok:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    if not status.terrain_ok:
        health &= ~mavlink.MAV_SYS_STATUS_TERRAIN
    # ArduPilot reports the fence healthy unless it has failed (AP_Fence::sys_status_failed),
    # present or not; MAVProxy prints "fence breach" when that bit drops.
    if not (status.fence_enabled and status.fence_breached):
        health |= GEOFENCE
    return mavlink.MAVLink_sys_status_message(
        present, present, health, 100, round(battery.voltage_v * 1000),
        round(battery.current_a * 100), round(battery.remaining * 100), 0, 0, 0, 0, 0, 0)


def system_time(unix_usec: int, time_boot_ms: int) -> Message:
    return mavlink.MAVLink_system_time_message(unix_usec, time_boot_ms)


def gps_raw_int(time_usec: int, s: VehicleState, fix: bool) -> Message:
    vel = round(s.groundspeed_m_s * 100)
    cog = round(math.degrees(math.atan2(s.velocity_ned_m_s[1], s.velocity_ned_m_s[0])) * 100)
    return mavlink.MAVLink_gps_raw_int_message(
        time_usec, 3 if fix else 0, _deg_e7(s.lat_deg), _deg_e7(s.lon_deg),
        round(s.alt_amsl_m * 1000), 80, 120, min(vel, 65534), cog % 36000, 14 if fix else 0)


def attitude(time_boot_ms: int, s: VehicleState) -> Message:
    (roll, pitch, yaw), (p, q, r) = s.euler_rad, s.rates_rad_s
    return mavlink.MAVLink_attitude_message(time_boot_ms, roll, pitch, yaw, p, q, r)


def attitude_quaternion(time_boot_ms: int, s: VehicleState) -> Message:
    qw, qx, qy, qz = s.quaternion
    p, q, r = s.rates_rad_s
    return mavlink.MAVLink_attitude_quaternion_message(time_boot_ms, qw, qx, qy, qz, p, q, r)


def local_position_ned(time_boot_ms: int, s: VehicleState) -> Message:
    (n, e, d), (vn, ve, vd) = s.position_ned_m, s.velocity_ned_m_s
    return mavlink.MAVLink_local_position_ned_message(time_boot_ms, n, e, d, vn, ve, vd)


def global_position_int(time_boot_ms: int, s: VehicleState, home_alt_amsl_m: float) -> Message:
    vn, ve, vd = s.velocity_ned_m_s
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms, _deg_e7(s.lat_deg), _deg_e7(s.lon_deg), round(s.alt_amsl_m * 1000),
        round((s.alt_amsl_m - home_alt_amsl_m) * 1000), _cm(vn), _cm(ve), _cm(vd),
        _heading_cdeg(s.yaw_rad))


def vfr_hud(s: VehicleState) -> Message:
    return mavlink.MAVLink_vfr_hud_message(
        s.airspeed_m_s, s.groundspeed_m_s, _heading_cdeg(s.yaw_rad) // 100,
        round(s.throttle * 100), s.alt_amsl_m, -s.velocity_ned_m_s[2])


def terrain_report(s: VehicleState, spacing_m: int = 100) -> Message:
    """Off the terrain the report says "unavailable" as common.xml has it, spacing 0, and gives
    the last known ground the vehicle keeps using, as ArduPilot's AP_Terrain does when it
    extrapolates (send_terrain_report)."""
    return mavlink.MAVLink_terrain_report_message(
        _deg_e7(s.lat_deg), _deg_e7(s.lon_deg), spacing_m if s.terrain_known else 0,
        s.ground_amsl_m, s.height_agl_m, 0, 1)


def battery_status(battery: Battery, low: bool, critical: bool) -> Message:
    millivolts = round(battery.voltage_v * 1000)
    # voltages[0] carries the total when cell voltages are unknown (common.xml); above
    # 65534 mV the rest spills into the next entries.
    voltages = []
    remaining = millivolts
    for _ in range(10):
        if remaining <= 0:
            voltages.append(65535)
            continue
        chunk = min(remaining, 65534)
        voltages.append(chunk)
        remaining -= chunk
    charge = (mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL if critical
              else mavlink.MAV_BATTERY_CHARGE_STATE_LOW if low
              else mavlink.MAV_BATTERY_CHARGE_STATE_OK)
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
        round(battery.current_a * 100), round(battery.consumed_ah * 1000),
        round(battery.energy_j / 100), round(battery.remaining * 100), 0, charge)


def home_position(lat_deg: float, lon_deg: float, alt_amsl_m: float,
                  home_ned_m: tuple[float, float, float], time_usec: int) -> Message:
    return mavlink.MAVLink_home_position_message(
        _deg_e7(lat_deg), _deg_e7(lon_deg), round(alt_amsl_m * 1000), home_ned_m[0],
        home_ned_m[1], home_ned_m[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec)


def extended_sys_state(landed_state: int) -> Message:
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state)


def mission_current(seq: int, total: int, state: int, in_mission_mode: bool) -> Message:
    return mavlink.MAVLink_mission_current_message(seq, total, state,
                                                   1 if in_mission_mode else 2)


def odometry(time_usec: int, s: VehicleState) -> Message:
    """Pose in MAV_FRAME_LOCAL_NED, velocity and rates in the body (MAV_FRAME_BODY_FRD), as
    common.xml defines ODOMETRY's child frame."""
    n, e, d = s.position_ned_m
    qw, qx, qy, qz = s.quaternion
    vn, ve, vd = s.velocity_ned_m_s
    # body velocity = R^T v_ned
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation_body_to_ned(qw, qx, qy, qz)
    vx = r11 * vn + r21 * ve + r31 * vd
    vy = r12 * vn + r22 * ve + r32 * vd
    vz = r13 * vn + r23 * ve + r33 * vd
    p, q, r = s.rates_rad_s
    return mavlink.MAVLink_odometry_message(
        time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, n, e, d,
        [qw, qx, qy, qz], vx, vy, vz, p, q, r, _UNKNOWN_COVARIANCE, _UNKNOWN_COVARIANCE, 0,
        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)


_UNKNOWN_COVARIANCE = [math.nan] + [0.0] * 20  # common.xml: NaN first = unknown


def actuator_output_status(time_usec: int, outputs: list[float]) -> Message:
    values = list(outputs[:32]) + [0.0] * (32 - min(len(outputs), 32))
    active = (1 << min(len(outputs), 32)) - 1
    return mavlink.MAVLink_actuator_output_status_message(time_usec, active, values)


def wheel_distance(time_usec: int, distances_m: list[float]) -> Message:
    values = list(distances_m[:16]) + [0.0] * (16 - len(distances_m[:16]))
    return mavlink.MAVLink_wheel_distance_message(time_usec, len(distances_m[:16]), values)


WHEELS = ("FL", "FR", "RL", "RR")


def wheel_slip(time_boot_ms: int, ratios: tuple[float, ...], angles_rad: tuple[float, ...]
               ) -> list[Message]:
    """NAMED_VALUE_FLOAT SLIP_<wheel> (longitudinal slip ratio) and SLIPA_<wheel> (slip
    angle, rad), wheels FL, FR, RL, RR."""
    out = [mavlink.MAVLink_named_value_float_message(time_boot_ms, f"SLIP_{w}".encode(), r)
           for w, r in zip(WHEELS, ratios, strict=True)]
    out += [mavlink.MAVLink_named_value_float_message(time_boot_ms, f"SLIPA_{w}".encode(), a)
            for w, a in zip(WHEELS, angles_rad, strict=True)]
    return out


def _deg_e7(deg: float) -> int:
    return round(deg * 1e7)


def _cm(value_m: float) -> int:
    return max(-32768, min(32767, round(value_m * 100)))


def _heading_cdeg(yaw_rad: float) -> int:
    return round(math.degrees(yaw_rad) * 100) % 36000


def nav_controller_output(status: object) -> Message:
    """From an onboard controller's `nav_status()` (sitl.onboard.targets.NavStatus, SI)."""
    roll, pitch, bearing, target_bearing, dist, alt_err, aspd_err, xtrack = (
        float(v) for v in status)  # type: ignore[attr-defined]
    return mavlink.MAVLink_nav_controller_output_message(
        math.degrees(roll), math.degrees(pitch), round(math.degrees(bearing)),
        round(math.degrees(target_bearing)), min(max(round(dist), 0), 65535), alt_err,
        aspd_err, xtrack)
