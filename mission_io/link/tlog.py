"""`.tlog` recording: each message's bytes after a big-endian uint64 of microseconds since the
Unix epoch, the format Mission Planner, MAVExplorer and `mavutil` read."""

from __future__ import annotations

import struct
import time
from typing import IO

_TLOG_STAMP = struct.Struct(">Q")


def open_tlog(path: str) -> IO[bytes]:
    # A sync helper: the open itself is brief; writes go to a 64 KiB buffer, flushed each second.
    return open(path, "wb", buffering=1 << 16)  # closed by Link._close


def tlog_stamp() -> bytes:
    """The record header for a message recorded now."""
    return _TLOG_STAMP.pack(int(time.time() * 1e6))
