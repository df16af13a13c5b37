"""The offboard loop runner: one answer to every state of the control stream.

The control stream is the autopilot's ODOMETRY, asked for at `state_rate_hz` (>= 50 Hz) with
MAV_CMD_SET_MESSAGE_INTERVAL. Every state is answered in the link's receive callback (no task
wake-up, no queue, nothing polls):

- while a job commands, with the controller's messages for that state, stamped with its time
  (`time_usec` where the message has one, else `time_boot_ms` = time_usec // 1000; a message
  with neither, e.g. RC_CHANNELS_OVERRIDE, goes out with a stamp-only answer beside it);
- otherwise with the stamp-only answer SYSTEM_TIME(time_unix_usec=0, time_boot_ms=the state's
  time_usec // 1000). A lockstep SITL takes either as the answer to that state, so take-off,
  hand-over and landing stay in lockstep too. A real autopilot ignores it: ArduPilot hands the
  Unix time to AP_RTC::set_utc_usec, which drops any time before 2022 ("don't allow old times",
  libraries/AP_RTC/AP_RTC.cpp, from GCS_MAVLINK::handle_system_time_message in
  libraries/GCS_MAVLink/GCS_Common.cpp); PX4 sets its clock only from a time_unix_usec past
  PX4_EPOCH_SECS (MavlinkTimesync::handle_message, src/modules/mavlink/mavlink_timesync.cpp).

`hold()` defers the answer to the state that arrives next until the body is done: a command
sent inside it (a mode change, arming, an upload) reaches a lockstep SITL while it waits on
that state, so it takes effect at the same simulated instant in every run. Which state that is
depends on when the coroutine gets there; where that must not depend on the wall clock, a
receive callback calls `reserve_hold()` on a state (a take-over at a mission item), and the
next `hold()` (or `run(..., held=True)`) takes that hold over: the answers stop from that
state on, whenever the coroutine resumes. The runner reserves its own holds the same way when
a PX4 pre-stream is complete (the OFFBOARD request) and when a job ends with a hand-back.

A job (`run`) enters offboard the way its `CommandPath` says (PX4 OFFBOARD: a setpoint stream
first, then the mode; ArduPilot GUIDED; MANUAL + RC_CHANNELS_OVERRIDE), commands until the
controller is done, and hands back to a mode the caller names. It stops commanding at once —
the very next state gets a stamp-only answer — when the heartbeat shows another mode once it
has shown ours (the pilot wins), or the link goes quiet; and it gives up when the states stop
or the job runs past its time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import CompanionError, VehicleError
from companion.vehicle import Vehicle
from mission_io.errors import LinkError, ProtocolError
from mission_io.modes import Flavour, VehicleKind

Message = Any  # a pymavlink MAVLink_message
STATE_MESSAGE = "ODOMETRY"


class RunnerError(CompanionError, RuntimeError):
    """The runner used wrongly (a second job while one runs, an unknown mode)."""


def stamp_only_answer(time_usec: int) -> Message:
    """The stamp-only answer to the state at `time_usec`: SYSTEM_TIME with a zero Unix time
    (ignored by ArduPilot and PX4) and the state's time in ms."""
    return mavlink.MAVLink_system_time_message(0, time_usec // 1000)


@dataclass(frozen=True, slots=True)
class OdometryState:
    """One state of the control stream, from ODOMETRY: position in `frame_id` (the SITL and
    PX4: MAV_FRAME_LOCAL_NED, metres north/east/down), attitude quaternion (w, x, y, z),
    velocity and body rates in `child_frame_id` (MAV_FRAME_BODY_FRD)."""

    time_usec: int
    frame_id: int
    child_frame_id: int
    position_m: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    velocity_m_s: tuple[float, float, float]
    rates_rad_s: tuple[float, float, float]

    @property
    def time_s(self) -> float:
        return self.time_usec / 1e6

    @classmethod
    def from_message(cls, msg: Message) -> OdometryState:
        q = msg.q
        return cls(int(msg.time_usec), int(msg.frame_id), int(msg.child_frame_id),
                   (msg.x, msg.y, msg.z), (q[0], q[1], q[2], q[3]), (msg.vx, msg.vy, msg.vz),
                   (msg.rollspeed, msg.pitchspeed, msg.yawspeed))


class Controller(Protocol):
    """What the runner calls for every state while it commands: the state in, the command
    messages out (the runner stamps them and fills in a zero target), and `done` once the
    job is over (the state's command, if any, is still sent)."""

    def step(self, state: OdometryState) -> Sequence[Message]: ...

    @property
    def done(self) -> bool: ...


def _rc_release() -> list[Message]:
    # RC_CHANNELS_OVERRIDE: channels 1-8 at 0 go back to the RC radio; 9-18 at 0 are ignored
    return [mavlink.MAVLink_rc_channels_override_message(0, 0, *[0] * 8, *[0] * 10)]


@dataclass(frozen=True)
class CommandPath:
    """How a job's commands reach the autopilot: the mode they need (`mode`), how long the
    controller's setpoints stream before that mode is asked for (`pre_stream_s` of vehicle
    time: PX4 enters OFFBOARD only with setpoints already streaming at > 2 Hz), and what to
    send once when commanding ends (`release`, e.g. RC channels back to the radio)."""

    name: str
    mode: str
    pre_stream_s: float = 0.0
    release: Callable[[], list[Message]] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pre_stream_s) and self.pre_stream_s >= 0):
            raise RunnerError(f"pre_stream_s must be >= 0, got {self.pre_stream_s!r}")


def px4_offboard() -> CommandPath:
    """PX4 OFFBOARD: 0.5 s of setpoints first (> 2 Hz before entering, PX4's rule)."""
    return CommandPath("px4-offboard", "OFFBOARD", pre_stream_s=0.5)


def ardupilot_guided() -> CommandPath:
    """ArduPilot GUIDED: setpoints (SET_POSITION_TARGET_*, SET_ATTITUDE_TARGET, ...)."""
    return CommandPath("ardupilot-guided", "GUIDED")


def ardupilot_manual_rc() -> CommandPath:
    """ArduPilot MANUAL + RC_CHANNELS_OVERRIDE (the plane's MPC, issue 8 §4); the channels
    go back to the radio when commanding ends. ArduPilot takes the override only from
    MAV_GCS_SYSID (255 by default, `VehicleSettings.system_id`)."""
    return CommandPath("ardupilot-manual-rc", "MANUAL", release=_rc_release)


def default_path(flavour: Flavour, kind: VehicleKind) -> CommandPath:
    """PX4 OFFBOARD or ArduPilot GUIDED, for any vehicle kind."""
    return px4_offboard() if flavour is Flavour.PX4 else ardupilot_guided()


@dataclass(frozen=True, slots=True)
class HandBack:
    """Where a job leaves the vehicle: `mode` (AUTO, RTL, LOITER, AUTO.MISSION, ...), after
    setting the mission's current item to `mission_item` (as the vehicle numbers it)."""

    mode: str
    mission_item: int | None = None


@dataclass(frozen=True)
class RunnerSettings:
    """- `state_rate_hz`: the control stream's rate, asked for on start (`set_rate`).
    - `hold_wait_s`: how long `hold()` waits for the next state (wall clock).
    - `state_timeout_s`: a job gives up after this long without a state (wall clock).
    - `entry_timeout_s`: the pre-stream must be done within this (wall clock).
    - `confirm_timeout_s`: the heartbeat must show the job's mode within this after the ACK.
    - `max_job_s`: a job gives up after this much vehicle time.
    """

    state_rate_hz: float = 50.0
    set_rate: bool = True
    hold_wait_s: float = 1.0
    state_timeout_s: float = 3.0
    entry_timeout_s: float = 10.0
    confirm_timeout_s: float = 3.0
    max_job_s: float = 3600.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.state_rate_hz) and self.state_rate_hz >= 1.0):
            raise RunnerError(f"state_rate_hz must be >= 1, got {self.state_rate_hz!r}")
        for name in ("hold_wait_s", "state_timeout_s", "entry_timeout_s", "confirm_timeout_s",
                     "max_job_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise RunnerError(f"{name} must be > 0, got {value!r}")


@dataclass(slots=True)
class RunnerStats:
    """Counters of one runner. `answered` = `stamp_only` + `commanded`; `superseded`: states
    a newer one replaced before they were answered (held too long, or a late answer);
    `gaps`: jumps in the state stream's time of more than 1.5 intervals (states lost, or the
    autopilot stepped on without us); `held`: states answered when a hold ended."""

    states: int = 0
    answered: int = 0
    stamp_only: int = 0
    commanded: int = 0
    superseded: int = 0
    gaps: int = 0
    held: int = 0
    first_usec: int | None = None
    last_usec: int | None = None

    @property
    def vehicle_time_s(self) -> float:
        if self.first_usec is None or self.last_usec is None:
            return 0.0
        return (self.last_usec - self.first_usec) / 1e6


class JobOutcome(Enum):
    DONE = "done"
    ABORTED = "aborted"


@dataclass(frozen=True)
class JobReport:
    """How a job ended. Times are vehicle time (the states' time_usec, seconds)."""

    outcome: JobOutcome
    reason: str
    path: str
    mode: str
    handback: str | None
    handed_back: bool
    commanded_states: int
    started_s: float | None
    commanding_s: float | None
    ended_s: float | None


class _Phase(Enum):
    STAMP_ONLY = "stamp-only"
    PRE_STREAM = "pre-stream"
    COMMANDING = "commanding"


@dataclass(eq=False)
class _Job:
    controller: Controller
    path: CommandPath
    mode_number: int
    handback: HandBack | None
    finished: asyncio.Future[tuple[JobOutcome, str, bool]]
    streamed: asyncio.Future[None]
    first_usec: int | None = None
    commanding_usec: int | None = None
    ended_usec: int | None = None
    confirmed: bool = False
    commanded: int = 0
    error: BaseException | None = None
    confirm_timer: asyncio.TimerHandle | None = None
    reserved: int = 0  # holds the runner reserved for this job and has not taken over yet


class OffboardRunner:
    """Answers every state of `vehicle`'s control stream while entered (``async with``);
    `run` commands one job at a time. `on_state(msg)` hears every state (e.g. to record
    telemetry), in the receive callback."""

    def __init__(self, vehicle: Vehicle, settings: RunnerSettings | None = None, *,
                 on_state: Callable[[Message], None] | None = None) -> None:
        self.vehicle = vehicle
        self.settings = settings if settings is not None else RunnerSettings()
        self.stats = RunnerStats()
        self._on_state_hook = on_state
        self._loop = asyncio.get_running_loop()
        self._interval_us = 1e6 / self.settings.state_rate_hz
        self._pending: Message | None = None  # the newest state, not answered yet
        self._last_usec: int | None = None
        self._last_state_at: float | None = None  # loop time of the last state
        self._holds = 0
        self._reserved = 0  # holds reserved in a callback, for a coroutine to take over
        self._next_state: asyncio.Future[None] | None = None
        self._phase = _Phase.STAMP_ONLY
        self._job: _Job | None = None
        self._watchdog: asyncio.TimerHandle | None = None
        self._exits = contextlib.ExitStack()
        self._stamp_fields: dict[str, tuple[str | None, bool, bool]] = {}

    # ------------------------------------------------------------------ lifecycle

    async def __aenter__(self) -> OffboardRunner:
        link, target = self.vehicle.link, self.vehicle.target
        self._exits.enter_context(link.listen([STATE_MESSAGE], self._on_state, source=target))
        self._exits.enter_context(link.listen(["HEARTBEAT"], self._on_heartbeat, source=target))
        self._exits.callback(self.vehicle.add_quiet_callback(self._on_quiet))
        try:
            cached = self.vehicle.latest(STATE_MESSAGE)
            if cached is None:
                # a stream may be about to start (a lockstep SITL at boot): wait a little
                # for its first state, so that what follows happens at a known state
                waiter = self._next_state = self._loop.create_future()
                try:
                    async with asyncio.timeout(self.settings.hold_wait_s):
                        await waiter
                except TimeoutError:
                    pass  # no stream yet: the rate request below starts it
                finally:
                    self._next_state = None
            else:
                self._on_state(cached)  # the state a lockstep autopilot may be waiting on
            if self.settings.set_rate:
                async with self.hold():
                    await self.vehicle.set_message_rate(STATE_MESSAGE, self.settings.state_rate_hz)
        except BaseException:
            self._exits.close()
            raise
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        self._phase = _Phase.STAMP_ONLY
        self._exits.close()
        if self._watchdog is not None:
            self._watchdog.cancel()
            self._watchdog = None

    @property
    def phase(self) -> str:
        return self._phase.value

    @property
    def commanding(self) -> bool:
        return self._phase is _Phase.COMMANDING

    # ------------------------------------------------------------------ the answer to each state

    def _on_state(self, msg: Message) -> None:
        t = int(msg.time_usec)
        last = self._last_usec
        if last is not None:
            if t <= last:
                return  # a duplicate or a reordered old state: already answered or superseded
            if t - last > 1.5 * self._interval_us:
                self.stats.gaps += 1
        stats = self.stats
        stats.states += 1
        if stats.first_usec is None:
            stats.first_usec = t
        stats.last_usec = t
        if self._pending is not None:
            stats.superseded += 1
        self._pending = msg
        self._last_usec = t
        self._last_state_at = self._loop.time()
        if self._on_state_hook is not None:
            self._on_state_hook(msg)
        job = self._job
        if job is not None:
            if job.first_usec is None:
                job.first_usec = t
            elif t - job.first_usec > self.settings.max_job_s * 1e6:
                self._finish(job, JobOutcome.ABORTED, f"the job ran past its "
                             f"{self.settings.max_job_s:g} s of vehicle time", True)
        waiter = self._next_state
        if waiter is not None and not waiter.done():
            waiter.set_result(None)
        if self._holds == 0:
            self._answer()

    def _answer(self) -> None:
        msg = self._pending
        if msg is None:
            return
        self._pending = None
        t = int(msg.time_usec)
        job = self._job
        stats = self.stats
        stats.answered += 1
        if job is not None and self._phase is not _Phase.STAMP_ONLY:
            if job.first_usec is None:  # a held start: its state came before the job
                job.first_usec = t
            try:
                commands = list(job.controller.step(OdometryState.from_message(msg)))
            except Exception as exc:  # a controller bug: stop commanding, hand back, re-raise
                job.error = exc
                self._finish(job, JobOutcome.ABORTED, f"the controller failed: {exc!r}", True)
            else:
                self.vehicle.link.send_many(self._stamped(commands, t))
                stats.commanded += 1
                job.commanded += 1
                if self._phase is _Phase.PRE_STREAM:
                    assert job.first_usec is not None
                    if t - job.first_usec >= job.path.pre_stream_s * 1e6 and \
                            not job.streamed.done():
                        self._reserve(job)  # the mode request goes out before the next answer
                        job.streamed.set_result(None)
                elif job.controller.done:
                    self._finish(job, JobOutcome.DONE, "the controller is done", True)
                return
        self.vehicle.link.send(stamp_only_answer(t))
        stats.stamp_only += 1

    def _stamped(self, commands: list[Message], time_usec: int) -> list[Message]:
        """Stamp each command with the state's time and address it to the vehicle where the
        controller left the target 0; add a stamp-only answer if none carries a stamp."""
        stamped = False
        for msg in commands:
            stamp_field = self._address(msg)
            if stamp_field == "time_usec":
                msg.time_usec = time_usec
                stamped = True
            elif stamp_field == "time_boot_ms":
                msg.time_boot_ms = time_usec // 1000
                stamped = True
        if not stamped:
            commands.append(stamp_only_answer(time_usec))
        return commands

    def _address(self, msg: Message) -> str | None:
        """Fill in a zero target_system/_component; returns the message's stamp field."""
        kind = msg.get_type()
        fields = self._stamp_fields.get(kind)
        if fields is None:
            names = set(msg.get_fieldnames())
            stamp = ("time_usec" if "time_usec" in names
                     else "time_boot_ms" if "time_boot_ms" in names else None)
            fields = self._stamp_fields[kind] = (
                stamp, "target_system" in names, "target_component" in names)
        stamp_field, has_system, has_component = fields
        target = self.vehicle.target
        if has_system and msg.target_system == 0:
            msg.target_system = target[0]
        if has_component and msg.target_component == 0:
            msg.target_component = target[1]
        return stamp_field

    @contextlib.asynccontextmanager
    async def hold(self) -> AsyncIterator[None]:
        """Defer the answer to the next state until the body is done (see the module
        docstring). Waits up to `hold_wait_s` for that state when a stream is running;
        nests; the held state is answered on exit (with the newest state, if several came)."""
        reserved = self._reserved > 0
        if reserved:
            self._reserved -= 1  # already counted in _holds: take it over
        else:
            self._holds += 1
        try:
            if not reserved and self._pending is None and self._last_usec is not None:
                waiter = self._next_state = self._loop.create_future()
                try:
                    async with asyncio.timeout(self.settings.hold_wait_s):
                        await waiter
                except TimeoutError:
                    pass  # no state came: nothing to hold, go on
                finally:
                    self._next_state = None
            yield
        finally:
            self._holds -= 1
            if self._holds == 0 and self._pending is not None:
                self.stats.held += 1
                self._answer()

    def reserve_hold(self) -> None:
        """From a receive callback: keep the answers back from now on (the state being
        handled, if the runner has not answered it yet, else the next one) until the next
        `hold()` or `run(..., held=True)` takes the hold over and ends it. Call it from the
        event loop only, and make sure something takes it over: until then no state is
        answered."""
        self._holds += 1
        self._reserved += 1

    def _reserve(self, job: _Job) -> None:
        self.reserve_hold()
        job.reserved += 1

    def _release_reserved(self, count: int = 1) -> None:
        """Give up reservations nobody will take over (answering what they held)."""
        count = min(count, self._reserved)
        self._reserved -= count
        self._holds -= count
        if self._holds == 0 and self._pending is not None:
            self.stats.held += 1
            self._answer()

    # ------------------------------------------------------------------ the job's watchers

    def _on_heartbeat(self, msg: Message) -> None:
        job = self._job
        if job is None or self._phase is not _Phase.COMMANDING:
            return
        if msg.custom_mode == job.mode_number:
            job.confirmed = True
        elif job.confirmed:
            # The pilot wins: another ground station (or the RC, or a failsafe) chose a mode.
            self._finish(job, JobOutcome.ABORTED, "the mode was changed to "
                         f"{self.vehicle.modes.describe(int(msg.custom_mode))} "
                         "by someone else: the pilot has it", False)

    def _on_quiet(self, quiet: bool) -> None:
        job = self._job
        if quiet and job is not None:
            self._finish(job, JobOutcome.ABORTED, "the link went quiet: no heartbeat for "
                         f"{self.vehicle.settings.quiet_after_s:g} s", False)

    def _on_watchdog(self) -> None:
        self._watchdog = None
        job = self._job
        if job is None or job.finished.done():
            return
        last = self._last_state_at
        timeout_s = self.settings.state_timeout_s
        now = self._loop.time()
        if last is None or now - last >= timeout_s:
            self._finish(job, JobOutcome.ABORTED,
                         f"no {STATE_MESSAGE} for {timeout_s:g} s", True)
            return
        self._watchdog = self._loop.call_at(last + timeout_s, self._on_watchdog)

    def _on_confirm_timeout(self, job: _Job) -> None:
        job.confirm_timer = None
        if not job.confirmed and not job.finished.done():
            self._finish(job, JobOutcome.ABORTED, f"the heartbeat never showed {job.path.mode} "
                         f"within {self.settings.confirm_timeout_s:g} s of the ACK", True)

    def _finish(self, job: _Job, outcome: JobOutcome, reason: str, hand_back: bool) -> None:
        """End the job: from this moment every state gets a stamp-only answer."""
        if job.finished.done():
            return
        self._phase = _Phase.STAMP_ONLY
        job.ended_usec = self._last_usec  # now: later states are after the end
        if hand_back and job.handback is not None:
            self._reserve(job)  # the hand-back goes out before the next answer
        job.finished.set_result((outcome, reason, hand_back))

    # ------------------------------------------------------------------ a job

    async def run(self, controller: Controller, path: CommandPath,
                  handback: HandBack | None = None, *, held: bool = False) -> JobReport:
        """Command the vehicle with `controller` over `path` until it is done, then hand
        back to `handback.mode`. Returns how it ended; a controller that raised is re-raised
        after the hand-back. Cancelled, it stops commanding at once (the autopilot's
        offboard-loss failsafe takes over) and propagates the cancellation. `held`: the job
        starts at the state a `reserve_hold()` kept back (its first answer is the job's)."""
        if held and self._reserved == 0:
            raise RunnerError("run(held=True) without a reserve_hold()")
        if self._job is not None:
            if held:
                self._release_reserved()
            raise RunnerError("a job is already running on this vehicle")
        modes = self.vehicle.modes
        try:
            number = modes.number(path.mode)
            if handback is not None:
                modes.number(handback.mode)
        except ValueError as exc:
            if held:
                self._release_reserved()
            raise RunnerError(str(exc)) from None
        job = _Job(controller, path, number, handback, self._loop.create_future(),
                   self._loop.create_future())
        if held:
            job.reserved += 1  # the caller's reservation is this job's to take over
        self._job = job
        self._arm_watchdog()
        try:
            await self._enter(job)
            if not job.finished.done():
                # the job runs in the receive callback from here; its watchers end it
                bound_s = 2 * self.settings.max_job_s + self.settings.entry_timeout_s
                done, _ = await asyncio.wait((job.finished,), timeout=bound_s)
                if not done:
                    self._finish(job, JobOutcome.ABORTED,
                                 f"no end within {bound_s:g} s of wall time", True)
        finally:
            self._phase = _Phase.STAMP_ONLY
            if self._watchdog is not None:
                self._watchdog.cancel()
                self._watchdog = None
            if job.confirm_timer is not None:
                job.confirm_timer.cancel()
            if not job.finished.done():  # cancelled: stop, tell nobody
                job.finished.cancel()
            self._job = None
            outcome, reason, hand_back = (job.finished.result() if not job.finished.cancelled()
                                          else (JobOutcome.ABORTED, "cancelled", False))
            # every reservation but the hand-back's is released here (the hand-back's is
            # taken over by its hold below)
            keep = 1 if hand_back and handback is not None and job.reserved > 0 else 0
            if job.reserved > keep:
                self._release_reserved(job.reserved - keep)
                job.reserved = keep
        handed_back = False
        if hand_back and handback is not None:
            problem = await self._hand_back(job, handback)
            handed_back = not problem
            if problem:
                outcome, reason = JobOutcome.ABORTED, f"{reason}; {problem}"
        if job.error is not None:
            raise job.error
        return JobReport(outcome, reason, path.name, path.mode,
                         handback.mode if handback is not None else None, handed_back,
                         job.commanded, _seconds(job.first_usec), _seconds(job.commanding_usec),
                         _seconds(job.ended_usec))

    def _arm_watchdog(self) -> None:
        self._watchdog = self._loop.call_later(self.settings.state_timeout_s, self._on_watchdog)

    async def _enter(self, job: _Job) -> None:
        path = job.path
        if path.pre_stream_s > 0:
            self._phase = _Phase.PRE_STREAM
            if job.reserved:  # a held start: its state gets the first setpoint
                job.reserved -= 1
                self._release_reserved()
            done, _ = await asyncio.wait((job.streamed, job.finished),
                                         timeout=self.settings.entry_timeout_s,
                                         return_when=asyncio.FIRST_COMPLETED)
            if not done:
                self._finish(job, JobOutcome.ABORTED, f"no {path.pre_stream_s:g} s of "
                             f"setpoints within {self.settings.entry_timeout_s:g} s", True)
            if job.finished.done():
                return
        if job.reserved:
            job.reserved -= 1  # the hold below takes the reservation over
        async with self.hold():
            if job.finished.done():
                return
            try:
                await self.vehicle.set_mode(path.mode, confirm=False)
            except ProtocolError as exc:  # refused or unanswered: we never had the vehicle
                self._finish(job, JobOutcome.ABORTED, f"entering {path.mode}: {exc}", False)
                return
            if job.finished.done():
                return
            job.commanding_usec = self._last_usec
            # a heartbeat that already shows the mode confirms it; later ones must
            job.confirmed = self.vehicle.custom_mode == job.mode_number
            self._phase = _Phase.COMMANDING
            if not job.confirmed:
                job.confirm_timer = self._loop.call_later(
                    self.settings.confirm_timeout_s, self._on_confirm_timeout, job)

    async def _hand_back(self, job: _Job, handback: HandBack) -> str:
        """Give the vehicle back; "" or what went wrong."""
        link = self.vehicle.link
        if link.closed:
            if job.reserved:
                job.reserved -= 1
                self._release_reserved()
            return f"the hand-back to {handback.mode} failed: the link is closed"
        if job.path.release is not None:
            release = job.path.release()
            for msg in release:
                self._address(msg)
            link.send_many(release)
        if job.reserved:
            job.reserved -= 1  # the hold below takes the hand-back's reservation over
        try:
            async with self.hold():
                if handback.mission_item is not None:
                    await self.vehicle.set_current_item(handback.mission_item)
                await self.vehicle.set_mode(handback.mode, confirm=False)
        except (ProtocolError, VehicleError, LinkError) as exc:
            return f"the hand-back to {handback.mode} failed: {exc}"
        return ""


def _seconds(usec: int | None) -> float | None:
    return None if usec is None else usec / 1e6


__all__ = [
    "STATE_MESSAGE",
    "CommandPath",
    "Controller",
    "HandBack",
    "JobOutcome",
    "JobReport",
    "OdometryState",
    "OffboardRunner",
    "RunnerError",
    "RunnerSettings",
    "RunnerStats",
    "ardupilot_guided",
    "ardupilot_manual_rc",
    "default_path",
    "px4_offboard",
    "stamp_only_answer",
]
