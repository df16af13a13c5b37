"""The parameter table and the MAVLink parameter protocol (vehicle side, sans-I/O).

Names, units and defaults are the autopilots' own where they exist (ArduPilot parameter docs,
PX4 parameter reference), so a ground station's or MAVSDK's PARAM_SET does what it does on the
real autopilot: MAVSDK's `set_takeoff_altitude` on PX4 is PARAM_SET MIS_TAKEOFF_ALT and waits for
the PARAM_VALUE echo (docs/peers.md). `SIM_*` are the SITL's own (after ArduPilot SITL's names).

Value encoding on the wire (PARAM_VALUE.param_value is a float): ArduPilot casts integers to
float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST); PX4 copies the integer's bytes into the
float (PARAM_ENCODE_BYTEWISE). `ParamServer` does what the flavour does.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.protocol.common import Message
from sitl.autopilot.modes import Flavour, VehicleKind
from sitl.errors import RequestError, SettingsError

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT8 = mavlink.MAV_PARAM_TYPE_INT8

_INT_RANGES = {
    mavlink.MAV_PARAM_TYPE_UINT8: (0, 2**8 - 1),
    mavlink.MAV_PARAM_TYPE_INT8: (-(2**7), 2**7 - 1),
    mavlink.MAV_PARAM_TYPE_UINT16: (0, 2**16 - 1),
    mavlink.MAV_PARAM_TYPE_INT16: (-(2**15), 2**15 - 1),
    mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    mavlink.MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    default: float
    type: int = REAL32

    def __post_init__(self) -> None:
        if not 1 <= len(self.name) <= 16:
            raise SettingsError(f"parameter name {self.name!r} must be 1-16 characters")
        if self.type != REAL32 and self.type not in _INT_RANGES:
            raise SettingsError(f"{self.name}: unsupported MAV_PARAM_TYPE {self.type}")


P = ParamSpec

# The SITL's plant variation, both flavours (sitl.plants.variation; applied at once, in flight too)
_SIM_VARIATION = (
    P("SIM_MASS_SCALE", 1.0),  # the plant's mass and inertia x this
    P("SIM_AERO_SCALE", 1.0),  # its aerodynamics (copter: drag; rover: tyre stiffness) x this
)

# --- ArduPilot -------------------------------------------------------------------------------
_AP_COMMON = (
    P("SYSID_THISMAV", 1, INT16),
    P("SYSID_MYGCS", 255, INT16),
    P("ARMING_CHECK", 1, INT32),
    P("BATT_MONITOR", 4, INT8),
    P("BATT_CAPACITY", 5000, INT32),  # mAh
    P("BATT_LOW_VOLT", 0.0),  # V; 0 = not used
    P("BATT_LOW_MAH", 750.0),  # remaining mAh that counts as low (0 = not used)
    P("BATT_CRT_MAH", 0.0),
    P("BATT_FS_LOW_ACT", 2, INT8),  # copter/plane: 2 = RTL (ArduPilot's default is 0, none)
    P("BATT_ARM_MAH", 0.0),  # arming needs this much left (0 = not checked)
    P("FENCE_ENABLE", 0, INT8),
    P("FENCE_TYPE", 7, INT8),  # bits: 1 max altitude, 2 circle, 4 polygon
    P("FENCE_ACTION", 1, INT8),  # 0 report only, 1 RTL, 2 land (copter) / hold, 4 brake/hold
    P("FENCE_ALT_MAX", 100.0),  # m above home
    P("FENCE_RADIUS", 300.0),  # m, the home-centred circle of FENCE_TYPE bit 2
    P("FS_GCS_ENABL", 0, INT8),  # 0 off; 1 RTL on GCS heartbeat loss
    P("FS_GCS_TIMEOUT", 5.0),  # s
    P("RC_OVERRIDE_TIME", 3.0),  # s an RC_CHANNELS_OVERRIDE stays valid
    P("GUID_TIMEOUT", 3.0),  # s a GUIDED velocity/attitude/actuator setpoint stays valid
    P("SIM_BATT_CAP_AH", 5.0),  # the simulated battery's real capacity
    P("SIM_SPEEDUP", 1.0),  # the clock's speed-up, read and set at run time (not in lockstep)
    *_SIM_VARIATION,
)
_AP_PLANE = (
    P("AIRSPEED_CRUISE", 12.0),  # m/s (MH900 cruise, docs/paper.md)
    P("AIRSPEED_MIN", 10.0),
    P("AIRSPEED_MAX", 18.0),
    P("TRIM_THROTTLE", 69, INT8),  # % (the plant's 12 m/s trim)
    P("WP_RADIUS", 30.0),  # m
    P("WP_LOITER_RAD", 60.0),
    P("RTL_RADIUS", 0.0),  # 0 = WP_LOITER_RAD
    P("ALT_HOLD_RTL", 5000, INT32),  # cm above home; -1 = current
    P("TKOFF_ALT", 30.0),  # m above home
    P("TKOFF_LVL_PITCH", 15.0),  # deg, the least pitch of the climb-out (NAV_TAKEOFF param1)
    P("LIM_ROLL_CD", 4500, INT16),
    P("NAVL1_PERIOD", 17.0),
    P("FS_LONG_ACTN", 1, INT8),  # RC loss: 1 RTL
    P("FS_LONG_TIMEOUT", 5.0),
    P("LAND_FLARE_ALT", 3.0),  # m above the land point: the flare starts (or, earlier,
    P("LAND_FLARE_SEC", 2.0),  # this long before touching down at the approach's sink rate)
)
_AP_COPTER = (
    P("WPNAV_SPEED", 500.0),  # cm/s
    P("WPNAV_SPEED_UP", 250.0),
    P("WPNAV_SPEED_DN", 150.0),
    P("WPNAV_RADIUS", 200.0),  # cm
    P("RTL_ALT", 1500, INT32),  # cm above home
    P("RTL_ALT_FINAL", 0, INT32),  # cm; 0 = land
    P("RTL_SPEED", 0, INT16),  # cm/s; 0 = WPNAV_SPEED
    P("LAND_SPEED", 50, INT16),  # cm/s
    P("PILOT_TKOFF_ALT", 0.0),
    P("ANGLE_MAX", 3000, INT16),  # cdeg
    P("FS_THR_ENABLE", 1, INT8),
    P("DISARM_DELAY", 10, INT8),
    P("AUTO_OPTIONS", 0, INT32),  # bit 0: allow arming in AUTO
    P("CIRCLE_RADIUS", 1000.0),  # cm
)
_AP_ROVER = (
    P("CRUISE_SPEED", 1.0),  # m/s
    P("WP_SPEED", 0.0),  # 0 = CRUISE_SPEED
    P("WP_RADIUS", 1.0),
    P("RTL_SPEED", 0.0),
    P("MIS_DONE_BEHAVE", 0, INT8),  # 0 HOLD
    P("FS_THR_ENABLE", 1, INT8),
)

# --- PX4 -------------------------------------------------------------------------------------
_PX4_COMMON = (
    P("MAV_SYS_ID", 1, INT32),
    P("MAV_COMP_ID", 1, INT32),
    P("NAV_ACC_RAD", 10.0),
    P("NAV_LOITER_RAD", 60.0),
    P("MIS_TAKEOFF_ALT", 2.5),  # m above home
    P("RTL_RETURN_ALT", 60.0),
    P("RTL_DESCEND_ALT", 30.0),
    P("RTL_LAND_DELAY", 0.0),  # s; -1 = stay up
    P("COM_OF_LOSS_T", 1.0),  # s without offboard setpoints before the failsafe
    P("COM_OBL_RC_ACT", 0, INT32),  # 0 position (-> hold without RC), 3 return, 4 land, 5 hold
    P("COM_DL_LOSS_T", 10, INT32),  # s
    P("NAV_DLL_ACT", 0, INT32),  # 0 off, 1 hold, 2 return, 3 land
    P("COM_RC_LOSS_T", 0.5),
    P("NAV_RCL_ACT", 2, INT32),  # RC loss: 1 hold, 2 return, 3 land
    P("COM_DISARM_LAND", 2.0),  # s after landing
    P("COM_LOW_BAT_ACT", 3, INT32),  # 0 warn, 2 land, 3 return at low / land at critical
    P("BAT_LOW_THR", 0.15),
    P("BAT_CRIT_THR", 0.07),
    P("BAT1_CAPACITY", 5000.0),  # mAh
    P("BAT1_N_CELLS", 6, INT32),
    P("COM_ARM_BAT_MIN", 0.0),  # fraction needed to arm (0 = not checked)
    P("GF_ACTION", 2, INT32),  # 0 none, 1 warn, 2 hold, 3 return, 5 land
    P("GF_MAX_HOR_DIST", 0.0),  # m from home; 0 = off
    P("GF_MAX_VER_DIST", 0.0),
    P("SIM_BATT_CAP_AH", 5.0),
    *_SIM_VARIATION,
)
_PX4_PLANE = (
    P("FW_AIRSPD_TRIM", 12.0),
    P("FW_AIRSPD_MIN", 10.0),
    P("FW_AIRSPD_MAX", 18.0),
    P("FW_R_LIM", 45.0),
    P("FW_THR_TRIM", 0.69),
    P("FW_TKO_PITCH_MIN", 10.0),  # deg, the least pitch of the climb-out
)
_PX4_COPTER = (
    P("MPC_XY_CRUISE", 5.0),
    P("MPC_XY_VEL_MAX", 12.0),
    P("MPC_Z_VEL_MAX_UP", 3.0),
    P("MPC_Z_VEL_MAX_DN", 1.5),
    P("MPC_LAND_SPEED", 0.7),
    P("MPC_TKO_SPEED", 1.5),
    P("MPC_TILTMAX_AIR", 45.0),
)
_PX4_ROVER = (
    P("GND_SPEED_TRIM", 1.0),
    P("GND_SPEED_MAX", 1.6),
)

_TABLES: dict[tuple[Flavour, VehicleKind], tuple[ParamSpec, ...]] = {
    (Flavour.ARDUPILOT, VehicleKind.PLANE): _AP_COMMON + _AP_PLANE,
    (Flavour.ARDUPILOT, VehicleKind.COPTER): _AP_COMMON + _AP_COPTER,
    (Flavour.ARDUPILOT, VehicleKind.ROVER4WS): _AP_COMMON + _AP_ROVER,
    (Flavour.PX4, VehicleKind.PLANE): _PX4_COMMON + _PX4_PLANE,
    (Flavour.PX4, VehicleKind.COPTER): _PX4_COMMON + _PX4_COPTER,
    (Flavour.PX4, VehicleKind.ROVER4WS): _PX4_COMMON + _PX4_ROVER,
}
# The copter accepts a waypoint closer in than a plane (PX4's NAV_ACC_RAD default of 10 m is
# a fixed-wing number; PX4 multicopters track through it with their position controller).
_OVERRIDES: dict[tuple[Flavour, VehicleKind], dict[str, float]] = {
    (Flavour.PX4, VehicleKind.COPTER): {"NAV_ACC_RAD": 2.0},
    (Flavour.PX4, VehicleKind.ROVER4WS): {"NAV_ACC_RAD": 1.0},
    (Flavour.PX4, VehicleKind.PLANE): {"NAV_ACC_RAD": 30.0, "MIS_TAKEOFF_ALT": 30.0},
}


def param_specs(flavour: Flavour, vehicle: VehicleKind) -> tuple[ParamSpec, ...]:
    overrides = _OVERRIDES.get((flavour, vehicle), {})
    specs = tuple(P(s.name, overrides.get(s.name, s.default), s.type)
                  for s in _TABLES[(flavour, vehicle)])
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise SettingsError("duplicate parameter names")
    return specs


def _coerce(value: float, ptype: int) -> float:
    if ptype == REAL32:
        return float(struct.unpack("<f", struct.pack("<f", value))[0])
    lo, hi = _INT_RANGES[ptype]
    return float(min(max(round(value), lo), hi))


class ParamStore:
    """Parameter values by name, in table order (PARAM_VALUE.param_index is the position)."""

    def __init__(self, specs: tuple[ParamSpec, ...],
                 initial: dict[str, float] | None = None) -> None:
        self._specs = {s.name: s for s in specs}
        self._names = [s.name for s in specs]
        self._values = {s.name: _coerce(s.default, s.type) for s in specs}
        self._listeners: list[Callable[[str, float], None]] = []
        self._guards: dict[str, Callable[[float], None]] = {}
        for name, value in (initial or {}).items():
            self.set(name, value)

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._names)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def get(self, name: str) -> float:
        return self._values[name]

    def get_or(self, name: str, default: float) -> float:
        return self._values.get(name, default)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def set(self, name: str, value: float) -> float:
        """Set (coerced to the parameter's type); returns the stored value. KeyError if unknown,
        ValueError if not finite or refused by the parameter's guard (the value is unchanged)."""
        spec = self._specs[name]
        if not math.isfinite(value):
            raise SettingsError(f"{name}: {value} is not a number")
        stored = _coerce(value, spec.type)
        guard = self._guards.get(name)
        if guard is not None:
            guard(stored)
        self._values[name] = stored
        for listener in self._listeners:
            listener(name, stored)
        return stored

    def on_change(self, listener: Callable[[str, float], None]) -> None:
        self._listeners.append(listener)

    def guard(self, name: str, check: Callable[[float], None]) -> None:
        """`check(value)` runs before `name` is set and refuses it by raising ValueError (whose
        text a PARAM_SET's STATUSTEXT then carries)."""
        self._guards[name] = check


def _name_of(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class ParamServer:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE (sans-I/O)."""

    def __init__(self, store: ParamStore, flavour: Flavour) -> None:
        self.store = store
        self.bytewise = flavour is Flavour.PX4

    def encode(self, name: str) -> float:
        value = self.store.get(name)
        ptype = self.store.spec(name).type
        if ptype == REAL32 or not self.bytewise:
            return value
        fmt = {mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
               mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
               mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i"}[ptype]
        raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
        return float(struct.unpack("<f", raw)[0])

    def decode(self, wire_value: float, ptype: int) -> float:
        """The number a PARAM_SET means (bytewise for PX4 integer types)."""
        if ptype == REAL32 or not self.bytewise or ptype not in _INT_RANGES:
            return float(wire_value)
        raw = struct.pack("<f", wire_value)
        fmt = {mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
               mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
               mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i"}[ptype]
        size = struct.calcsize(fmt)
        return float(struct.unpack(fmt, raw[:size])[0])

    def value_message(self, name: str) -> Message:
        store = self.store
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), self.encode(name), store.spec(name).type, len(store),
            store.index(name))

    def all_values(self) -> list[Message]:
        return [self.value_message(name) for name in self.store]

    def handle(self, msg: Message) -> tuple[list[Message], str]:
        """The replies to a parameter message, and a STATUSTEXT reason ("" if none)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return self.all_values(), ""
        if kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            name = (self.store.name_at(index) if index >= 0
                    else _name_of(msg.param_id))
            if name is None or name not in self.store:
                return [], ""  # ArduPilot and PX4 stay silent; the client times out
            return [self.value_message(name)], ""
        if kind == "PARAM_SET":
            name = _name_of(msg.param_id)
            if name not in self.store:
                return [], f"unknown parameter {name}"
            spec = self.store.spec(name)
            try:
                self.store.set(name, self.decode(float(msg.param_value), spec.type))
            except ValueError as exc:
                # echo the unchanged value: the sender sees its set did not take
                return [self.value_message(name)], str(exc)
            return [self.value_message(name)], ""
        return [], ""


# --- @PARAM/param.pck ------------------------------------------------------------------------
# ArduPilot's packed parameter file, what its MAVLink FTP serves as @PARAM/param.pck
# (libraries/AP_Filesystem/README.md, "The @PARAM VFS"): a little-endian header (magic, number
# of parameters in the file, total number), then per parameter one byte of AP_Param type (low
# 4 bits) and flags (high 4 bits; bit 0: a default value follows the value), one byte of
# name_len - 1 (high 4 bits) and the number of leading name bytes shared with the previous
# parameter (low 4 bits), the name's own bytes, and the value. Zero bytes before an entry are
# padding, put there so that a value never straddles a transfer block.

PARAM_PCK_MAGIC = 0x671B
PARAM_PCK_MAGIC_WITH_DEFAULTS = 0x671C
#: MAV_PARAM_TYPE -> (AP_Param type, struct format); unsigned types widen to a signed one
_AP_TYPES = {
    INT8: (1, "<b"), mavlink.MAV_PARAM_TYPE_UINT8: (2, "<h"),
    INT16: (2, "<h"), mavlink.MAV_PARAM_TYPE_UINT16: (3, "<i"),
    INT32: (3, "<i"), REAL32: (4, "<f"),
}


def pack_params(store: ParamStore, *, start: int = 0, count: int = 0,
                with_defaults: bool = False, block_size: int = 239) -> bytes:
    """`store` as @PARAM/param.pck: `count` parameters (0 = all) from index `start`, with the
    default of each parameter whose value differs from it when `with_defaults`, padded for
    transfers in blocks of `block_size` bytes (MAVLink FTP's 239 by default)."""
    total = len(store)
    if not 0 <= start < total or count < 0 or block_size < 8:
        raise RequestError(f"bad param.pck request: start {start}, count {count} of {total}")
    names = [store.name_at(i) for i in range(start, total if count == 0
                                             else min(total, start + count))]
    out = bytearray(struct.pack("<HHH", PARAM_PCK_MAGIC_WITH_DEFAULTS if with_defaults
                                else PARAM_PCK_MAGIC, len(names), total))
    previous = b""
    for name in names:
        assert name is not None
        spec = store.spec(name)
        if spec.type not in _AP_TYPES:
            raise RequestError(f"{name}: MAV_PARAM_TYPE {spec.type} has no AP_Param type")
        ap_type, fmt = _AP_TYPES[spec.type]
        value = store.get(name)
        default = _coerce(spec.default, spec.type)
        is_int = ap_type != 4
        data = struct.pack(fmt, int(value) if is_int else value)
        flags = 0
        if with_defaults and value != default:
            flags = 1
            data += struct.pack(fmt, int(default) if is_int else default)
        raw = name.encode("ascii")
        common = 0
        while common < min(len(raw), len(previous), 15) and raw[common] == previous[common]:
            common += 1
        if common == len(raw):  # a name is at least one byte of its own
            common -= 1
        own = raw[common:]
        head = bytes([ap_type | flags << 4, common | (len(own) - 1) << 4]) + own
        data_at = len(out) + len(head)
        if data_at // block_size != (data_at + len(data) - 1) // block_size:
            out += bytes(block_size - data_at % block_size)  # start the value on the block
        out += head + data
        previous = raw
    return bytes(out)


def param_pck_reader(store: ParamStore) -> Callable[[str], bytes]:
    """The reader of @PARAM/param.pck for an FTP server: takes ArduPilot's query string
    (`start=N&count=C&withdefaults=0|1`); ValueError for anything else."""

    def read(query: str) -> bytes:
        options = {"start": 0, "count": 0, "withdefaults": 0}
        for part in filter(None, query.split("&")):
            key, sep, text = part.partition("=")
            if key not in options or not sep or not text.isdigit():
                raise RequestError(f"param.pck: bad query {query!r}")
            options[key] = int(text)
        if options["withdefaults"] > 1:
            raise RequestError(f"param.pck: bad query {query!r}")
        return pack_params(store, start=options["start"], count=options["count"],
                           with_defaults=options["withdefaults"] == 1)

    return read
