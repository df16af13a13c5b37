"""UDP under a link: udpin listens and replies to every remote heard; udpout talks to one."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import socket
from typing import TYPE_CHECKING, Any

from mission_io.link.port import MAX_WRITE_BUFFER_BYTES, Address, Port, sockname

if TYPE_CHECKING:
    from mission_io.link.link import Link

# asyncio's datagram transport reads one datagram per loop iteration, so a burst waits in the
# kernel: ask for a roomier receive buffer (the kernel caps it at net.core.rmem_max).
_UDP_RECEIVE_BUFFER_BYTES = 1 << 20


def _holds_a_frame(msgs: list[Any]) -> bool:
    return any(msg.get_type() != "BAD_DATA" for msg in msgs)


class UdpPort(Port, asyncio.DatagramProtocol):
    """udpin: listen, reply to every remote heard (bounded, newest kept) in a datagram that
    held at least one MAVLink frame we accept (whole, CRC right, signed if we require it).
    udpout: one remote, fixed.

    Also the transport's protocol (one object less between a datagram and its messages). A
    write goes straight to the socket (a duplicate of the transport's: asyncio hands out only a
    wrapper without `send`) while the transport has nothing queued; a socket that would block
    hands the datagram, and every one after it until the queue is empty again, to the
    transport, which queues it (bounded below) and keeps the order."""

    def __init__(self, link: Link, listening: bool) -> None:
        self.link = link
        self.listening = listening
        self.transport: asyncio.DatagramTransport | None = None
        self._remotes: collections.OrderedDict[Address, None] = collections.OrderedDict()
        self._sock: socket.socket | None = None
        self._direct = False  # writes go to `_sock`: open, and nothing queued in the transport

    async def open(self, address: Address) -> None:
        """Bind `address` (udpin) or connect to it (udpout: only the remote's replies arrive)."""
        loop = asyncio.get_running_loop()
        if self.listening:
            transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=address)
        else:
            transport, _ = await loop.create_datagram_endpoint(lambda: self, remote_addr=address)
        self.transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RECEIVE_BUFFER_BYTES)
            try:
                self._sock = sock.dup()
            except OSError:  # out of descriptors: every write goes through the transport
                self._sock = None
            else:
                self._sock.setblocking(False)
                self._direct = True

    # -- asyncio.DatagramProtocol

    def datagram_received(self, data: bytes, addr: Any) -> None:
        link = self.link
        msgs = link._parse_datagram(data)
        if not msgs:
            return
        if self.listening and _holds_a_frame(msgs):
            # Only a datagram with a frame we accept teaches us a remote: noise, or a frame
            # that fails its CRC or signature, from an address does not make us send to it.
            remote: Address = (addr[0], addr[1])
            remotes = self._remotes
            if remote in remotes:
                remotes.move_to_end(remote)
            else:
                remotes[remote] = None
                if len(remotes) > link.settings.max_remotes:
                    remotes.popitem(last=False)
                link._on_new_remote()
        link._deliver(msgs)

    def error_received(self, exc: Exception) -> None:
        # e.g. ICMP port unreachable while the peer is not up yet: not fatal for UDP.
        self.link._stats.transport_errors += 1

    def connection_lost(self, exc: Exception | None) -> None:
        self._direct = False

    # -- Port

    def write(self, data: bytes) -> int:
        if not self.listening:
            return len(data) if self._send_to(data, None) else 0
        remotes = tuple(self._remotes)
        sent = [self._send_to(data, remote) for remote in remotes]
        return len(data) * len(remotes) if all(sent) else 0

    def _send_to(self, data: bytes, remote: Address | None) -> bool:
        """One datagram to `remote` (None: udpout's own): to the socket, or to the transport's
        queue; False if dropped (closed, or the queue is full)."""
        transport = self.transport
        if not self._direct:
            if transport is None or transport.is_closing():
                return False
            # asyncio buffers unsent datagrams without bound: cap it (not in typeshed for UDP)
            buffered = transport.get_write_buffer_size()  # type: ignore[attr-defined]
            if buffered > MAX_WRITE_BUFFER_BYTES:
                return False
            if buffered or self._sock is None:
                transport.sendto(data, remote)
                return True
            self._direct = True  # the queue has drained: straight to the socket again
        sock = self._sock
        assert sock is not None and transport is not None
        try:
            if remote is None:
                sock.send(data)
            else:
                sock.sendto(data, remote)
        except (BlockingIOError, InterruptedError):
            self._direct = False
            transport.sendto(data, remote)  # queued; asyncio sends it when the socket drains
        except OSError as exc:  # what the transport would do with it: tell the protocol
            self.error_received(exc)
        return True

    def close(self) -> None:
        self._direct = False
        if self.transport is not None:
            self.transport.close()
        if self._sock is not None:
            self._sock.close()

    @property
    def local_address(self) -> Address | None:
        return sockname(self.transport)

    @property
    def remote_addresses(self) -> tuple[Address, ...]:
        if self.listening:
            return tuple(self._remotes)
        peer = self.transport.get_extra_info("peername") if self.transport else None
        return ((str(peer[0]), int(peer[1])),) if peer else ()
