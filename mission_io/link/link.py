"""The `Link`: one MAVLink endpoint over one transport, and `open_link`, which owns it."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from collections.abc import AsyncIterator, Callable, Iterable, Mapping
from types import MappingProxyType
from typing import IO, Any

from mission_io.errors import LinkError, LinkTimeoutError
from mission_io.link.codec import (
    INVALID_SIGNATURE,
    MESSAGE_NAMES,
    MAVLinkMessage,
    new_parser,
    reset_parser,
)
from mission_io.link.frames import decode_datagram, encode
from mission_io.link.port import Address, Port
from mission_io.link.serial import SerialPort, open_tty
from mission_io.link.settings import Heartbeat, LinkSettings
from mission_io.link.signing import enable_signing, signing_now
from mission_io.link.status import LinkStats, PeerInfo
from mission_io.link.subscription import OverflowPolicy, Subscription
from mission_io.link.tcp import TcpPort
from mission_io.link.tlog import open_tlog, tlog_stamp
from mission_io.link.udp import UdpPort
from mission_io.link.urls import Endpoint, parse_url
from mission_io.taskgroup import task_group

_BATCH_BYTES = 1400  # send_many: datagrams below a typical path MTU (1500 less IP/UDP headers)


class _Wire:
    """The `file` of `link.mav`: `mav.send()` (and every `mav.xxx_send()`) writes through it."""

    def __init__(self, link: Link) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._write(buf)


class Link:
    """A MAVLink endpoint; get one from `open_link` (which owns its tasks and transports).

    Build messages with `link.mav` (``link.mav.mission_count_encode(...)``) and send them with
    `link.send`. ``link.mav.<name>_send(...)`` also writes through the link (the MAVLink
    object's file is the link), but skips `send`'s closed check. Single event loop only; not
    thread-safe.
    """

    def __init__(self, endpoint: Endpoint, settings: LinkSettings) -> None:
        self.endpoint = endpoint
        self.settings = settings
        self.system_id = settings.system_id
        self.component_id = settings.component_id
        self.mav: Any = new_parser(settings.system_id, settings.component_id, _Wire(self))
        self._stats = LinkStats()
        self._peers: dict[tuple[int, int], PeerInfo] = {}
        self._heartbeat = settings.heartbeat
        self._subs_by_type: dict[str, list[Subscription]] = {}
        self._subs_all: list[Subscription] = []
        self._targeting: dict[str, tuple[bool, bool]] = {}
        self._promiscuous = settings.promiscuous
        self._port: Port | None = None
        self._tlog: IO[bytes] | None = None
        self._tlog_clock_us = settings.tlog_clock_us
        self._closed = False
        self._batch: list[bytes] | None = None  # collecting for send_many
        self._signing = settings.signing_key is not None
        self._on_signing_reject = settings.on_signing_reject
        if settings.signing_key is not None:
            enable_signing(self.mav, settings.signing_key, settings.signing_link_id,
                           settings.allow_unsigned, settings.allow_unsigned_types)

    # ------------------------------------------------------------------ read-only views

    @property
    def stats(self) -> LinkStats:
        return self._stats

    @property
    def peers(self) -> Mapping[tuple[int, int], PeerInfo]:
        """Every (system_id, component_id) heard, ourselves included if echoed back."""
        return MappingProxyType(self._peers)

    @property
    def heartbeat(self) -> Heartbeat:
        """What our next HEARTBEAT will say."""
        return self._heartbeat

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def local_address(self) -> Address | None:
        """The bound (host, port) — read the port back after binding port 0. None for serial."""
        return self._port.local_address if self._port is not None else None

    @property
    def remote_addresses(self) -> tuple[Address, ...]:
        """udpin: remotes we reply to; udpout/tcp: the peer; tcpin: connected clients."""
        return self._port.remote_addresses if self._port is not None else ()

    # ------------------------------------------------------------------ sending

    def send(self, msg: MAVLinkMessage) -> None:
        """Encode `msg` once (MAVLink 2, signed if a key is set) and write it to every
        destination; never blocks. Also recorded in the tlog. Raises `LinkError` once closed."""
        if self._closed:
            raise LinkError(f"link {self.endpoint} is closed")
        if self._signing:
            signing = self.mav.signing
            signing.timestamp = max(signing.timestamp, signing_now())
            self.mav.send(msg)  # packs and signs once, then calls _Wire.write(buf) once
            return
        buf = encode(msg, self.mav)
        if buf is None:
            self.mav.send(msg)  # a message type `frames` leaves to pymavlink
        elif self._tlog is None and self._batch is None and self._port is not None:
            stats = self._stats  # _write's common case, inline: one call less per message
            stats.messages_out += 1
            written = self._port.write(buf)
            if written:
                stats.bytes_out += written
            else:
                stats.send_drops += 1
        else:
            self._write(buf)

    def send_many(self, msgs: Iterable[MAVLinkMessage]) -> None:
        """Send several messages as few writes: on UDP, packed back to back into datagrams of
        at most `_BATCH_BYTES` (MAVLink allows several frames per datagram; pymavlink, MAVSDK,
        MAVProxy and ArduPilot all parse them). One syscall instead of one per message, which
        is what a simulator publishing several streams per step spends most of its time on."""
        if isinstance(msgs, list) and len(msgs) == 1:  # a protocol's one reply: nothing to batch
            self.send(msgs[0])
            return
        batch: list[bytes] = []
        self._batch = batch
        try:
            for msg in msgs:
                self.send(msg)
        finally:
            self._batch = None
        chunk: list[bytes] = []
        size = 0
        for buf in batch:
            if chunk and size + len(buf) > _BATCH_BYTES:
                self._port_write(b"".join(chunk))
                chunk, size = [], 0
            chunk.append(buf)
            size += len(buf)
        if chunk:
            self._port_write(b"".join(chunk))

    def _write(self, buf: bytes) -> None:
        stats = self._stats
        stats.messages_out += 1
        if self._tlog is not None:
            self._tlog.write(tlog_stamp(None if self._tlog_clock_us is None
                                        else self._tlog_clock_us()))
            self._tlog.write(buf)
        if self._batch is not None:
            self._batch.append(buf)
            return
        written = self._port.write(buf) if self._port is not None else 0  # _port_write, inline
        if written:
            stats.bytes_out += written
        else:
            stats.send_drops += 1

    def _port_write(self, buf: bytes) -> None:
        stats = self._stats
        written = self._port.write(buf) if self._port is not None else 0
        if written:
            stats.bytes_out += written
        else:
            stats.send_drops += 1

    def set_heartbeat(
        self,
        *,
        mav_type: int | None = None,
        autopilot: int | None = None,
        base_mode: int | None = None,
        custom_mode: int | None = None,
        system_status: int | None = None,
        send_now: bool = False,
    ) -> Heartbeat:
        """Change what our HEARTBEAT says from now on (e.g. an autopilot's mode and armed
        flag); `send_now` also sends one at once. Returns the new content."""
        changes = {
            name: value
            for name, value in (
                ("mav_type", mav_type),
                ("autopilot", autopilot),
                ("base_mode", base_mode),
                ("custom_mode", custom_mode),
                ("system_status", system_status),
            )
            if value is not None
        }
        self._heartbeat = dataclasses.replace(self._heartbeat, **changes)
        if send_now and not self._closed:
            self._send_heartbeat()
        return self._heartbeat

    def _send_heartbeat(self) -> None:
        hb = self._heartbeat
        self.send(
            self.mav.heartbeat_encode(
                hb.mav_type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status,
                hb.mavlink_version,
            )
        )

    def _on_new_remote(self) -> None:
        # A new udpin remote or TCP client learns of us at once instead of at the next tick.
        if self.settings.heartbeat_rate_hz > 0 and not self._closed:
            self._send_heartbeat()

    # ------------------------------------------------------------------ receiving

    def _make_parser(self) -> Any:
        parser = new_parser(self.system_id, self.component_id, None)
        parser.signing = self.mav.signing  # one key, one replay window, for every connection
        return parser

    def _feed(self, parser: Any, data: bytes, *, datagram: bool) -> None:
        """Parse `data` (what one read returned) and deliver its messages."""
        msgs = self._parse(parser, data, datagram=datagram)
        if msgs:
            self._deliver(msgs)

    def _parse_datagram(self, data: bytes) -> list[MAVLinkMessage]:
        """`_parse` of one datagram on `mav`'s parser, with its common case first: nothing
        but whole unsigned frames that `frames` reads."""
        self._stats.bytes_in += len(data)
        if not self._signing:
            msgs, end = decode_datagram(data)
            if end == len(data):
                return msgs
        return self._parse(self.mav, data, datagram=True, counted=True)

    def _parse(self, parser: Any, data: bytes, *, datagram: bool,
               counted: bool = False) -> list[MAVLinkMessage]:
        """The messages in `data`, BAD_DATA for what is not one (see `_deliver`). Whole
        unsigned frames at the start go through `frames`, the rest through pymavlink."""
        stats = self._stats
        if not counted:
            stats.bytes_in += len(data)
        msgs: list[MAVLinkMessage] = []
        # (a datagram's parser is always empty: a partial frame is dropped at its end)
        if not self._signing and (datagram or parser.buf_len() == 0):
            msgs, end = decode_datagram(data)
            if end == len(data):
                return msgs
            data = data[end:]
        try:
            parsed = parser.parse_buffer(data)
        except Exception:  # robust_parsing should make this unreachable; never kill the loop
            stats.parse_errors += 1
            reset_parser(parser)
            return msgs
        if datagram and parser.buf_len() > 0:
            # A datagram ending in a partial frame: the rest will never come; do not let it
            # swallow the start of the next datagram (possibly from another remote).
            stats.parse_errors += 1
            reset_parser(parser)
        if parsed:
            msgs.extend(parsed)
        return msgs

    def _deliver(self, msgs: list[MAVLinkMessage]) -> None:
        """Count, note the sender of, filter and hand out each message of one read.

        On the path of every message, so written for few calls: pymavlink's `_type` and
        `_header` attributes are what `get_type()` and `get_header()` return."""
        now = time.monotonic()
        stats = self._stats
        peers = self._peers
        for msg in msgs:
            msg_type: str = msg._type
            if msg_type == "BAD_DATA":
                if msg.reason == INVALID_SIGNATURE:
                    stats.signing_rejects += 1
                    if self._on_signing_reject is not None:
                        self._on_signing_reject(bytes(msg.data))
                else:
                    stats.parse_errors += 1
                continue
            stats.messages_in += 1
            if self._tlog is not None:
                self._tlog.write(tlog_stamp(None if self._tlog_clock_us is None
                                            else self._tlog_clock_us()))
                self._tlog.write(msg.get_msgbuf())
            header = msg._header
            src_system: int = header.srcSystem
            src_component: int = header.srcComponent
            peer = peers.get((src_system, src_component))
            if peer is None:
                peer = peers[(src_system, src_component)] = PeerInfo(
                    src_system, src_component, now, now)
            peer.last_heard_s = now
            peer.messages += 1
            if msg_type == "HEARTBEAT":
                peer.last_heartbeat_s = now
                peer.heartbeat = Heartbeat(
                    msg.type, msg.autopilot, msg.base_mode, msg.custom_mode, msg.system_status,
                    msg.mavlink_version,
                )
            if not self._promiscuous:
                targeting = self._targeting.get(msg_type)
                if targeting is None:
                    names = getattr(type(msg), "fieldnames", ())
                    targeting = ("target_system" in names, "target_component" in names)
                    self._targeting[msg_type] = targeting
                if targeting[0]:
                    target = msg.target_system
                    if target != 0 and target != self.system_id:
                        stats.filtered += 1
                        continue
                    if targeting[1]:
                        target = msg.target_component
                        if target != 0 and target != self.component_id:
                            stats.filtered += 1
                            continue
            subs = self._subs_by_type.get(msg_type)
            if subs:
                for sub in subs:
                    sub._offer(msg, src_system, src_component)
            for sub in self._subs_all:
                sub._offer(msg, src_system, src_component)

    def listen(
        self,
        types: Iterable[str] | None,
        callback: Callable[[MAVLinkMessage], None],
        *,
        source: tuple[int, int] | None = None,
    ) -> Subscription:
        """Like `subscribe`, but each matching message goes straight to `callback`, called in
        the transport's receive callback: no queue and no task wake-up per message. For
        sans-I/O state machines whose handling is short and never blocks (the mission
        protocol drivers). Enter it with ``with``: if `callback` raises, the subscription
        closes and the task that entered it gets the exception at the await it is blocked in,
        raised from the ``with`` as itself (see `Subscription`; `guard` for timers)."""
        return self.subscribe(types, source=source, _callback=callback)

    def subscribe(
        self,
        types: Iterable[str] | None = None,
        *,
        source: tuple[int, int] | None = None,
        maxsize: int | None = None,
        policy: OverflowPolicy = "drop_oldest",
        _callback: Callable[[MAVLinkMessage], None] | None = None,
    ) -> Subscription:
        """A bounded queue of received messages whose type is in `types` (None = all) and whose
        (src_system, src_component) matches `source` (None = any; 0 in either place is a
        wildcard, so ``(1, 0)`` is every component of system 1). `maxsize` defaults to
        `settings.queue_size`. When full, ``"drop_oldest"`` (telemetry: keep the latest)
        discards the oldest queued message, ``"drop_newest"`` the arriving one. Only messages
        addressed to us (target 0 or our ids) arrive unless the link is promiscuous."""
        if isinstance(types, str):
            types = (types,)
        type_set = None if types is None else frozenset(types)
        if type_set is not None:
            unknown = sorted(t for t in type_set
                             if t not in MESSAGE_NAMES and not t.startswith("UNKNOWN_"))
            if unknown:
                raise ValueError(f"unknown MAVLink message types {unknown}")
        size = self.settings.queue_size if maxsize is None else maxsize
        if size < 1:
            raise ValueError(f"maxsize must be >= 1, got {size}")
        if policy not in ("drop_oldest", "drop_newest"):
            raise ValueError(f"policy must be 'drop_oldest' or 'drop_newest', got {policy!r}")
        sub = Subscription(self, type_set, source, size, policy, _callback)
        if self._closed:
            sub._close()
            return sub
        # Copy-on-write lists: dispatch may be iterating the old one.
        if type_set is None:
            self._subs_all = [*self._subs_all, sub]
        else:
            for name in type_set:
                self._subs_by_type[name] = [*self._subs_by_type.get(name, ()), sub]
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        if sub.types is None:
            self._subs_all = [s for s in self._subs_all if s is not sub]
        else:
            for name in sub.types:
                remaining = [s for s in self._subs_by_type.get(name, ()) if s is not sub]
                if remaining:
                    self._subs_by_type[name] = remaining
                else:
                    self._subs_by_type.pop(name, None)
        sub._close()

    async def wait_message(
        self,
        types: Iterable[str] | None,
        *,
        source: tuple[int, int] | None = None,
        timeout_s: float,
        condition: Callable[[MAVLinkMessage], bool] | None = None,
    ) -> MAVLinkMessage:
        """The next received message of `types` from `source` for which `condition` holds;
        `LinkTimeoutError` after `timeout_s`."""
        with self.subscribe(types, source=source) as sub:
            try:
                async with asyncio.timeout(timeout_s):
                    while True:
                        msg = await sub.get()
                        if condition is None or condition(msg):
                            return msg
            except TimeoutError:
                raise LinkTimeoutError(
                    f"no {', '.join(sorted(sub.types)) if sub.types else 'message'} from "
                    f"{_source_text(source)} within {timeout_s} s on {self.endpoint}"
                ) from None

    async def wait_heartbeat(
        self,
        source: tuple[int, int] | None = None,
        *,
        timeout_s: float,
        max_age_s: float = 3.0,
    ) -> tuple[int, int]:
        """Wait for a HEARTBEAT from `source` (0 = wildcard) or, if None, from any peer but
        ourselves; returns its (system_id, component_id). A heartbeat already heard within
        `max_age_s` counts (the most recent such peer is returned at once; the default 3 s is
        MAVSDK's link-lost time), so one that arrived while the link was opening is not missed;
        0 waits for a new one, as pymavlink's `wait_heartbeat`. Raises `LinkTimeoutError`
        (a TimeoutError) after `timeout_s`.
        """
        me = (self.system_id, self.component_id)

        def matches(key: tuple[int, int]) -> bool:
            if source is None:
                return key != me
            return source[0] in (0, key[0]) and source[1] in (0, key[1])

        if max_age_s > 0:
            now = time.monotonic()
            recent = [
                (peer.last_heartbeat_s, key)
                for key, peer in self._peers.items()
                if peer.last_heartbeat_s is not None
                and now - peer.last_heartbeat_s <= max_age_s
                and matches(key)
            ]
            if recent:
                return max(recent)[1]
        msg = await self.wait_message(
            ["HEARTBEAT"],
            source=source,
            timeout_s=timeout_s,
            condition=lambda m: matches((m.get_srcSystem(), m.get_srcComponent())),
        )
        return (msg.get_srcSystem(), msg.get_srcComponent())

    # ------------------------------------------------------------------ lifecycle (open_link)

    async def _open(self) -> None:
        endpoint = self.endpoint
        try:
            if endpoint.kind in ("udpin", "udpout"):
                udp = self._port = UdpPort(self, listening=endpoint.kind == "udpin")
                await udp.open((endpoint.host, endpoint.port))
            elif endpoint.kind == "tcpin":
                tcp = self._port = TcpPort(self, listening=True)
                await tcp.serve(endpoint.host, endpoint.port)
            elif endpoint.kind == "tcp":
                # the port first: connecting makes it send our HEARTBEAT through the link
                tcp = self._port = TcpPort(self, listening=False)
                async with asyncio.timeout(self.settings.connect_timeout_s):
                    await tcp.connect(endpoint.host, endpoint.port)
            else:
                self._port = SerialPort(self, open_tty(endpoint.device, endpoint.baud))
        except TimeoutError:
            raise LinkError(
                f"cannot open {endpoint}: no connection within "
                f"{self.settings.connect_timeout_s} s"
            ) from None
        except OSError as exc:
            raise LinkError(f"cannot open {endpoint}: {exc.strerror or exc}") from exc
        if self.settings.tlog_path is not None:
            try:
                self._tlog = open_tlog(self.settings.tlog_path)
            except OSError as exc:
                raise LinkError(
                    f"cannot open tlog {self.settings.tlog_path}: {exc.strerror or exc}"
                ) from exc

    def _start_tasks(self, group: asyncio.TaskGroup) -> list[asyncio.Task[None]]:
        tasks = []
        if self.settings.heartbeat_rate_hz > 0:
            tasks.append(group.create_task(self._heartbeat_loop(), name="link-heartbeat"))
        if self._tlog is not None:
            tasks.append(group.create_task(self._tlog_flush_loop(), name="link-tlog-flush"))
        if isinstance(self._port, TcpPort) and not self._port.listening:
            reconnect = self._port.reconnect_forever(self.endpoint.host, self.endpoint.port)
            tasks.append(group.create_task(reconnect, name="link-tcp"))
        return tasks

    async def _heartbeat_loop(self) -> None:
        loop = asyncio.get_running_loop()
        period_s = 1.0 / self.settings.heartbeat_rate_hz
        next_s = loop.time()
        while True:
            self._send_heartbeat()
            next_s += period_s
            delay_s = next_s - loop.time()
            if delay_s < 0:  # fell behind (e.g. a blocked loop): skip, do not burst
                next_s = loop.time()
                delay_s = 0.0
            await asyncio.sleep(delay_s)

    async def _tlog_flush_loop(self) -> None:
        # So a crash or a kill leaves at most ~1 s unrecorded.
        while True:
            await asyncio.sleep(1.0)
            if self._tlog is not None:
                self._tlog.flush()

    def _close(self) -> None:
        self._closed = True
        for sub in [*self._subs_all, *(s for subs in self._subs_by_type.values() for s in subs)]:
            sub._close()
        self._subs_all = []
        self._subs_by_type = {}
        try:
            if self._port is not None:
                self._port.close()
        finally:
            if self._tlog is not None:
                tlog, self._tlog = self._tlog, None
                tlog.close()  # flushes


def _source_text(source: tuple[int, int] | None) -> str:
    return "any peer" if source is None else f"{source[0]}:{source[1]}"


@contextlib.asynccontextmanager
async def open_link(
    url: str | Endpoint, settings: LinkSettings | None = None
) -> AsyncIterator[Link]:
    """Open a MAVLink endpoint for the body of an ``async with``; yields the `Link`.

    The link's tasks (heartbeat, tlog flush, TCP reconnect) live in a TaskGroup owned here;
    on exit — normal, error or cancellation — they are cancelled, subscriptions are closed
    (waiting getters get `LinkError`), transports are closed and the tlog is flushed and closed.
    An exception from the body propagates as itself (not wrapped in an ExceptionGroup).

    - udpin: listen on HOST:PORT; send to every remote address heard from (up to
      `settings.max_remotes`, newest kept) in a datagram that held at least one MAVLink frame
      the link accepts (whole, right CRC, signed with our key when it has one, or let through
      unsigned): noise, or a spoofed source, teaches it nothing. Before anyone is heard,
      sends are counted in `stats.send_drops`, not raised.
    - udpout: send to HOST:PORT from an ephemeral port; receive replies on it.
    - tcp: connect (deadline `connect_timeout_s`, else `LinkError`); reconnect if lost, sends
      are dropped while disconnected. tcpin: a server for up to `max_remotes` clients; a send
      goes to every client (no routing between clients). A TCP client is a peer from the
      moment it connects, before it sends anything, as ArduPilot and PX4 serve TCP (a
      listening pymavlink script must hear the vehicle): the handshake already proves the
      address, which a UDP datagram does not.
    - serial: the tty opened raw, 8N1, at the baud rate; no reconnection if it goes away.
    Opening failures raise `LinkError`.
    """
    endpoint = url if isinstance(url, Endpoint) else parse_url(url)
    link = Link(endpoint, settings if settings is not None else LinkSettings())
    try:
        await link._open()
        async with task_group() as group:  # callers get their own exception back
            tasks = link._start_tasks(group)
            try:
                yield link
            finally:
                for task in tasks:
                    task.cancel()
    finally:
        link._close()

