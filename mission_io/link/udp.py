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


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, port: UdpPort) -> None:
        self._port = port

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._port.received(data, addr)

    def error_received(self, exc: Exception) -> None:
        # e.g. ICMP port unreachable while the peer is not up yet: not fatal for UDP.
        self._port.link._stats.transport_errors += 1


class UdpPort(Port):
    """udpin: listen, reply to every remote heard (bounded, newest kept) in a datagram that
    held at least one MAVLink frame we accept (whole, CRC right, signed if we require it).
    udpout: one remote, fixed."""

    def __init__(self, link: Link, listening: bool) -> None:
        self.link = link
        self.listening = listening
        self.transport: asyncio.DatagramTransport | None = None
        self._remotes: collections.OrderedDict[Address, None] = collections.OrderedDict()

    async def open(self, address: Address) -> None:
        """Bind `address` (udpin) or connect to it (udpout: only the remote's replies arrive)."""
        loop = asyncio.get_running_loop()
        if self.listening:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self), local_addr=address
            )
        else:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self), remote_addr=address
            )
        self.transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RECEIVE_BUFFER_BYTES)

    def received(self, data: bytes, addr: Any) -> None:
        link = self.link
        msgs = link._parse(link.mav, data, datagram=True)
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

    def write(self, data: bytes) -> int:
        transport = self.transport
        if transport is None or transport.is_closing():
            return 0
        # asyncio buffers unsent datagrams without bound: cap it (not in typeshed for UDP).
        if transport.get_write_buffer_size() > MAX_WRITE_BUFFER_BYTES:  # type: ignore[attr-defined]
            return 0
        if not self.listening:
            transport.sendto(data)
            return len(data)
        for remote in self._remotes:
            transport.sendto(data, remote)
        return len(data) * len(self._remotes)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    @property
    def local_address(self) -> Address | None:
        return sockname(self.transport)

    @property
    def remote_addresses(self) -> tuple[Address, ...]:
        if self.listening:
            return tuple(self._remotes)
        peer = self.transport.get_extra_info("peername") if self.transport else None
        return ((str(peer[0]), int(peer[1])),) if peer else ()
