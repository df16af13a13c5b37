"""The asyncio side: one `Autopilot` on one MAVLink `Link`, and the simulation loop.

Messages are handled in the link's receive callback (no queue, no task per message): each one
goes to `Autopilot.on_message` and the replies go straight back. The loop steps the simulation
and paces it: real time, `speedup` K, or lockstep. In lockstep every published ODOMETRY opens a
`LockstepGate` and the loop waits, at most `lockstep_timeout_s` of wall-clock time, for the
command stamped with that state's time_usec (or time_boot_ms * 1000); the answer is applied in
the receive callback before the next step, so the closed loop is deterministic. A stamp-only
answer, SYSTEM_TIME(time_unix_usec=0, time_boot_ms=the state's), counts too: a companion that is
not commanding keeps a whole run (take-off, hand-over, landing) in lockstep with it. While a
lockstep peer is connected — it answered a published state within the last `LOCKSTEP_PEER_S`
of wall time — every state waits for its answer (bounded by the lockstep timeout; a miss is
counted); with nobody answering (a ground station only) the loop runs at real time, until an
answer to a published state arrives again.

In a clock group (`group`, `sitl.clockgroup`) each step first waits, when the group's horizon
is reached, for the slower members; pacing (real time, speed-up, lockstep) is then as above,
so every member still waits for its own controller. The tlog is then stamped with simulated
time (the Unix time of SYSTEM_TIME), the same stamp for the same instant on every vehicle.

An exception out of `Autopilot.on_message` is a bug, not bad input (bad input is answered where
it arises, with a NACK or a STATUSTEXT): it ends `serve()` with that exception.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass

from mission_io.link import RADIO_UNSIGNED_TYPES, Heartbeat, Link, LinkSettings, open_link
from mission_io.protocol.common import MISSION_MESSAGE_TYPES, Message
from mission_io.protocol.drivers import ServerTimer
from sitl.autopilot.core import Autopilot
from sitl.clock import LockstepGate, RealTimePacer
from sitl.clockgroup.member import GroupMember, open_member

#: lockstep: a peer that answered a published state this recently (wall clock) is still there,
#: so a missed answer does not drop the run to real time
LOCKSTEP_PEER_S = 3.0


@dataclass(frozen=True, slots=True)
class RunResult:
    steps: int
    sim_time_s: float
    wall_time_s: float
    crashed: bool
    lockstep_answered: int
    lockstep_missed: int

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def simulated_unix_us(ap: Autopilot) -> int:
    """The vehicle's simulated time as SYSTEM_TIME.time_unix_usec says it (Unix us)."""
    return round(ap.settings.unix_boot_s * 1e6) + ap.clock.time_usec


def link_settings_for(ap: Autopilot, tlog_path: str | None = None,
                      tlog_simulated: bool = False, signing_key: bytes | None = None,
                      on_signing_reject: Callable[[bytes], None] | None = None
                      ) -> LinkSettings:
    """The SITL's link settings; `tlog_simulated`: stamp the tlog with simulated time.
    With `signing_key` it signs what it sends and refuses every frame not signed with that
    key (a command has no effect; `on_signing_reject` hears of each), except RADIO_STATUS,
    which ArduPilot also takes unsigned from a SiK radio (GCS_Signing.cpp)."""
    return LinkSettings(system_id=ap.system_id, component_id=ap.component_id,
                        heartbeat=Heartbeat(**ap.heartbeat_fields(), mavlink_version=3),
                        tlog_path=tlog_path,
                        tlog_clock_us=(lambda: simulated_unix_us(ap)) if tlog_simulated
                        else None,
                        signing_key=signing_key,
                        allow_unsigned_types=RADIO_UNSIGNED_TYPES if signing_key is not None
                        else frozenset(),
                        on_signing_reject=on_signing_reject)


async def run_autopilot(ap: Autopilot, url: str, *, tlog_path: str | None = None,
                        on_ready: Callable[[Link], None] | None = None,
                        until: Callable[[Autopilot], bool] | None = None,
                        clock_group: tuple[str, int] | None = None,
                        signing_key: bytes | None = None,
                        on_signing_reject: Callable[[bytes], None] | None = None
                        ) -> RunResult:
    """Run `ap` on a link to `url` until cancelled (or until `until(ap)` holds, checked
    every step), in the clock group at `clock_group` (HOST, PORT) if given, signing with
    `signing_key` if given (`link_settings_for`). Opening errors raise `LinkError`; a group
    that cannot be joined, `ClockGroupError`."""
    settings = link_settings_for(ap, tlog_path, clock_group is not None, signing_key,
                                 on_signing_reject)
    async with open_link(url, settings) as link:
        if clock_group is None:
            return await serve(ap, link, on_ready=on_ready, until=until)
        async with open_member(clock_group, ap.system_id, ap.settings.vehicle.value,
                               round(ap.clock.dt_s * 1e6)) as group:
            return await serve(ap, link, on_ready=on_ready, until=until, group=group)


async def serve(ap: Autopilot, link: Link, *, on_ready: Callable[[Link], None] | None = None,
                until: Callable[[Autopilot], bool] | None = None,
                group: GroupMember | None = None) -> RunResult:
    loop = asyncio.get_running_loop()
    clock = ap.clock
    lockstep = clock.settings.mode == "lockstep"
    gate = (LockstepGate(clock.settings.lockstep_timeout_s, clock.settings.spin_s) if lockstep
            else None)
    if gate is not None:
        ap.on_stamp = gate.answer

    def send_all(messages: list[Message]) -> None:
        if messages:
            link.send_many(messages)  # one datagram per step's worth of telemetry

    def heartbeat_changed() -> None:
        if not link.closed:
            link.set_heartbeat(**ap.heartbeat_fields(), send_now=True)

    # Bad input is answered where it arises (a NACK, a STATUSTEXT); an exception out of a
    # handler is a bug: the listening subscription cancels this task and leaving its `with`
    # raises that exception (mission_io.link's callback rule), so serve() ends with it.
    def on_message(msg: Message) -> None:
        send_all(ap.on_message(msg, loop.time()))
        if msg.get_type() in MISSION_MESSAGE_TYPES:
            mission_timer.rearm()

    ap.on_heartbeat_change = heartbeat_changed
    pacer = RealTimePacer(clock.settings.max_lag_s)  # lockstep while nobody answers
    engaged = True
    answered_when_idle = 0
    # wall clock of the last answered state; None at boot, where one miss means nobody is there
    last_answer_s: float | None = None
    start_wall = time.monotonic()
    start_steps = clock.steps
    with link.listen(None, on_message) as listener:
        mission_timer = ServerTimer(link, ap.mission_server, subscription=listener)
        if on_ready is not None:
            on_ready(link)
        try:
            if group is not None:
                await group.join(clock.time_usec)
            while until is None or not until(ap):
                if group is not None and group.must_wait(clock.time_usec):
                    await group.wait_for(clock.time_usec)
                send_all(ap.step())
                if gate is None:
                    await clock.pace()
                    continue
                stamp = ap.published_stamp_us
                if stamp is not None:
                    gate.publish(stamp)
                    if engaged:
                        if await gate.wait():
                            last_answer_s = time.monotonic()
                        elif last_answer_s is None or \
                                time.monotonic() - last_answer_s > LOCKSTEP_PEER_S:
                            engaged = False  # nobody answers: run at real time meanwhile
                            answered_when_idle = gate.answered
                            pacer.reset()
                        continue
                if not engaged:
                    if gate.answered != answered_when_idle:
                        engaged = True  # a controller answered a published state again
                        last_answer_s = time.monotonic()
                    else:
                        await pacer.pace(clock.time_s)
                elif clock.steps % 64 == 0:
                    await asyncio.sleep(0)  # let the link breathe between gated states
        finally:
            if group is not None:
                group.leave(clock.time_usec)
            mission_timer.cancel()
            ap.on_heartbeat_change = None
            ap.on_stamp = None
    wall = time.monotonic() - start_wall
    return RunResult(clock.steps - start_steps, clock.time_s, wall, ap.crashed,
                     gate.answered if gate else 0, gate.missed if gate else 0)


__all__ = ["RunResult", "run_autopilot", "serve", "simulated_unix_us"]
