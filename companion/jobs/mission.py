"""The autopilot's own mission, flown with the companion watching: upload, arm, AUTO, wait.

The job the companion runs when the vehicle's own AUTO is the plan (a copter's mission; the
plane's AUTO baseline the TRMPC is compared with). Everything it sends goes inside the runner's
`hold()`, so on a lockstep SITL the upload, arming and mission start take effect at the same
simulated instant in every run; meanwhile the runner answers every state stamp-only, so the
whole flight, take-off to landing, stays in lockstep.

The mission is a file's (uploaded), or the one already on the autopilot (`mission` None:
downloaded, so an operator can plan it in Mission Planner or QGroundControl). Restarted while
the vehicle is already flying its mission (armed, in the mission mode), the job changes
nothing: it downloads the mission, checks it is the one it was given (if any), and watches it
on from MISSION_CURRENT — no upload, no arming, no new start, so no item is flown twice.

Done when the last item was reached (MISSION_ITEM_REACHED), and for a mission that ends in a
landing (NAV_LAND, or NAV_RETURN_TO_LAUNCH for a copter, which lands) once the vehicle is down
and disarmed — the vehicle is in the autopilot's hands throughout. Aborted, with the reason, if
the mode leaves the mission mode first (the pilot or a failsafe took it), the vehicle disarms
before its last item, reports a crash, the link goes quiet, or the flight runs past
`max_duration_s` of vehicle time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import CompanionError, VehicleTimeoutError
from companion.services.offboard import STATE_MESSAGE, JobOutcome, OffboardRunner
from companion.vehicle import Vehicle
from mission_io.errors import LinkTimeoutError
from mission_io.mission import Mission
from mission_io.modes import Flavour, VehicleKind

Message = Any
_LANDING_COMMANDS = {mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND}
LANDED_GRACE_S = 1.0  # vehicle time, for the landing item's MISSION_ITEM_REACHED


class MissionJobError(CompanionError, ValueError):
    """A mission this job cannot fly (empty, no navigation item)."""


@dataclass(frozen=True)
class MissionReport:
    """How the mission ended; times are vehicle time (s) of the state stream."""

    outcome: JobOutcome
    reason: str
    items_sent: int
    last_seq: int
    reached: tuple[int, ...]
    mission_mode: str
    started_s: float | None
    ended_s: float | None
    #: the item the vehicle was flying when the job took over a mission already under way
    resumed_at: int | None = None


def mission_mode(vehicle: Vehicle) -> str:
    """The mode a mission flies in: PX4 AUTO.MISSION, ArduPilot AUTO."""
    return "AUTO.MISSION" if vehicle.flavour is Flavour.PX4 else "AUTO"


def ends_in_landing(vehicle: Vehicle, wire: Mission) -> bool:
    last = wire.items[-1].command
    if last in _LANDING_COMMANDS:
        return True
    # ArduCopter's RTL lands (RTL_ALT_FINAL 0), as does PX4's multicopter RTL
    return last == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH and vehicle.kind is VehicleKind.COPTER


class _Watch:
    """Mission progress from the autopilot's messages, in the receive callback."""

    def __init__(self, vehicle: Vehicle, wire: Mission, mode_number: int, max_duration_s: float,
                 finished: asyncio.Future[tuple[JobOutcome, str]]) -> None:
        self.vehicle = vehicle
        self.last_seq = len(wire.items) - 1
        self.landing = ends_in_landing(vehicle, wire)
        self.mode_number = mode_number
        self.max_duration_us = max_duration_s * 1e6
        self.finished = finished
        self.reached: list[int] = []
        self.current = 0
        self.first_usec: int | None = None
        self.last_usec: int | None = None
        self.started = False
        self.landed_usec: int | None = None
        self.ended_usec: int | None = None

    def finish(self, outcome: JobOutcome, reason: str) -> None:
        if not self.finished.done():
            # the end's vehicle time, now: states that arrive before the job's coroutine
            # resumes are after the end (how many depends on the wall clock)
            self.ended_usec = self.last_usec
            self.finished.set_result((outcome, reason))

    @property
    def at_last_item(self) -> bool:
        return self.current >= self.last_seq or self.last_seq in self.reached

    def on_message(self, msg: Message) -> None:
        kind = msg.get_type()
        if kind == "MISSION_ITEM_REACHED":
            self.reached.append(int(msg.seq))
            self.current = max(self.current, int(msg.seq) + 1)
            if int(msg.seq) == self.last_seq and (not self.landing or not self.vehicle.armed):
                self.finish(JobOutcome.DONE, self._done_text())
        elif kind == "MISSION_CURRENT":
            self.current = max(self.current, int(msg.seq))
        elif kind == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif kind == "STATUSTEXT":
            text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
            if msg.severity == mavlink.MAV_SEVERITY_EMERGENCY or text.startswith("CRASH"):
                self.finish(JobOutcome.ABORTED, f"the vehicle reported {text.strip()!r}")
        elif kind == STATE_MESSAGE:
            t = int(msg.time_usec)
            if self.first_usec is None:
                self.first_usec = t
            self.last_usec = t
            if self.landed_usec is not None and t - self.landed_usec >= LANDED_GRACE_S * 1e6:
                self.finish(JobOutcome.DONE, self._done_text())
            elif t - self.first_usec > self.max_duration_us:
                self.finish(JobOutcome.ABORTED, f"the mission ran past "
                            f"{self.max_duration_us / 1e6:g} s of vehicle time")

    def on_quiet(self, quiet: bool) -> None:
        if quiet:
            self.finish(JobOutcome.ABORTED, "the link went quiet: no heartbeat for "
                        f"{self.vehicle.settings.quiet_after_s:g} s")

    def _on_heartbeat(self, msg: Message) -> None:
        if not self.started:
            # heartbeats from before the mission mode (GUIDED to arm in) do not count
            self.started = msg.custom_mode == self.mode_number
            if not self.started:
                return
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if not armed:
            if self.last_seq in self.reached:
                self.finish(JobOutcome.DONE, self._done_text())
            elif self.at_last_item and self.landing:
                # landed on the last item: its MISSION_ITEM_REACHED may come just before or
                # just after the disarm; wait for it up to LANDED_GRACE_S of vehicle time
                if self.landed_usec is None:
                    self.landed_usec = self.last_usec
            else:
                self.finish(JobOutcome.ABORTED, f"disarmed at item {self.current} of "
                            f"{self.last_seq} before the mission finished")
            return
        if msg.custom_mode != self.mode_number and not (
                self.last_seq in self.reached and not self.landing):
            self.finish(JobOutcome.ABORTED, "the mode was changed to "
                        f"{self.vehicle.modes.describe(int(msg.custom_mode))} before the "
                        "mission finished")

    def _done_text(self) -> str:
        tail = ", landed and disarmed" if self.landing else ""
        return f"mission flown to its last item ({self.last_seq}){tail}"


def _wire(vehicle: Vehicle, mission: Mission) -> Mission:
    """`mission` numbered as the vehicle numbers it (PX4: no home item; ArduPilot: home 0)."""
    return mission.to_px4() if vehicle.flavour is Flavour.PX4 else mission.to_ardupilot()


def same_mission(ours: Mission, theirs: Mission) -> bool:
    """Whether two wire missions are the same flight: the same commands and frames in the same
    order at the same places (degE7 lat/lon within 1, as a transfer truncates; 1 cm in
    altitude; float32 parameters). ArduPilot's home row (seq 0), which it rewrites, is not
    compared."""
    if len(ours.items) != len(theirs.items):
        return False
    skip = 1 if ours.home_at_seq0 else 0
    for a, b in zip(ours.items[skip:], theirs.items[skip:], strict=True):
        if (a.command, a.frame) != (b.command, b.frame):
            return False
        if abs(a.x - b.x) > 2e-7 or abs(a.y - b.y) > 2e-7 or abs(a.z - b.z) > 0.01:
            return False
        for p, q in ((a.param1, b.param1), (a.param2, b.param2), (a.param3, b.param3),
                     (a.param4, b.param4)):
            if not (p == q or (math.isnan(p) and math.isnan(q))
                    or abs(p - q) <= 1e-6 * max(1.0, abs(p))):
                return False
    return True


async def fly_mission(vehicle: Vehicle, runner: OffboardRunner, mission: Mission | None, *,
                      max_duration_s: float = 3600.0,
                      on_phase: Callable[[str], None] | None = None) -> MissionReport:
    """Upload `mission` (None: download the one on board), arm, fly it in the autopilot's
    mission mode, and wait for its end; or, when the vehicle is already flying its mission,
    go on watching it from MISSION_CURRENT (see the module docstring). `on_phase` hears each
    step's name (downloading, uploading, arming, starting, flying, resumed). Commands the
    vehicle refuses raise `CommandError` (with the vehicle's reason); a mission with nothing
    to fly, `MissionJobError`; everything after the start ends in a `MissionReport`."""
    if mission is not None and not mission.body:
        raise MissionJobError("the mission has no items to fly")
    if not (math.isfinite(max_duration_s) and max_duration_s > 0):
        raise MissionJobError(f"max_duration_s must be > 0, got {max_duration_s!r}")
    phase = on_phase if on_phase is not None else (lambda _name: None)
    loop = asyncio.get_running_loop()
    finished: asyncio.Future[tuple[JobOutcome, str]] = loop.create_future()
    mode = mission_mode(vehicle)
    mode_number = vehicle.modes.number(mode)
    types = ["MISSION_ITEM_REACHED", "MISSION_CURRENT", "HEARTBEAT", "STATUSTEXT",
             STATE_MESSAGE]
    resumed_at: int | None = None
    under_way = vehicle.armed and vehicle.custom_mode == mode_number
    if under_way and vehicle.latest("MISSION_CURRENT") is None:
        # before the hold: a lockstep vehicle's time stands still in it, and MISSION_CURRENT
        # comes at 1 Hz of that time
        try:
            await vehicle.link.wait_message(["MISSION_CURRENT"], source=vehicle.target,
                                            timeout_s=max(3.0, vehicle.settings.quiet_after_s))
        except LinkTimeoutError:
            raise VehicleTimeoutError("the vehicle flies its mission but sends no "
                                      "MISSION_CURRENT: where it is in it is unknown") from None
    with contextlib.ExitStack() as stack:
        async with runner.hold():
            if mission is None or under_way:
                phase("downloading")
                on_board = await vehicle.download_mission()
                if not on_board.body:
                    raise MissionJobError("the mission on the autopilot has no items to fly")
                wire = _wire(vehicle, on_board)
                if under_way and mission is not None and not same_mission(
                        _wire(vehicle, mission), wire):
                    return MissionReport(
                        JobOutcome.ABORTED, "the vehicle is already flying another mission "
                        "than the one given: left as it is", 0, len(wire.items) - 1, (), mode,
                        None, None)
            else:
                phase("uploading")
                wire = await vehicle.upload_mission(mission)
            watch = _Watch(vehicle, wire, mode_number, max_duration_s, finished)
            if under_way:
                current = vehicle.latest("MISSION_CURRENT")
                assert current is not None  # waited for above
                resumed_at = int(current.seq)
                watch.current = resumed_at
                watch.started = True
            else:
                if vehicle.flavour is Flavour.ARDUPILOT and vehicle.kind is VehicleKind.COPTER:
                    await vehicle.set_mode("GUIDED")  # ArduCopter does not arm in AUTO
                phase("arming")
                await vehicle.arm()
            stack.enter_context(vehicle.link.listen(types, watch.on_message,
                                                    source=vehicle.target))
            stack.callback(vehicle.add_quiet_callback(watch.on_quiet))
            if not under_way:
                phase("starting")
                await vehicle.start_mission()
        phase("flying" if resumed_at is None else f"resumed at item {resumed_at}")
        # the flight's own watchers end it; the wall-clock bound is a backstop
        bound_s = 2 * max_duration_s + 60.0
        try:
            done, _ = await asyncio.wait((finished,), timeout=bound_s)
            if not done:
                watch.finish(JobOutcome.ABORTED, f"no end within {bound_s:g} s of wall time")
        finally:
            if not finished.done():
                finished.cancel()
    outcome, reason = finished.result()
    return MissionReport(outcome, reason, 0 if mission is None or resumed_at is not None
                         else len(wire.items), watch.last_seq, tuple(watch.reached), mode,
                         _seconds(watch.first_usec), _seconds(watch.ended_usec), resumed_at)


def _seconds(usec: int | None) -> float | None:
    return None if usec is None else usec / 1e6


__all__ = ["MissionJobError", "MissionReport", "ends_in_landing", "fly_mission",
           "mission_mode"]
