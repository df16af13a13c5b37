"""A SITL's side of a clock group (`sitl --clock-group HOST:PORT`; the protocol is in
`sitl.clockgroup.coordinator`).

`GroupMember.join` is awaited once before the first step; then, before each step, the
simulation loop asks `must_wait(time_us)` (a comparison, no await) and, only at the horizon,
awaits `wait_for(time_us)`. Every wait is bounded: an unanswered REPORT is repeated every
`RETRY_S`, and a coordinator silent for `SILENCE_S` (or one that dropped this member) is left:
the vehicle logs it once and runs on by its own clock, so a dead coordinator never hangs a
vehicle. No task is created: datagrams are handled in the endpoint's callback.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import AsyncIterator, Callable
from typing import cast

from sitl.clockgroup.wire import Datagram, Kind, unpack
from sitl.errors import ClockGroupError

#: wall seconds between repeats of an unanswered JOIN or REPORT
RETRY_S = 0.25
#: wall seconds without a datagram from the coordinator (while waiting) before leaving it
SILENCE_S = 10.0


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def parse_group_address(text: str, option: str = "--clock-group", lowest_port: int = 1
                        ) -> tuple[str, int]:
    """`HOST:PORT` (ClockGroupError naming `option` and what is wrong)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ClockGroupError(f"{option}: expected HOST:PORT, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise ClockGroupError(f"{option}: port {port!r} in {text!r} is not a number") from None
    if not lowest_port <= number <= 65535:
        raise ClockGroupError(f"{option}: port {number} is not {lowest_port}..65535")
    return host, number


class GroupMember(asyncio.DatagramProtocol):
    """One member's state: the horizon granted, and whether it still belongs to the group."""

    def __init__(self, member_id: int, name: str, step_us: int, *,
                 join_timeout_s: float = 60.0, silence_s: float = SILENCE_S,
                 log: Callable[[str], None] = _stderr) -> None:
        self.member_id = member_id
        self.name = name
        self.step_us = step_us
        self.join_timeout_s = join_timeout_s
        self.silence_s = silence_s
        self.log = log
        self.horizon_us = 0
        self.welcomed = False
        #: why this member runs on its own clock now (None: it is in the group)
        self.detached: str | None = None
        self.waits = 0  # how many times a step waited for the group
        self._transport: asyncio.DatagramTransport | None = None
        self._event = asyncio.Event()
        self._rejected: str | None = None
        self._heard_s = 0.0

    # ---------------------------------------------------------------- datagrams

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # asyncio's selector datagram transport is not a DatagramTransport subclass (3.11)
        self._transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            dgram = unpack(data)
        except ClockGroupError:
            return
        self._heard_s = asyncio.get_running_loop().time()
        if dgram.kind is Kind.WELCOME:
            self.welcomed = True
        elif dgram.kind is Kind.GRANT:
            self.horizon_us = max(self.horizon_us, dgram.value_us)
        elif dgram.kind in (Kind.REJECT, Kind.DROPPED):
            self._rejected = f"{dgram.kind.name.lower()}: {dgram.text}"
        self._event.set()

    def error_received(self, exc: Exception) -> None:
        pass  # nobody listens at the coordinator's port (yet): the retries and deadlines act

    def _send(self, kind: Kind, time_us: int, arg: int = 0, text: str = "") -> None:
        if self._transport is not None and not self._transport.is_closing():
            self._transport.sendto(Datagram(kind, self.member_id, time_us, arg, text).pack())

    # ---------------------------------------------------------------- the simulation's side

    async def join(self, time_us: int = 0) -> None:
        """JOIN (repeated) until WELCOME; ClockGroupError if refused or nobody answers in
        `join_timeout_s`. The group's start is then awaited by the first `wait_for`."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.join_timeout_s
        while not self.welcomed:
            if self._rejected is not None:
                raise ClockGroupError(f"clock group refused member {self.member_id}: "
                                      f"{self._rejected}")
            if loop.time() >= deadline:
                raise ClockGroupError(
                    f"no clock group answered in {self.join_timeout_s:g} s (is `sitl "
                    "clock-group` running there?)")
            self._event.clear()
            self._send(Kind.JOIN, time_us, self.step_us, self.name)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(RETRY_S):
                    await self._event.wait()
        if self._rejected is not None:
            raise ClockGroupError(f"clock group refused member {self.member_id}: "
                                  f"{self._rejected}")

    def must_wait(self, time_us: int) -> bool:
        """Whether the step from `time_us` has to wait for the group."""
        return self.detached is None and time_us >= self.horizon_us

    async def wait_for(self, time_us: int) -> None:
        """Report `time_us` and wait until the horizon is beyond it (or this member leaves
        the group: dropped, refused, or the coordinator silent for `silence_s`)."""
        loop = asyncio.get_running_loop()
        self.waits += 1
        self._heard_s = loop.time()
        next_send = 0.0
        while self.must_wait(time_us):
            if self._rejected is not None:
                self._detach(f"the group {self._rejected}")
                return
            now = loop.time()
            if now - self._heard_s >= self.silence_s:
                self._detach(f"the coordinator was silent for {self.silence_s:g} s")
                return
            if now >= next_send:
                self._send(Kind.REPORT, time_us)
                next_send = now + RETRY_S
            self._event.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(next_send - now):
                    await self._event.wait()

    def leave(self, time_us: int) -> None:
        """LEAVE (once, best effort: a lost one is a timeout at the coordinator)."""
        if self.detached is None:
            self._send(Kind.LEAVE, time_us)
        self.detached = self.detached or "left"

    def _detach(self, why: str) -> None:
        self.detached = why
        self.log(f"sitl: system {self.member_id} ({self.name}) left its clock group: {why}; "
                 "running on by its own clock")


@contextlib.asynccontextmanager
async def open_member(address: tuple[str, int], member_id: int, name: str, step_us: int,
                      **kwargs: object) -> AsyncIterator[GroupMember]:
    """A `GroupMember` on its own UDP socket towards the coordinator at `address`; closed on
    exit."""
    loop = asyncio.get_running_loop()
    member = GroupMember(member_id, name, step_us, **kwargs)  # type: ignore[arg-type]
    try:
        transport, _ = await loop.create_datagram_endpoint(lambda: member,
                                                           remote_addr=address)
    except OSError as exc:
        raise ClockGroupError(f"clock group {address[0]}:{address[1]}: "
                              f"{exc.strerror or exc}") from exc
    try:
        yield member
    finally:
        transport.close()
