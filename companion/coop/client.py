"""A vehicle's side of the headland gate: `HeadlandGate` (`companion.coop.gate`) over the
server (`companion.coop.server`, JSON lines on TCP: `companion.coop.wire`).

    async with headland_gate("127.0.0.1:40123", "rover", timeout_s=5.0) as gate:
        gate.request(h)          # the control loop: never blocks, never awaits
        gate.granted(h)
        gate.release(h)
        await gate.sync()        # a coroutine: every op so far answered, the state fresh

`request`/`release` queue a line for the writer task and return; `granted` reads the newest
state the server sent (answers and pushes arrive in order on the one connection, and a state
that predates this vehicle's latest op is not applied, so a release is never undone by a stale
answer). `sync` sends a ping and waits for its answer: the server answers in order, so after
it every earlier op has been applied and `granted` says what the server says now.

Determinism (lockstep): a job that must not let the wall clock decide when a grant takes
effect awaits `sync` while its simulated time stands still (the rover's job holds the answer
to the SITL's next state meanwhile: `companion.jobs.rover_gate`).

Deadlines: the connection and the hello within `timeout_s`; then a ping every third of the
shorter of `timeout_s` and the server's heartbeat deadline (its welcome says it), and a server
silent for `timeout_s` (or a refused
op, or a closed connection) makes the gate *lost*: `granted` is False for every headland from
then on (a vehicle stops short of the next headland) and `lost` says why. The reader, writer
and heartbeat are tasks of one TaskGroup, ended when the block ends; the outgoing queue is
bounded (`queue_size`: a full one is a lost gate, not a blocked control loop).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from typing import Any

from companion.coop.wire import (
    MAX_LINE,
    GateWireError,
    decode,
    encode,
    key_from_wire,
    key_to_wire,
    parse_address,
)
from companion.errors import CompanionError
from companion.planning.cooperative import HeadlandKey
from mission_io.taskgroup import task_group


class GateLostError(CompanionError, ConnectionError):
    """The headland gate cannot be reached, refused this vehicle, or went silent."""


class GateClient:
    """The HeadlandGate of one vehicle (module docstring). Built by `headland_gate`."""

    def __init__(self, vehicle: str, address: str, timeout_s: float, queue_size: int = 64,
                 server_timeout_s: float | None = None) -> None:
        self.vehicle = vehicle
        self.address = address
        self.timeout_s = timeout_s
        #: a ping at least every third of the shorter of our deadline and the server's
        self.ping_period_s = min(timeout_s, server_timeout_s or timeout_s) / 3.0
        self._out: asyncio.Queue[bytes] = asyncio.Queue(queue_size)
        self._held: HeadlandKey | None = None
        self._waiting: HeadlandKey | None = None
        self._next_id = 0
        self._op_id = 0  # the latest request/release sent
        self._answered = 0  # the latest id answered
        self._pings: dict[int, asyncio.Future[None]] = {}
        self.lost: str | None = None
        #: round trips of `sync` (answers awaited)
        self.syncs = 0

    # ------------------------------------------------------------------ HeadlandGate

    def request(self, headland: HeadlandKey) -> None:
        if self.lost is not None or headland in (self._held, self._waiting):
            return
        self._waiting = headland
        self._op_id = self._send({"op": "request", "headland": key_to_wire(headland)})

    def granted(self, headland: HeadlandKey) -> bool:
        return self.lost is None and self._held == headland

    def release(self, headland: HeadlandKey) -> None:
        if self.lost is not None or headland not in (self._held, self._waiting):
            return
        if self._held == headland:
            self._held = None
        if self._waiting == headland:
            self._waiting = None
        self._op_id = self._send({"op": "release", "headland": key_to_wire(headland)})

    # ------------------------------------------------------------------ beyond the protocol

    @property
    def held(self) -> HeadlandKey | None:
        return self._held if self.lost is None else None

    async def sync(self, timeout_s: float | None = None) -> None:
        """Every op so far answered, the state the server's now; GateLostError (and the gate
        lost) when no answer comes within `timeout_s` (None: the gate's)."""
        wait_s = self.timeout_s if timeout_s is None else timeout_s
        if self.lost is not None:
            raise GateLostError(self.lost)
        loop = asyncio.get_running_loop()
        waiter: asyncio.Future[None] = loop.create_future()
        ident = self._send({"op": "ping"})
        self._pings[ident] = waiter
        self.syncs += 1
        try:
            async with asyncio.timeout(wait_s):
                await waiter
        except TimeoutError:
            self._lose(f"the headland gate at {self.address} did not answer within "
                       f"{wait_s:g} s")
        finally:
            self._pings.pop(ident, None)
        if self.lost is not None:
            raise GateLostError(self.lost)

    # ------------------------------------------------------------------ inside

    def _send(self, message: dict[str, Any]) -> int:
        self._next_id += 1
        message["id"] = self._next_id
        try:
            self._out.put_nowait(encode(message))
        except asyncio.QueueFull:
            self._lose(f"the headland gate at {self.address} does not take our lines "
                       f"({self._out.maxsize} queued)")
        return self._next_id

    def _lose(self, why: str) -> None:
        if self.lost is None:
            self.lost = why
        for waiter in self._pings.values():
            if not waiter.done():
                waiter.set_result(None)

    def _on_message(self, msg: dict[str, Any]) -> None:
        op = msg.get("op")
        ident = msg.get("id")
        if isinstance(ident, int):
            self._answered = max(self._answered, ident)
        if op == "error":
            self._lose(f"the headland gate refused {self.vehicle}: {msg.get('error')}")
            return
        if op != "state":
            raise GateWireError(f"unexpected op {op!r}")
        # a state from before this vehicle's latest op would undo it locally: skip it
        if self._answered >= self._op_id:
            self._held = key_from_wire(msg.get("held"))
            self._waiting = key_from_wire(msg.get("waiting"))
        if isinstance(ident, int):
            waiter = self._pings.get(ident)
            if waiter is not None and not waiter.done():
                waiter.set_result(None)

    async def _read(self, reader: asyncio.StreamReader) -> None:
        try:
            while self.lost is None:
                async with asyncio.timeout(self.timeout_s):
                    line = await reader.readline()
                if not line:
                    self._lose(f"the headland gate at {self.address} closed the connection")
                    return
                self._on_message(decode(line))
        except TimeoutError:
            self._lose(f"the headland gate at {self.address} was silent for "
                       f"{self.timeout_s:g} s")
        except (GateWireError, ValueError, OSError) as exc:
            self._lose(f"the headland gate at {self.address}: {exc}")

    async def _write(self, writer: asyncio.StreamWriter) -> None:
        try:
            while self.lost is None:
                data = await self._out.get()
                writer.write(data)
                async with asyncio.timeout(self.timeout_s):
                    await writer.drain()
        except TimeoutError:
            self._lose(f"the headland gate at {self.address} does not read (a write did not "
                       f"drain within {self.timeout_s:g} s)")
        except OSError as exc:
            self._lose(f"the headland gate at {self.address}: {exc.strerror or exc}")

    async def _beat(self) -> None:
        while self.lost is None:
            await asyncio.sleep(self.ping_period_s)
            self._send({"op": "ping"})


@contextlib.asynccontextmanager
async def headland_gate(address: str, vehicle: str, timeout_s: float
                        ) -> AsyncIterator[GateClient]:
    """The gate at `address` (HOST:PORT) for `vehicle`, open for the block (module
    docstring). GateLostError (one line) when it cannot be reached or refuses the vehicle."""
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"timeout_s must be > 0, not {timeout_s!r}")
    try:
        host, port = parse_address(address)
    except GateWireError as exc:
        raise GateLostError(str(exc)) from None
    writer: asyncio.StreamWriter | None = None
    try:
        async with asyncio.timeout(timeout_s):
            reader, writer = await asyncio.open_connection(host, port, limit=MAX_LINE)
            writer.write(encode({"op": "hello", "vehicle": vehicle}))
            await writer.drain()
            answer = decode(await reader.readline())
    except TimeoutError:
        if writer is not None:
            writer.close()
        raise GateLostError(f"the headland gate at {address} did not answer within "
                            f"{timeout_s:g} s") from None
    except (OSError, GateWireError) as exc:
        if writer is not None:
            writer.close()
        text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise GateLostError(f"the headland gate at {address}: {text}") from None
    if answer.get("op") != "welcome":
        writer.close()
        raise GateLostError(f"the headland gate at {address} refused {vehicle}: "
                            f"{answer.get('error', answer)}")
    deadline = answer.get("heartbeat_timeout_s")
    client = GateClient(vehicle, address, timeout_s, server_timeout_s=float(deadline)
                        if isinstance(deadline, int | float) and deadline > 0 else None)
    try:
        async with task_group() as tg:  # the body's own exception comes back as itself
            tasks = [tg.create_task(client._read(reader)),
                     tg.create_task(client._write(writer)), tg.create_task(client._beat())]
            try:
                yield client
            finally:
                client._lose("closed")
                for task in tasks:
                    task.cancel()
    finally:
        writer.close()


__all__ = ["GateClient", "GateLostError", "headland_gate"]
