"""AUTO: fly the uploaded mission item by item.

Supported: NAV_WAYPOINT (hold time, acceptance radius), NAV_TAKEOFF, NAV_LAND,
NAV_LOITER_UNLIM / _TURNS / _TIME / _TO_ALT, NAV_RETURN_TO_LAUNCH, DO_JUMP (repeat count, -1 for
ever), DO_CHANGE_SPEED, DO_SET_HOME; any other DO_/CONDITION_ item completes at once. Frames:
global AMSL (0, 5), relative to home (3, 6), above terrain (10, 11: against the DEM, with the
altitude above ground interpolated along the leg and the ground taken under the vehicle, as
ArduPilot follows terrain), and local NED (1).

A plane's waypoint is reached as ArduPlane's verify_nav_wp decides (`navigation.GoTo`,
`navigation.turn_distance_m`): its param2 acceptance radius, else the turn distance onto the
next leg, or past the finish line of the leg from where the last item ended (the waypoint
before, or where a take-off climb or an xtrack loiter left off).

Every item that completes is reported with MISSION_ITEM_REACHED — the last one included, or
MAVSDK's progress stops at (N-1, N) (docs/peers.md) — and every change of the current item with
MISSION_CURRENT. ArduPilot's item 0 is home and is skipped; PX4 missions start at item 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from mission_io.mission import MissionItem
from sitl.autopilot.modes import VehicleKind
from sitl.autopilot.navigation import (
    GoTo,
    LoiterAt,
    NavDefaults,
    Procedure,
    ReturnToLaunch,
    Vector3,
    bearing_rad,
    horizontal_distance,
    turn_distance_m,
    wrap_pi,
)
from sitl.autopilot.vehicle import VehicleState
from sitl.errors import MissionItemError
from sitl.onboard.targets import NavTarget

NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TURNS = 18
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_LOITER_TO_ALT = 31
DO_JUMP = 177
DO_CHANGE_SPEED = 178
DO_SET_HOME = 179
DO_SET_CAM_TRIGG_DIST = 206
NAV_COMMANDS = frozenset({16, 17, 18, 19, 20, 21, 22, 31})
TERRAIN_FRAMES = frozenset({10, 11})
_MAX_ITEMS_PER_UPDATE = 64  # bounds a chain of DO items (and a DO_JUMP loop with no nav item)


class MissionContext(Protocol):
    """What the runner needs from the autopilot."""

    @property
    def defaults(self) -> NavDefaults: ...

    def item_position(self, item: MissionItem, s: VehicleState) -> Vector3:
        """The item's position in local NED (lat/lon 0,0 = where the vehicle is)."""
        ...

    def ground_down_m(self, north_m: float, east_m: float) -> float: ...

    def takeoff_procedure(self, s: VehicleState, altitude_down_m: float,
                          pitch_min_rad: float | None = None) -> Procedure: ...

    def land_procedure(self, s: VehicleState, position_ned_m: Vector3,
                       origin_ned_m: Vector3 | None = None) -> Procedure: ...

    def rtl_procedure(self, s: VehicleState) -> Procedure: ...

    def set_home_here(self, s: VehicleState) -> None: ...


@dataclass(frozen=True, slots=True)
class MissionEvent:
    """kind: "reached" (seq), "current" (seq), "speed" (value m/s), "camera" (value: the
    trigger distance m, 0 stops; `trigger`: a photo at once), "done", "landed"."""

    kind: str
    seq: int = -1
    value: float = 0.0
    trigger: bool = False


@dataclass(slots=True)
class _TerrainLeg:
    origin_ne: tuple[float, float]
    target_ne: tuple[float, float]
    agl_origin_m: float
    agl_target_m: float


class MissionRunner:
    def __init__(self, items: tuple[MissionItem, ...], first_seq: int,
                 context: MissionContext) -> None:
        self.items = items
        self.first_seq = first_seq
        self.ctx = context
        self.current_seq = first_seq
        self.finished = False
        self.speed_m_s: float | None = None
        self._proc: Procedure | None = None
        self._jumps_left: dict[int, int] = {}
        self._last_position: Vector3 | None = None
        self._last_agl_m: float | None = None
        self._terrain_leg: _TerrainLeg | None = None
        self._landing = False

    @property
    def has_items(self) -> bool:
        return len(self.items) > self.first_seq

    def restart(self, seq: int | None = None) -> list[MissionEvent]:
        """Start again at `seq` (default: the first item), forgetting jump counts and speed."""
        self._jumps_left.clear()
        self.speed_m_s = None
        return self.set_current(self.first_seq if seq is None else seq)

    def set_current(self, seq: int) -> list[MissionEvent]:
        """MAV_CMD_DO_SET_MISSION_CURRENT: continue at `seq` (ArduPilot's home item 0 means
        item 1)."""
        seq = max(seq, self.first_seq)
        if seq >= len(self.items):
            raise MissionItemError(f"no mission item {seq} (the mission has {len(self.items)})")
        self.current_seq = seq
        self.finished = False
        self._proc = None
        self._terrain_leg = None
        return [MissionEvent("current", seq)]

    @property
    def landing(self) -> bool:
        return self._landing

    def update(self, s: VehicleState) -> tuple[NavTarget | None, list[MissionEvent]]:
        """The target for now; None once the mission is finished (the caller decides what the
        vehicle does then)."""
        events: list[MissionEvent] = []
        for _ in range(_MAX_ITEMS_PER_UPDATE):
            if self.finished:
                return None, events
            if self._proc is None:
                if self.current_seq >= len(self.items):
                    self.finished = True
                    events.append(MissionEvent("done", self.current_seq - 1))
                    return None, events
                item = self.items[self.current_seq]
                if item.command not in NAV_COMMANDS:
                    self._do_item(item, s, events)
                    continue
                self._proc = self._start_nav(item, s)
            proc = self._proc
            self._follow_terrain(proc, s)
            target = proc.update(s)
            if not proc.done:
                return target, events
            seq = self.current_seq
            item = self.items[seq]
            command = item.command
            if command == NAV_LAND or (command == NAV_RETURN_TO_LAUNCH
                                       and isinstance(proc, ReturnToLaunch) and proc.landing):
                events.append(MissionEvent("landed", seq))
            if command == NAV_TAKEOFF:
                self._last_position = s.position_ned_m  # the next leg starts up here
            elif isinstance(proc, LoiterAt) and math.isfinite(item.param4) and item.param4 > 0:
                self._last_position = s.position_ned_m  # leave from the exit point (xtrack)
            self._advance(seq + 1, events, reached=seq)
        return None, events

    # -- items ---------------------------------------------------------------------------------

    def _advance(self, seq: int, events: list[MissionEvent], reached: int) -> None:
        events.append(MissionEvent("reached", reached))
        self._proc = None
        self._terrain_leg = None
        self._landing = False
        self.current_seq = seq
        if seq < len(self.items):
            events.append(MissionEvent("current", seq))

    def _do_item(self, item: MissionItem, s: VehicleState, events: list[MissionEvent]) -> None:
        seq = item.seq
        if item.command == DO_JUMP:
            target = int(item.param1) if math.isfinite(item.param1) else -1
            repeat = int(item.param2) if math.isfinite(item.param2) else 0
            if not self.first_seq <= target < len(self.items):
                self._advance(seq + 1, events, reached=seq)  # a bad jump is skipped
                return
            left = self._jumps_left.setdefault(seq, repeat)
            if left == 0:
                self._advance(seq + 1, events, reached=seq)
                return
            if left > 0:
                self._jumps_left[seq] = left - 1
            self._advance(target, events, reached=seq)
            return
        if item.command == DO_CHANGE_SPEED:
            speed = item.param2
            if math.isfinite(speed) and speed > 0:
                self.speed_m_s = speed
                events.append(MissionEvent("speed", seq, speed))
            elif speed == -2:  # "default"
                self.speed_m_s = None
        elif item.command == DO_SET_HOME and item.param1 == 1:
            self.ctx.set_home_here(s)
        elif item.command == DO_SET_CAM_TRIGG_DIST:
            events.append(MissionEvent("camera", seq, item.param1, item.param3 == 1))
        self._advance(seq + 1, events, reached=seq)

    def _start_nav(self, item: MissionItem, s: VehicleState) -> Procedure:
        ctx = self.ctx
        d = ctx.defaults
        speed = self.speed_m_s if self.speed_m_s is not None else d.cruise_speed_m_s
        here = s.position_ned_m
        # the leg starts where the last item ended: its waypoint, the point where a take-off
        # or a loiter left off (ArduPlane set_next_WP / verify_takeoff / isHeadingLinedUp)
        origin = self._last_position if self._last_position is not None else here
        command = item.command
        if command == NAV_RETURN_TO_LAUNCH:
            self._last_position = None
            return ctx.rtl_procedure(s)
        if command == NAV_TAKEOFF:
            position = ctx.item_position(item, s)
            self._last_position = None  # set where the climb ends
            # param1: the minimum pitch (plane; common.xml MAV_CMD_NAV_TAKEOFF)
            pitch = math.radians(item.param1) if math.isfinite(item.param1) and \
                item.param1 > 0 else None
            return ctx.takeoff_procedure(s, position[2], pitch)
        position = ctx.item_position(item, s)
        if command == NAV_LAND:
            self._landing = True
            # the final approach starts at the last item's position (AP_Landing: prev_WP_loc)
            approach = self._last_position
            self._last_position = None
            return ctx.land_procedure(s, position, approach)
        self._last_position = position
        if item.frame in TERRAIN_FRAMES:
            agl_origin = self._last_agl_m if self._last_agl_m is not None else item.z
            self._terrain_leg = _TerrainLeg((origin[0], origin[1]), (position[0], position[1]),
                                            agl_origin, item.z)
            self._last_agl_m = item.z
        else:
            self._last_agl_m = None
        following = self.next_nav_position(item.seq, s)
        if command == NAV_WAYPOINT:
            return GoTo(position, origin, speed, d,
                        acceptance_radius_m=self._acceptance(item, origin, position, following),
                        hold_s=item.param1 if math.isfinite(item.param1) else 0.0)
        # MAV_CMD_NAV_LOITER_*: param3 the radius, negative counter-clockwise; LOITER_TO_ALT:
        # param2 (common.xml; AP_Mission reads them so)
        signed = item.param3 if command != NAV_LOITER_TO_ALT else item.param2
        radius = abs(signed) if math.isfinite(signed) and signed != 0 else d.loiter_radius_m
        clockwise = not (math.isfinite(signed) and signed < 0)
        turns = max(item.param1, 0.0) if command == NAV_LOITER_TURNS else None
        time_s = max(item.param1, 0.0) if command == NAV_LOITER_TIME else None
        return LoiterAt(position, radius, clockwise, d, turns=turns, time_s=time_s,
                        origin_ned_m=origin, to_altitude=command == NAV_LOITER_TO_ALT,
                        exit_toward_ned_m=following)  # LOITER_UNLIM: neither, for ever

    def _acceptance(self, item: MissionItem, origin: Vector3, position: Vector3,
                    following: Vector3 | None) -> float | None:
        """A waypoint's acceptance radius: param2 when given; a plane's turn distance for the
        turn onto the next leg (90 degrees when there is no next position); the vehicle's
        default otherwise."""
        if math.isfinite(item.param2) and item.param2 > 0:
            return item.param2
        d = self.ctx.defaults
        if d.kind is not VehicleKind.PLANE:
            return None
        turn = math.pi / 2
        if following is not None and horizontal_distance(origin, position) > 1.0 and \
                horizontal_distance(position, following) > 1.0:
            turn = wrap_pi(bearing_rad(position, following) - bearing_rad(origin, position))
        return turn_distance_m(d.acceptance_radius_m, d.l1_distance_m, turn)

    def next_nav_position(self, seq: int, s: VehicleState) -> Vector3 | None:
        """Where the next positional navigation item after `seq` is (DO items skipped, not
        followed through a DO_JUMP; AP_Mission::get_next_nav_cmd), None if it has none."""
        for item in self.items[seq + 1:]:
            if item.command in NAV_COMMANDS:
                if item.command == NAV_RETURN_TO_LAUNCH:
                    return None
                return self.ctx.item_position(item, s)
        return None

    def _follow_terrain(self, proc: Procedure, s: VehicleState) -> None:
        leg = self._terrain_leg
        if leg is None or not isinstance(proc, GoTo):
            return
        p = s.position_ned_m
        length = horizontal_distance((*leg.origin_ne, 0.0), (*leg.target_ne, 0.0))
        if length > 1e-6:
            dn, de = leg.target_ne[0] - leg.origin_ne[0], leg.target_ne[1] - leg.origin_ne[1]
            along = ((p[0] - leg.origin_ne[0]) * dn + (p[1] - leg.origin_ne[1]) * de) / length
            frac = min(max(along / length, 0.0), 1.0)
        else:
            frac = 1.0
        agl = leg.agl_origin_m + (leg.agl_target_m - leg.agl_origin_m) * frac
        proc.down_now_m = self.ctx.ground_down_m(p[0], p[1]) - agl
