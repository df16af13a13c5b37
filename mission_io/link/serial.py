"""A serial port under a link: the tty opened raw with termios (no pyserial), driven by
`loop.add_reader` and `loop.add_writer`."""

from __future__ import annotations

import asyncio
import contextlib
import os
import termios
from typing import TYPE_CHECKING

from mission_io.errors import LinkError
from mission_io.link.port import MAX_WRITE_BUFFER_BYTES, Port

if TYPE_CHECKING:
    from mission_io.link.link import Link


def open_tty(device: str, baud: int) -> int:
    """Open a tty non-blocking and make it raw 8N1 at `baud` (no pyserial: termios directly)."""
    speed = getattr(termios, f"B{baud}", None)
    if speed is None:
        raise LinkError(f"cannot open {device},{baud}: unsupported baud rate {baud}")
    fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(fd)
        # cfmakeraw (tty.cfmakeraw needs Python 3.12), plus 8N1, no flow control, ignore modem.
        iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP
                   | termios.INLCR | termios.IGNCR | termios.ICRNL | termios.IXON
                   | termios.IXOFF | termios.IXANY)
        oflag &= ~termios.OPOST
        lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG
                   | termios.IEXTEN)
        cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB
                   | getattr(termios, "CRTSCTS", 0))
        cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
        cc[termios.VMIN] = 0
        cc[termios.VTIME] = 0
        termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
    except BaseException:
        os.close(fd)
        raise
    return fd


class SerialPort(Port):
    """A raw tty driven by `loop.add_reader`; writes go straight out, the rest waits in a
    bounded buffer drained by `loop.add_writer`."""

    def __init__(self, link: Link, fd: int) -> None:
        self.link = link
        self.fd = fd
        self._loop = asyncio.get_running_loop()
        self._pending = bytearray()
        self._alive = True
        self._loop.add_reader(fd, self._on_readable)

    def _on_readable(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: device unplugged, pty master closed
            self._fail()
            return
        if not data:
            self._fail()
            return
        self.link._feed(self.link.mav, data, datagram=False)

    def _fail(self) -> None:
        if self._alive:
            self.link._stats.transport_errors += 1
            self._stop_io()

    def _stop_io(self) -> None:
        if self._alive:
            self._alive = False
            self._loop.remove_reader(self.fd)
            self._loop.remove_writer(self.fd)

    def write(self, data: bytes) -> int:
        if not self._alive:
            return 0
        if self._pending:
            if len(self._pending) + len(data) > MAX_WRITE_BUFFER_BYTES:
                return 0
            self._pending += data
            return len(data)
        try:
            sent = os.write(self.fd, data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._fail()
            return 0
        if sent < len(data):
            self._pending += data[sent:]
            self._loop.add_writer(self.fd, self._on_writable)
        return len(data)

    def _on_writable(self) -> None:
        try:
            sent = os.write(self.fd, self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._fail()
            return
        del self._pending[:sent]
        if not self._pending:
            self._loop.remove_writer(self.fd)

    def close(self) -> None:
        self._stop_io()
        with contextlib.suppress(OSError):
            os.close(self.fd)
