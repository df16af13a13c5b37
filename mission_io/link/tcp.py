"""TCP under a link: a client connection (reconnected when lost) or a server for a bounded
number of clients, each connection with its own parser."""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, cast

from mission_io.link.port import MAX_WRITE_BUFFER_BYTES, Address, Port, sockname

if TYPE_CHECKING:
    from mission_io.link.link import Link


class _StreamProtocol(asyncio.Protocol):
    """One TCP connection; its own parser (bytes of two clients must not interleave)."""

    def __init__(self, port: TcpPort) -> None:
        self._port = port
        self.parser = port.link._make_parser()
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)
        self._port.connected(self)

    def data_received(self, data: bytes) -> None:
        self._port.link._feed(self.parser, data, datagram=False)

    def connection_lost(self, exc: Exception | None) -> None:
        self._port.disconnected(self)


class TcpPort(Port):
    """tcp (one client connection, reconnected by a task) or tcpin (a server, several clients)."""

    def __init__(self, link: Link, listening: bool) -> None:
        self.link = link
        self.listening = listening
        self.server: asyncio.Server | None = None
        self.streams: list[_StreamProtocol] = []
        self.lost = asyncio.Event()

    async def serve(self, host: str, port: int) -> None:
        """tcpin: listen on host:port."""
        loop = asyncio.get_running_loop()
        self.server = await loop.create_server(lambda: _StreamProtocol(self), host, port)

    async def connect(self, host: str, port: int) -> None:
        """tcp: one connection attempt (the caller puts a deadline on it)."""
        loop = asyncio.get_running_loop()
        await loop.create_connection(lambda: _StreamProtocol(self), host, port)

    async def reconnect_forever(self, host: str, port: int) -> None:
        """tcp: whenever the connection is lost, connect again every `reconnect_interval_s`
        (each attempt under `connect_timeout_s`); sends are dropped meanwhile."""
        settings = self.link.settings
        while True:
            await self.lost.wait()
            self.lost.clear()  # before connecting: a connection that dies at once sets it again
            await asyncio.sleep(settings.reconnect_interval_s)
            try:
                async with asyncio.timeout(settings.connect_timeout_s):
                    await self.connect(host, port)
            except OSError:  # includes TimeoutError: try again after the interval
                self.link._stats.transport_errors += 1
                self.lost.set()

    def connected(self, stream: _StreamProtocol) -> None:
        assert stream.transport is not None
        if len(self.streams) >= self.link.settings.max_remotes or self.link.closed:
            stream.transport.close()  # refuse: bounded number of clients
            return
        self.streams = [*self.streams, stream]
        self.link._on_new_remote()

    def disconnected(self, stream: _StreamProtocol) -> None:
        if stream in self.streams:
            self.streams = [s for s in self.streams if s is not stream]
        if not self.listening and not self.streams:
            self.lost.set()

    def write(self, data: bytes) -> int:
        written = 0
        for stream in self.streams:
            transport = stream.transport
            if transport is None or transport.is_closing():
                continue
            if transport.get_write_buffer_size() > MAX_WRITE_BUFFER_BYTES:
                continue
            transport.write(data)
            written += len(data)
        return written

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
        for stream in self.streams:
            if stream.transport is not None:
                stream.transport.close()

    @property
    def local_address(self) -> Address | None:
        if self.server is not None:
            return (str(self.server.sockets[0].getsockname()[0]),
                    int(self.server.sockets[0].getsockname()[1]))
        return sockname(self.streams[0].transport) if self.streams else None

    @property
    def remote_addresses(self) -> tuple[Address, ...]:
        out = []
        for stream in self.streams:
            peer = stream.transport.get_extra_info("peername") if stream.transport else None
            if peer:
                out.append((str(peer[0]), int(peer[1])))
        return tuple(out)
