"""The headland gate's server: `Reservations` (`companion.coop.headlands`) on loopback TCP,
JSON lines (`companion.coop.wire`); `companion field` serves it for the two vehicles.

    async with serve_headlands("127.0.0.1", 0) as server:   # port 0: the OS picks one
        print(server.address)                              # ("127.0.0.1", 40123)
        ...

Per connection: the hello within `hello_timeout_s`, then one line at least every
`heartbeat_timeout_s` (the client pings), else the vehicle is gone and loses its holds; the
same when its connection closes or it does not read its answers (a full outgoing queue of
`queue_size`, or a write that does not drain within `write_timeout_s`). Every task — the
connections' readers and writers — is owned by the server's TaskGroup and ended on exit.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

from companion.coop.headlands import ReservationError, Reservations, check_key, check_name
from companion.coop.wire import MAX_LINE, GateWireError, decode, encode, key_to_wire
from companion.errors import CompanionError
from mission_io.taskgroup import task_group


class GateServerError(CompanionError, OSError):
    """The gate's address cannot be served (in use, not local)."""


@dataclass(frozen=True)
class GateServerSettings:
    heartbeat_timeout_s: float = 5.0
    hello_timeout_s: float = 5.0
    write_timeout_s: float = 5.0
    queue_size: int = 64

    def __post_init__(self) -> None:
        for name in ("heartbeat_timeout_s", "hello_timeout_s", "write_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GateServerSettings.{name} must be > 0, not {value!r}")
        if self.queue_size < 1:
            raise ValueError(f"GateServerSettings.queue_size must be >= 1, not "
                             f"{self.queue_size}")


@dataclass(eq=False)
class _Connection:
    vehicle: str
    out: asyncio.Queue[bytes | None]
    writer: asyncio.StreamWriter


@dataclass(frozen=True)
class GateEvent:
    """One line of the server's log (wall seconds from its start)."""

    time_s: float
    vehicle: str
    event: str  # joined, request, granted, release, left, dropped
    headland: tuple[int, str] | None = None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"time_s": round(self.time_s, 3), "vehicle": self.vehicle, "event": self.event,
                "headland": key_to_wire(self.headland), "note": self.note}


@dataclass(eq=False)
class HeadlandServer:
    settings: GateServerSettings
    core: Reservations
    address: tuple[str, int] = ("", 0)
    events: list[GateEvent] = field(default_factory=list)
    log: Callable[[str], None] | None = None
    #: lines received from each vehicle (ops and pings), and set on every one
    lines: dict[str, int] = field(default_factory=dict)
    activity: asyncio.Event = field(default_factory=asyncio.Event)
    _connections: dict[str, _Connection] = field(default_factory=dict)
    _tg: asyncio.TaskGroup | None = None
    _tasks: set[asyncio.Task[None]] = field(default_factory=set)
    _t0: float = 0.0

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _event(self, vehicle: str, event: str, headland: tuple[int, str] | None = None,
               note: str = "") -> None:
        ev = GateEvent(self._now() - self._t0, vehicle, event, headland, note)
        self.events.append(ev)
        if self.log is not None:
            where = "" if headland is None else f" headland {headland[1]} of parcel {headland[0]}"
            self.log(f"{vehicle} {event}{where}{': ' + note if note else ''}")

    def _spawn(self, coro: Any) -> None:
        assert self._tg is not None
        task = self._tg.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._spawn(self._serve(reader, writer))

    # ------------------------------------------------------------------ one connection

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        s = self.settings
        out: asyncio.Queue[bytes | None] = asyncio.Queue(s.queue_size)
        self._spawn(self._write(writer, out))
        conn: _Connection | None = None
        why = "its connection closed"
        try:
            try:
                async with asyncio.timeout(s.hello_timeout_s):
                    hello = decode(await reader.readline())
                if hello.get("op") != "hello":
                    raise GateWireError("the first line must be a hello")
                name = check_name(hello.get("vehicle"))
                self.core.join(name, self._now())
            except (TimeoutError, GateWireError, ReservationError, ValueError) as exc:
                text = "no hello in time" if isinstance(exc, TimeoutError) else str(exc)
                self._put(out, {"op": "error", "error": text})
                return
            conn = _Connection(name, out, writer)
            self._connections[name] = conn
            self._event(name, "joined")
            self._put(out, {"op": "welcome",
                            "heartbeat_timeout_s": s.heartbeat_timeout_s})
            while True:
                try:
                    async with asyncio.timeout(s.heartbeat_timeout_s):
                        line = await reader.readline()
                except TimeoutError:
                    why = f"silent for {s.heartbeat_timeout_s:g} s"
                    break
                if not line:
                    break
                if not self._on_line(conn, line):
                    why = "it does not read its answers"
                    break
        except (ConnectionError, ValueError, OSError):
            pass  # a line too long (ValueError from readline), a reset: the vehicle is gone
        finally:
            if conn is not None:
                self._drop(conn, why)
            with contextlib.suppress(asyncio.QueueFull):
                out.put_nowait(None)

    def _drop(self, conn: _Connection, why: str) -> None:
        if self._connections.get(conn.vehicle) is not conn:
            return
        del self._connections[conn.vehicle]
        held = self.core.state(conn.vehicle).held
        changed = self.core.leave(conn.vehicle, self._now())
        self._event(conn.vehicle, "left", held,
                    why + ("; its headland is released" if held is not None else ""))
        self._notify(changed)
        conn.writer.close()

    async def _write(self, writer: asyncio.StreamWriter, out: asyncio.Queue[bytes | None]
                     ) -> None:
        try:
            while (data := await out.get()) is not None:
                writer.write(data)
                async with asyncio.timeout(self.settings.write_timeout_s):
                    await writer.drain()
        except (TimeoutError, ConnectionError, OSError):
            pass
        finally:
            writer.close()

    def _put(self, out: asyncio.Queue[bytes | None], message: dict[str, Any]) -> bool:
        try:
            out.put_nowait(encode(message))
        except asyncio.QueueFull:
            return False
        return True

    def _state(self, vehicle: str, ident: int | None = None) -> dict[str, Any]:
        st = self.core.state(vehicle)
        msg: dict[str, Any] = {"op": "state", "held": key_to_wire(st.held),
                               "waiting": key_to_wire(st.waiting)}
        if ident is not None:
            msg["id"] = ident
        return msg

    def _notify(self, vehicles: list[str]) -> None:
        for v in dict.fromkeys(vehicles):
            conn = self._connections.get(v)
            if conn is None:
                continue
            held = self.core.state(v).held
            if held is not None:
                self._event(v, "granted", held)
            if not self._put(conn.out, self._state(v)):
                self._drop(conn, "it does not read its answers")

    def _on_line(self, conn: _Connection, line: bytes) -> bool:
        """One op; False when the answer cannot be queued (the vehicle does not read)."""
        name = conn.vehicle
        now = self._now()
        self.core.heard(name, now)
        self.lines[name] = self.lines.get(name, 0) + 1
        self.activity.set()
        ident: int | None = None
        try:
            msg = decode(line)
            raw_id = msg.get("id")
            if not isinstance(raw_id, int) or isinstance(raw_id, bool):
                raise GateWireError("an op needs an integer id")
            ident = raw_id
            op = msg["op"]
            changed: list[str] = []
            if op in ("request", "release"):
                key = check_key(msg.get("headland"))
                self._event(name, op, key)
                if op == "request":
                    changed = self.core.request(name, key, now)
                else:
                    changed = self.core.release(name, key, now)
            elif op != "ping":
                raise GateWireError(f"unknown op {op!r}")
        except (GateWireError, ReservationError) as exc:
            answer: dict[str, Any] = {"op": "error", "error": str(exc)}
            if ident is not None:
                answer["id"] = ident
            return self._put(conn.out, answer)
        # the answer first, then the others' pushes (this vehicle's own grant is its answer)
        if name in changed and self.core.state(name).held is not None:
            self._event(name, "granted", self.core.state(name).held)
        ok = self._put(conn.out, self._state(name, ident))
        self._notify([v for v in changed if v != name])
        return ok


@contextlib.asynccontextmanager
async def serve_headlands(host: str = "127.0.0.1", port: int = 0,
                          settings: GateServerSettings | None = None,
                          log: Callable[[str], None] | None = None
                          ) -> AsyncIterator[HeadlandServer]:
    """Serve the gate at host:port (0: a free port; `server.address` is the bound one) until
    the block ends. GateServerError when the address cannot be served."""
    s = settings if settings is not None else GateServerSettings()
    server = HeadlandServer(s, Reservations(s.heartbeat_timeout_s), log=log)
    try:
        listener = await asyncio.start_server(server._accept, host, port, limit=MAX_LINE)
    except OSError as exc:
        raise GateServerError(f"the headland gate cannot listen on {host}:{port}: "
                              f"{exc.strerror or exc}") from None
    bound = listener.sockets[0].getsockname()
    server.address = (str(bound[0]), int(bound[1]))
    server._t0 = server._now()
    try:
        async with task_group() as tg:  # the body's own exception comes back as itself
            server._tg = tg
            try:
                yield server
            finally:
                listener.close()
                for conn in list(server._connections.values()):
                    server._drop(conn, "the server stopped")
                for task in list(server._tasks):
                    task.cancel()
    finally:
        listener.close()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(s.write_timeout_s):
                await listener.wait_closed()


__all__ = ["GateEvent", "GateServerError", "GateServerSettings", "HeadlandServer",
           "serve_headlands"]
