"""The clock group's coordinator: a barrier over loopback UDP that makes N SITL processes step
one simulated time together (`sitl clock-group`).

Protocol (datagrams in `sitl.clockgroup.wire`):

- Each member (a `sitl --clock-group HOST:PORT`) sends JOIN before its first step, with its id
  (its MAVLink system id), its step and its name, and repeats it until WELCOME. The group starts
  when `members` have joined (or, after `join_timeout_s`, with those that did; none: it fails).
  A JOIN after the start is refused (REJECT): a late member would start at its own time 0.
- The coordinator keeps every member's simulated time t_j and grants a horizon
  H = min_j t_j + quantum (GRANT, sent to every member each time H rises). A member takes steps
  while its time is below H; there it sends REPORT(t) and waits. So no member is ever more than
  one quantum (plus one step) ahead of another, and the state each one publishes at simulated
  time T is published at nearly the same wall time by all. With lockstep, a member reports only
  after its own companion has answered its last state: each SITL still waits for its own
  controller, and the group for its slowest member.
- Pacing stays with the members: in real time (or at a speed-up) each one still sleeps until
  the wall clock catches up, so the group keeps real time; in lockstep none sleeps.
- A member that owes progress (its time is below H) and has not reported for
  `member_timeout_s` of wall time is dropped, with a log line; the others go on. A member's
  LEAVE (on a clean stop) drops it at once. A report from a dropped member is answered DROPPED,
  and that member runs on by its own clock. When the last member has gone, the group ends.
- Loss: a member repeats an unanswered REPORT every `RETRY_S`; a repeated report (no progress)
  is answered with the current GRANT, so a lost datagram costs a retry, never a hang.

`Coordinator` is the sans-I/O core (datagrams in, datagrams out, wall time passed in);
`run_coordinator` drives it on an asyncio datagram endpoint. Nothing polls: the coordinator
sleeps until a datagram arrives or a member's deadline is due.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass

from sitl.clockgroup.wire import Datagram, Kind, unpack
from sitl.errors import ClockGroupError, SettingsError

Address = tuple[str, int]
Outgoing = list[tuple[bytes, Address]]


@dataclass(frozen=True, slots=True)
class GroupSettings:
    members: int
    #: how far (simulated) the group may run ahead of its slowest member
    quantum_us: int = 10_000
    #: wall seconds a member may owe progress before it is dropped
    member_timeout_s: float = 5.0
    #: wall seconds to wait for all members before starting with those that joined
    join_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        if isinstance(self.members, bool) or not 1 <= self.members <= 255:
            raise SettingsError(f"clock group: members must be 1..255, not {self.members}")
        if not 1 <= self.quantum_us <= 10_000_000:
            raise SettingsError(
                f"clock group: quantum must be 1 us .. 10 s, not {self.quantum_us} us")
        for name in ("member_timeout_s", "join_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise SettingsError(f"clock group: {name} must be > 0, not {value}")


@dataclass(slots=True)
class _Member:
    id: int
    name: str
    address: Address
    step_us: int
    time_us: int
    #: wall time since when it owes progress (its last report, or the grant that let it go)
    since_s: float


def _seconds(us: int) -> str:
    return f"{us / 1e6:.3f} s"


class Coordinator:
    """The sans-I/O coordinator (module docstring). `log` collects its log lines (joins,
    the start, drops, leaves, the end), which the driver prints and clears."""

    def __init__(self, settings: GroupSettings, now_s: float) -> None:
        self.settings = settings
        self.members: dict[int, _Member] = {}
        self.dropped: dict[int, str] = {}  # id -> why
        self.horizon_us = 0
        self.started = False
        self.finished = False
        self.failure: str | None = None
        self.log: list[str] = []
        self._created_s = now_s

    # ------------------------------------------------------------------ inputs

    def on_datagram(self, data: bytes, address: Address, now_s: float) -> Outgoing:
        try:
            dgram = unpack(data)
        except ClockGroupError:
            return []  # a stray sender on our port: not ours to answer
        if dgram.kind is Kind.JOIN:
            return self._on_join(dgram, address, now_s)
        if dgram.kind is Kind.REPORT:
            return self._on_report(dgram, address, now_s)
        if dgram.kind is Kind.LEAVE:
            member = self.members.get(dgram.member)
            if member is not None and member.address == address:
                self.log.append(f"member {member.id} ({member.name}) left at "
                                f"{_seconds(dgram.value_us)}")
                return self._remove(member.id, "left", now_s)
        return []

    def on_timer(self, now_s: float) -> Outgoing:
        out: Outgoing = []
        if not self.started:
            if now_s - self._created_s >= self.settings.join_timeout_s:
                if not self.members:
                    self.failure = (f"no member joined in {self.settings.join_timeout_s:g} s")
                    self.finished = True
                    self.log.append(self.failure)
                    return []
                names = ", ".join(f"{m.id} ({m.name})" for m in self.members.values())
                self.log.append(f"only {len(self.members)} of {self.settings.members} members "
                                f"joined in {self.settings.join_timeout_s:g} s; starting with "
                                f"{names}")
                out += self._start(now_s)
            return out
        timeout = self.settings.member_timeout_s
        for member in list(self.members.values()):
            if member.time_us < self.horizon_us and now_s - member.since_s >= timeout:
                why = (f"no progress for {now_s - member.since_s:.1f} s (its time "
                       f"{_seconds(member.time_us)}, the horizon {_seconds(self.horizon_us)})")
                self.log.append(f"dropped member {member.id} ({member.name}): {why}")
                out += [(Datagram(Kind.DROPPED, text=why).pack(), member.address)]
                out += self._remove(member.id, why, now_s)
        return out

    def next_deadline_s(self) -> float | None:
        """Wall time of the next timeout to check (None: none is pending)."""
        if self.finished:
            return None
        if not self.started:
            return self._created_s + self.settings.join_timeout_s
        owing = [m.since_s for m in self.members.values() if m.time_us < self.horizon_us]
        return min(owing) + self.settings.member_timeout_s if owing else None

    # ------------------------------------------------------------------ rules

    def _on_join(self, dgram: Datagram, address: Address, now_s: float) -> Outgoing:
        def reject(why: str) -> Outgoing:
            return [(Datagram(Kind.REJECT, text=why).pack(), address)]

        member = self.members.get(dgram.member)
        if member is not None:
            if member.address != address:
                return reject(f"member id {dgram.member} is taken by "
                              f"{member.address[0]}:{member.address[1]}")
            return self._welcome(member)  # a repeated JOIN: our WELCOME was lost
        if self.started or self.finished:
            return reject(f"the group started at t=0 and is at {_seconds(self.horizon_us)}: "
                          "a member can join only before the start")
        if dgram.member == 0 or dgram.arg == 0:
            return reject("a member needs an id 1..255 and a step > 0")
        member = _Member(dgram.member, dgram.text or "?", address, dgram.arg, dgram.value_us,
                         now_s)
        self.members[member.id] = member
        self.log.append(f"member {member.id} ({member.name}) joined from "
                        f"{address[0]}:{address[1]}, step {member.step_us / 1000:g} ms "
                        f"({len(self.members)} of {self.settings.members})")
        out = self._welcome(member)
        if len(self.members) == self.settings.members:
            out += self._start(now_s)
        return out

    def _welcome(self, member: _Member) -> Outgoing:
        out = [(Datagram(Kind.WELCOME, value_us=self.horizon_us,
                         arg=round(self.settings.member_timeout_s * 1000)).pack(),
                member.address)]
        if self.started:
            out.append((self._grant(), member.address))
        return out

    def _start(self, now_s: float) -> Outgoing:
        self.started = True
        self.log.append(f"started with {len(self.members)} members at "
                        f"{_seconds(min(m.time_us for m in self.members.values()))}")
        return self._advance(now_s, force=True)

    def _on_report(self, dgram: Datagram, address: Address, now_s: float) -> Outgoing:
        member = self.members.get(dgram.member)
        if member is None or member.address != address:
            why = self.dropped.get(dgram.member, "not a member of this group")
            kind = Kind.DROPPED if dgram.member in self.dropped else Kind.REJECT
            return [(Datagram(kind, text=why).pack(), address)]
        if dgram.value_us > member.time_us:  # progress
            member.time_us = dgram.value_us
            member.since_s = now_s
            return self._advance(now_s)
        # a repeated report (its GRANT was lost, or it waits for a slower member): answered,
        # so that it knows the group is there
        return [(self._grant(), address)]

    def _grant(self) -> bytes:
        return Datagram(Kind.GRANT, value_us=self.horizon_us).pack()

    def _advance(self, now_s: float, force: bool = False) -> Outgoing:
        """Raise the horizon to the slowest member's time + the quantum; GRANT to all if it
        rose (or `force`)."""
        if not self.started or not self.members:
            return []
        horizon = min(m.time_us for m in self.members.values()) + self.settings.quantum_us
        if horizon <= self.horizon_us and not force:
            return []
        old = self.horizon_us
        self.horizon_us = max(horizon, old)
        grant = self._grant()
        out: Outgoing = []
        for m in self.members.values():
            if (force or m.time_us >= old) and m.time_us < self.horizon_us:
                m.since_s = now_s  # it was waiting: it owes progress from now on
            out.append((grant, m.address))
        return out

    def _remove(self, member_id: int, why: str, now_s: float) -> Outgoing:
        member = self.members.pop(member_id)
        self.dropped[member_id] = why
        if self.started and not self.members:
            self.finished = True
            self.log.append(f"all members gone at {_seconds(member.time_us)}; the group ends")
            return []
        return self._advance(now_s)


async def run_coordinator(settings: GroupSettings, host: str, port: int, *,
                          on_ready: Callable[[Address], None] | None = None,
                          log: Callable[[str], None] = print) -> Coordinator:
    """Serve one clock group on UDP `host:port` (port 0: one the OS picks, passed to
    `on_ready`) until it ends (every member gone) or the task is cancelled. Returns the core,
    whose `failure` says why it ended without a start. An address in use is `OSError`."""
    loop = asyncio.get_running_loop()
    core = Coordinator(settings, loop.time())
    ended = asyncio.Event()

    class _Protocol(asyncio.DatagramProtocol):
        transport: asyncio.DatagramTransport | None = None

        def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
            address = (str(addr[0]), int(addr[1]))
            send(core.on_datagram(data, address, loop.time()))

        def error_received(self, exc: Exception) -> None:
            pass  # an ICMP unreachable from a member that died: its timeout drops it

    protocol = _Protocol()

    def send(out: Outgoing) -> None:
        transport = protocol.transport
        for data, address in out:
            if transport is not None and not transport.is_closing():
                transport.sendto(data, address)
        for line in core.log:
            log(line)
        core.log.clear()
        if core.finished:
            ended.set()

    transport, _ = await loop.create_datagram_endpoint(lambda: protocol, local_addr=(host, port))
    protocol.transport = transport
    try:
        bound = transport.get_extra_info("sockname")
        if on_ready is not None:
            on_ready((str(bound[0]), int(bound[1])))
        # Deadlines only move later as members progress, so waking at the earliest one known
        # (or every half timeout) and checking is enough: no wake-up per datagram.
        idle_s = settings.member_timeout_s / 2
        while not core.finished:
            deadline = core.next_deadline_s()
            now = loop.time()
            wait_s = idle_s if deadline is None else min(idle_s, max(0.0, deadline - now))
            try:
                async with asyncio.timeout(wait_s):
                    await ended.wait()
            except TimeoutError:
                send(core.on_timer(loop.time()))
    finally:
        transport.close()
    return core
