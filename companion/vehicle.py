"""One connected autopilot, ArduPilot or PX4, over a `mission_io.link` Link.

`open_vehicle(url, settings)` opens the link and waits, under a deadline, for an autopilot's
HEARTBEAT from component 1 (what makes MAVSDK see an autopilot); the heartbeat says the flavour
(MAV_AUTOPILOT) and the vehicle kind (MAV_TYPE), and so which mode table applies
(`mission_io.modes`). The `Vehicle` it yields keeps:

- a latest-value cache of every message type the autopilot sends (one slot per type of the
  dialect: bounded; telemetry keeps the latest), filled in the link's receive callback;
- modes by name both ways, arming (with the force option), take-off, commands with their
  COMMAND_ACK (`mission_io.protocol.send_command`: resends, IN_PROGRESS, the vehicle's
  STATUSTEXT in the error), message rates (MAV_CMD_SET_MESSAGE_INTERVAL), single messages
  (MAV_CMD_REQUEST_MESSAGE), HOME_POSITION;
- mission upload and download with each flavour's home convention (ArduPilot keeps home at
  seq 0, PX4 has no home item; a PX4 download gets its home row from HOME_POSITION), as
  `mission-io upload/download` do;
- a "link quiet" signal: no HEARTBEAT from the autopilot for `quiet_after_s` (default 3 s,
  MAVSDK's link-lost time), watched by one loop timer that re-arms itself from the last
  heartbeat (no polling), cleared by the next heartbeat.

Only MAVLink that a real ArduPilot or PX4 understands goes out, so the same code drives the
SITL in both flavours and a real autopilot. Our own HEARTBEAT is the link's (1 Hz of wall
time, MAV_TYPE_ONBOARD_CONTROLLER): enough for both autopilots' GCS/companion-loss checks, so
no separate heartbeat service exists.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import VehicleError, VehicleTimeoutError
from mission_io.errors import LinkTimeoutError
from mission_io.link import RADIO_UNSIGNED_TYPES, Heartbeat, Link, LinkSettings, open_link
from mission_io.mission import CMD_NAV_WAYPOINT, Mission, MissionItem, MissionType
from mission_io.modes import Flavour, ModeTable, VehicleKind, mode_table, set_mode_params
from mission_io.protocol import (
    FORCE_ARM_MAGIC,
    CommandAck,
    CommandInt,
    CommandLong,
    CommandTiming,
    ProtocolTiming,
    download_mission,
    request_message,
    send_command,
    upload_mission,
)

Message = Any  # a pymavlink MAVLink_message (pymavlink ships no types)
Command = CommandLong | CommandInt

AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1  # MAVSDK sees an autopilot only there
NAN = math.nan
_MESSAGE_IDS = {cls.msgname: msg_id for msg_id, cls in mavlink.mavlink_map.items()}


def message_id(message: int | str) -> int:
    """A MAVLink message id from its id or its name (``"ODOMETRY"``)."""
    if isinstance(message, str):
        msg_id = _MESSAGE_IDS.get(message.upper())
        if msg_id is None:
            raise VehicleError(f"no MAVLink message named {message!r}")
        return msg_id
    if message not in mavlink.mavlink_map:
        raise VehicleError(f"no MAVLink message with id {message}")
    return message


@dataclass(frozen=True)
class VehicleSettings:
    """How the companion shows itself and how long it waits. Validated when built.

    - `system_id`, `component_id`: ours. 255 is ArduPilot's default MAV_GCS_SYSID, the only
      sender whose RC_CHANNELS_OVERRIDE it takes; 191 is MAV_COMP_ID_ONBOARD_COMPUTER.
    - `target_system`: the autopilot's sysid; None = the first autopilot heard.
    - `connect_timeout_s`: for the autopilot's first HEARTBEAT.
    - `quiet_after_s`: no HEARTBEAT for this long = the link is quiet.
    - `confirm_timeout_s`: for the heartbeat to show a mode or arming state asked for.
    - `tlog_path`: record every message sent and received.
    - `signing_key`: MAVLink 2 signing (32 bytes): sign everything sent, refuse what is not
      signed with it (but RADIO_STATUS, which a SiK radio injects unsigned).
    """

    system_id: int = 255
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int | None = None
    connect_timeout_s: float = 10.0
    quiet_after_s: float = 3.0
    confirm_timeout_s: float = 3.0
    heartbeat_rate_hz: float = 1.0
    tlog_path: str | None = None
    signing_key: bytes | None = None
    command_timing: CommandTiming = field(default_factory=CommandTiming)
    mission_timing: ProtocolTiming = field(default_factory=ProtocolTiming)

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
                raise VehicleError(f"{name} must be an integer in 1..255, got {value!r}")
        target = self.target_system
        if target is not None and (isinstance(target, bool) or not isinstance(target, int)
                                   or not 1 <= target <= 255):
            raise VehicleError(f"target_system must be None or 1..255, got {target!r}")
        for name in ("connect_timeout_s", "quiet_after_s", "confirm_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise VehicleError(f"{name} must be > 0, got {value!r}")
        if self.signing_key is not None and (not isinstance(self.signing_key, bytes)
                                             or len(self.signing_key) != 32):
            raise VehicleError("signing_key must be 32 bytes")
        if not (math.isfinite(self.heartbeat_rate_hz) and self.heartbeat_rate_hz > 0):
            raise VehicleError(f"heartbeat_rate_hz must be > 0, got {self.heartbeat_rate_hz!r}")


@dataclass(frozen=True, slots=True)
class HomePosition:
    """The autopilot's home (HOME_POSITION): degrees and metres AMSL."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    @classmethod
    def from_message(cls, msg: Message) -> HomePosition:
        return cls(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)

    def as_item(self) -> MissionItem:
        """As a mission's home row: NAV_WAYPOINT, frame 0 (AMSL), as Mission Planner writes."""
        return MissionItem(0, mavlink.MAV_FRAME_GLOBAL, CMD_NAV_WAYPOINT, x=self.lat_deg,
                           y=self.lon_deg, z=self.alt_amsl_m)


class _Cache:
    """The latest message of each type from component 1 of each system (then of the target
    only): at most one slot per message type of the dialect, so bounded."""

    def __init__(self) -> None:
        self.system: int | None = None
        self.by_system: dict[int, dict[str, tuple[Message, float]]] = {}

    def offer(self, msg: Message) -> None:
        # on the path of every message: pymavlink's `_header` and `_type` are what
        # `get_srcSystem()` and `get_type()` read (as mission_io.link's dispatch does)
        src: int = msg._header.srcSystem
        if self.system is not None and src != self.system:
            return
        kind: str = msg._type
        slots = self.by_system.get(src)
        if slots is None:
            slots = self.by_system[src] = {}
        elif kind in slots:  # a type already kept (nearly every message): replace its value
            slots[kind] = (msg, time.monotonic())
            return
        if kind.startswith("UNKNOWN_"):  # ids outside the dialect would make the cache grow
            return
        slots[kind] = (msg, time.monotonic())

    def adopt(self, system: int) -> dict[str, tuple[Message, float]]:
        self.system = system
        slots = self.by_system.get(system, {})
        self.by_system = {system: slots}
        return slots


class Vehicle:
    """One autopilot (see the module docstring); get one from `open_vehicle`."""

    def __init__(self, link: Link, settings: VehicleSettings, target: tuple[int, int],
                 flavour: Flavour, kind: VehicleKind, cache: _Cache) -> None:
        self.link = link
        self.settings = settings
        self.target = target
        self.flavour = flavour
        self.kind = kind
        self.modes: ModeTable = mode_table(flavour, kind)
        self._slots = cache.adopt(target[0])
        self._loop = asyncio.get_running_loop()
        self._quiet = False
        self._quiet_timer: asyncio.TimerHandle | None = None
        self._quiet_callbacks: list[Callable[[bool], None]] = []

    # ------------------------------------------------------------------ state

    def latest(self, msg_type: str) -> Message | None:
        """The last message of `msg_type` from the autopilot, or None."""
        slot = self._slots.get(msg_type)
        return slot[0] if slot is not None else None

    def age_s(self, msg_type: str) -> float | None:
        """Wall-clock seconds since the last `msg_type` arrived, or None if none has."""
        slot = self._slots.get(msg_type)
        return time.monotonic() - slot[1] if slot is not None else None

    @property
    def heartbeat(self) -> Heartbeat:
        """The autopilot's last HEARTBEAT."""
        peer = self.link.peers.get(self.target)
        assert peer is not None and peer.heartbeat is not None  # open_vehicle heard one
        return peer.heartbeat

    @property
    def custom_mode(self) -> int:
        return self.heartbeat.custom_mode

    @property
    def mode(self) -> str:
        """The mode's name, or ``mode N`` for a number the table does not know."""
        return self.modes.describe(self.heartbeat.custom_mode)

    @property
    def armed(self) -> bool:
        return self.heartbeat.armed

    @property
    def quiet(self) -> bool:
        """True while no HEARTBEAT has come for `settings.quiet_after_s`."""
        return self._quiet

    def heartbeat_age_s(self) -> float:
        peer = self.link.peers.get(self.target)
        last = peer.last_heartbeat_s if peer is not None else None
        return math.inf if last is None else time.monotonic() - last

    def add_quiet_callback(self, callback: Callable[[bool], None]) -> Callable[[], None]:
        """`callback(True)` when the link goes quiet, `callback(False)` when the autopilot is
        heard again; called from the event loop. Returns a function that removes it."""
        self._quiet_callbacks.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._quiet_callbacks.remove(callback)
        return remove

    def wire_seq(self, mission: Mission, seq: int) -> int:
        """A `mission` item's seq as this autopilot numbers it once uploaded (PX4 drops the
        home row of a mission that has one, so its items move down by one)."""
        if not 0 <= seq < len(mission.items):
            raise VehicleError(f"the mission has no item {seq}")
        if self.flavour is Flavour.PX4 and mission.home_at_seq0:
            if seq == 0:
                raise VehicleError("PX4 keeps no home item: item 0 is not sent")
            return seq - 1
        if self.flavour is Flavour.ARDUPILOT and not mission.home_at_seq0 and \
                mission.mission_type == MissionType.MISSION:
            return seq + 1
        return seq

    # ------------------------------------------------------------------ heartbeat watch

    def _on_heartbeat(self, msg: Message) -> None:
        if self._quiet:
            self._quiet = False
            self._notify_quiet(False)
        if self._quiet_timer is None:
            self._arm_quiet_timer()

    def _arm_quiet_timer(self) -> None:
        # due when the last heartbeat turns quiet_after_s old
        delay_s = max(self.settings.quiet_after_s - self.heartbeat_age_s(), 0.0)
        self._quiet_timer = self._loop.call_later(delay_s, self._on_quiet_timer)

    def _on_quiet_timer(self) -> None:
        self._quiet_timer = None
        if self.heartbeat_age_s() >= self.settings.quiet_after_s:
            if not self._quiet:
                self._quiet = True
                self._notify_quiet(True)
            return  # the next heartbeat re-arms the timer
        self._arm_quiet_timer()

    def _notify_quiet(self, quiet: bool) -> None:
        for callback in list(self._quiet_callbacks):
            callback(quiet)

    @contextlib.contextmanager
    def _watching(self) -> Iterator[None]:
        with self.link.listen(["HEARTBEAT"], self._on_heartbeat, source=self.target):
            self._arm_quiet_timer()
            try:
                yield
            finally:
                if self._quiet_timer is not None:
                    self._quiet_timer.cancel()
                    self._quiet_timer = None

    async def wait_heartbeat(self, condition: Callable[[Heartbeat], bool], what: str,
                             timeout_s: float | None = None) -> Heartbeat:
        """The autopilot's heartbeat once `condition` holds for it (the last one counts);
        `VehicleTimeoutError` naming `what` after `timeout_s` (`confirm_timeout_s`)."""
        if condition(self.heartbeat):
            return self.heartbeat
        limit = self.settings.confirm_timeout_s if timeout_s is None else timeout_s
        try:
            await self.link.wait_message(
                ["HEARTBEAT"], source=self.target, timeout_s=limit,
                condition=lambda m: condition(_heartbeat_of(m)))
        except LinkTimeoutError:
            raise VehicleTimeoutError(
                f"the heartbeat of system {self.target[0]} did not show {what} within "
                f"{limit:g} s (it shows {self.mode}, "
                f"{'armed' if self.armed else 'disarmed'})") from None
        return self.heartbeat

    # ------------------------------------------------------------------ commands

    async def command(self, command: Command, timing: CommandTiming | None = None
                      ) -> CommandAck:
        """Send a command and wait for its final COMMAND_ACK; `CommandError` (named by the
        result, quoting the vehicle's STATUSTEXT) unless MAV_RESULT_ACCEPTED."""
        return await send_command(self.link, self.target, command,
                                  timing if timing is not None else self.settings.command_timing)

    async def set_mode(self, name: str, *, confirm: bool = True) -> None:
        """Switch to the mode `name` (MAV_CMD_DO_SET_MODE as MAVSDK sends it); with
        `confirm`, return once the heartbeat shows it."""
        number = self.modes.number(name)
        params = set_mode_params(self.flavour, number, armed=self.armed)
        await self.command(CommandLong(mavlink.MAV_CMD_DO_SET_MODE, *params))
        if confirm:
            await self.wait_heartbeat(lambda hb: hb.custom_mode == number, f"mode {name}")

    async def arm(self, *, force: bool = False, confirm: bool = True) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM 1 (`force`: 21196, past the pre-arm checks)."""
        await self._arm_disarm(True, force, confirm)

    async def disarm(self, *, force: bool = False, confirm: bool = True) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM 0 (`force`: 21196, even in flight)."""
        await self._arm_disarm(False, force, confirm)

    async def _arm_disarm(self, arm: bool, force: bool, confirm: bool) -> None:
        await self.command(CommandLong(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, float(arm),
                                       float(FORCE_ARM_MAGIC) if force else 0.0))
        if confirm:
            await self.wait_heartbeat(lambda hb: hb.armed == arm,
                                      "armed" if arm else "disarmed")

    async def takeoff(self, altitude_m: float | None = None) -> None:
        """Take off to `altitude_m` above home (None: the autopilot's default). PX4:
        MAV_CMD_NAV_TAKEOFF with param7 AMSL (the vehicle switches to AUTO.TAKEOFF itself).
        ArduPilot: GUIDED, then NAV_TAKEOFF with param7 above home; an ArduPlane without an
        altitude: its TAKEOFF mode (TKOFF_ALT)."""
        if not self.kind.is_aircraft:
            raise VehicleError(f"a {self.kind.value} does not take off")
        if altitude_m is not None and not (math.isfinite(altitude_m) and altitude_m > 0):
            raise VehicleError(f"take-off altitude must be > 0 m, got {altitude_m!r}")
        if self.flavour is Flavour.PX4:
            amsl = NAN if altitude_m is None else (await self.home()).alt_amsl_m + altitude_m
            await self.command(CommandLong(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN,
                                           NAN, amsl))
            return
        if self.kind is VehicleKind.PLANE and altitude_m is None:
            await self.set_mode("TAKEOFF")
            return
        if altitude_m is None:
            raise VehicleError("ArduCopter needs a take-off altitude")
        await self.set_mode("GUIDED")
        await self.command(CommandLong(mavlink.MAV_CMD_NAV_TAKEOFF, param7=altitude_m))

    async def set_message_rate(self, message: int | str, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: `rate_hz` > 0 sets it, 0 stops the stream."""
        msg_id = message_id(message)
        if not (math.isfinite(rate_hz) and rate_hz >= 0):
            raise VehicleError(f"rate must be >= 0 Hz, got {rate_hz!r}")
        interval_us = -1.0 if rate_hz == 0 else round(1e6 / rate_hz)
        await self.command(CommandLong(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id),
                                       float(interval_us)))

    async def get_parameter(self, name: str, *, timeout_s: float = 1.5,
                            attempts: int = 3) -> float | None:
        """A parameter's value (PARAM_REQUEST_READ by name -> PARAM_VALUE), or None when the
        autopilot does not answer within `timeout_s` for each of `attempts` requests (ArduPilot
        and PX4 stay silent about a parameter they do not have). Integer parameters are
        decoded as each flavour sends them: ArduPilot casts them to the float field, PX4 copies
        their bytes into it (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
        raw = name.encode("ascii")
        if not 0 < len(raw) <= 16:
            raise VehicleError(f"parameter name {name!r}: 1..16 ASCII characters")
        if not (math.isfinite(timeout_s) and timeout_s > 0 and attempts >= 1):
            raise VehicleError("get_parameter: timeout_s must be > 0 and attempts >= 1")
        request = mavlink.MAVLink_param_request_read_message(*self.target, raw, -1)

        def ours(msg: Message) -> bool:
            pid = msg.param_id
            text = pid.decode(errors="replace") if isinstance(pid, bytes) else str(pid)
            return text.rstrip("\x00") == name

        with self.link.subscribe(["PARAM_VALUE"], source=self.target) as sub:
            for _ in range(attempts):
                self.link.send(request)
                try:
                    async with asyncio.timeout(timeout_s):
                        while True:
                            msg = await sub.get()
                            if ours(msg):
                                return _param_value(self.flavour, msg)
                except TimeoutError:
                    continue
        return None

    async def request_message(self, message: int | str, *params: float) -> Message:
        """MAV_CMD_REQUEST_MESSAGE: the message, sent once by the vehicle."""
        return await request_message(self.link, self.target, message_id(message), *params,
                                     timing=self.settings.command_timing)

    async def home(self) -> HomePosition:
        """HOME_POSITION: the last one if it came within 5 s, else asked for."""
        age = self.age_s("HOME_POSITION")
        msg = self.latest("HOME_POSITION")
        if msg is None or age is None or age > 5.0:
            msg = await self.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        return HomePosition.from_message(msg)

    # ------------------------------------------------------------------ missions

    async def upload_mission(self, mission: Mission) -> Mission:
        """Upload with this flavour's home convention (PX4: no home item; ArduPilot: home at
        seq 0, which it overwrites with its own); returns what was sent."""
        wire = mission.to_px4() if self.flavour is Flavour.PX4 else mission.to_ardupilot()
        await upload_mission(self.link, self.target, wire.items, wire.mission_type,
                             self.settings.mission_timing)
        return wire

    async def download_mission(self, mission_type: MissionType = MissionType.MISSION
                               ) -> Mission:
        """Download; a MISSION gets a home row: ArduPilot's item 0 (a NAV_WAYPOINT), or for
        PX4 the HOME_POSITION (without it if the vehicle sends none)."""
        items = await download_mission(self.link, self.target, mission_type,
                                       self.settings.mission_timing)
        if mission_type != MissionType.MISSION:
            return Mission.from_items(items, mission_type=mission_type)
        if self.flavour is Flavour.ARDUPILOT:
            home_at_seq0 = bool(items) and items[0].command == CMD_NAV_WAYPOINT
            return Mission.from_items(items, mission_type=mission_type,
                                      home_at_seq0=home_at_seq0)
        mission = Mission.from_items(items, mission_type=mission_type)
        try:
            home = await self.home()
        except TimeoutError:
            return mission
        return mission.to_ardupilot(home.as_item())

    async def set_current_item(self, seq: int) -> None:
        """MAV_CMD_DO_SET_MISSION_CURRENT: `seq` as the vehicle numbers it (`wire_seq`)."""
        await self.command(CommandLong(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, float(seq)))

    async def start_mission(self) -> None:
        """Fly the uploaded mission, as MAVSDK's start_mission: PX4 AUTO.MISSION; ArduPilot
        AUTO, then MAV_CMD_MISSION_START (an ArduCopter on the ground waits for it)."""
        if self.flavour is Flavour.PX4:
            await self.set_mode("AUTO.MISSION")
            return
        await self.set_mode("AUTO")
        await self.command(CommandLong(mavlink.MAV_CMD_MISSION_START))


_BYTEWISE = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def _param_value(flavour: Flavour, msg: Message) -> float:
    value = float(msg.param_value)
    fmt = _BYTEWISE.get(int(msg.param_type))
    if flavour is Flavour.PX4 and fmt is not None:
        raw = struct.pack("<f", value)
        return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])
    return value


def _heartbeat_of(msg: Message) -> Heartbeat:
    return Heartbeat(msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status,
                     msg.mavlink_version)


async def _find_autopilot(link: Link, settings: VehicleSettings
                          ) -> tuple[tuple[int, int], Heartbeat]:
    """The first autopilot heard from component 1 (a HEARTBEAT whose autopilot is set and
    whose type is no GCS), within `connect_timeout_s`."""
    source = (settings.target_system or 0, AUTOPILOT_COMPONENT)  # sysid 0: any system

    def autopilot(msg: Message) -> bool:
        return bool(msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and
                    msg.type != mavlink.MAV_TYPE_GCS)

    try:
        msg = await link.wait_message(["HEARTBEAT"], source=source,
                                      timeout_s=settings.connect_timeout_s, condition=autopilot)
    except LinkTimeoutError:
        who = (f"system {settings.target_system}" if settings.target_system is not None
               else "any autopilot")
        raise VehicleTimeoutError(
            f"no HEARTBEAT from {who} (component 1) within {settings.connect_timeout_s:g} s "
            f"on {link.endpoint}") from None
    return (msg.get_srcSystem(), msg.get_srcComponent()), _heartbeat_of(msg)


@contextlib.asynccontextmanager
async def open_vehicle(url: str, settings: VehicleSettings | None = None, *,
                       on_open: Callable[[Link], None] | None = None
                       ) -> AsyncIterator[Vehicle]:
    """Open `url` (any `mission_io.link` connection string) and yield the `Vehicle` once an
    autopilot's HEARTBEAT came from component 1. `on_open(link)` is called once the link is
    open, before that wait (e.g. to print a listener's bound port). Raises
    `VehicleTimeoutError` if no autopilot is heard within `connect_timeout_s`, `VehicleError`
    for an autopilot that is neither ArduPilot nor PX4 or a vehicle type we do not fly, and
    the link's `LinkError` for a bad URL or an endpoint that cannot be opened."""
    settings = settings if settings is not None else VehicleSettings()
    link_settings = LinkSettings(
        system_id=settings.system_id, component_id=settings.component_id,
        heartbeat_rate_hz=settings.heartbeat_rate_hz,
        heartbeat=Heartbeat(mav_type=mavlink.MAV_TYPE_ONBOARD_CONTROLLER),
        tlog_path=settings.tlog_path, signing_key=settings.signing_key,
        allow_unsigned_types=RADIO_UNSIGNED_TYPES if settings.signing_key is not None
        else frozenset())
    cache = _Cache()
    async with open_link(url, link_settings) as link:
        # the cache listens before anything is heard: the first states are kept too
        with link.listen(None, cache.offer,
                         source=(settings.target_system or 0, AUTOPILOT_COMPONENT)):
            if on_open is not None:
                on_open(link)
            target, heartbeat = await _find_autopilot(link, settings)
            flavour = Flavour.from_autopilot(heartbeat.autopilot)
            if flavour is None:
                raise VehicleError(f"system {target[0]} is autopilot type "
                                   f"{_enum_name('MAV_AUTOPILOT', heartbeat.autopilot)}, "
                                   "neither ArduPilot nor PX4")
            kind = VehicleKind.from_mav_type(heartbeat.mav_type)
            if kind is None:
                raise VehicleError(f"system {target[0]} is a "
                                   f"{_enum_name('MAV_TYPE', heartbeat.mav_type)}: not a "
                                   "plane, copter or rover")
            vehicle = Vehicle(link, settings, target, flavour, kind, cache)
            with vehicle._watching():
                yield vehicle


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum} {value}"


__all__ = [
    "AUTOPILOT_COMPONENT",
    "HomePosition",
    "Vehicle",
    "VehicleSettings",
    "message_id",
    "open_vehicle",
]
