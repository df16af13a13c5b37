"""Reading a `.tlog` back: records of a big-endian uint64 (UNIX microseconds) followed by one
MAVLink 1 or 2 frame (the format `tlog.py` writes, and Mission Planner, MAVProxy and QGC).

Frames are cut by their own length field and decoded with pymavlink's generated codec
(`ardupilotmega`, a superset of common.xml), as the link decodes them; `mavutil`'s log reader is
not used, because it switches the process's MAVLink version through ``os.environ``. A record
that does not decode (a bad CRC, a message id the dialect lacks, a torn tail) is skipped and
counted; after a byte that starts no frame the reader looks for the next record, one byte on.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["TlogRecord", "TlogStats", "read_tlog"]

_STAMP = struct.Struct(">Q")
_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED


@dataclass(frozen=True, slots=True)
class TlogRecord:
    unix_usec: int
    message: mavlink.MAVLink_message


@dataclass
class TlogStats:
    """What a read met: records decoded, frames that did not decode, bytes skipped."""

    decoded: int = 0
    undecoded: int = 0
    skipped_bytes: int = 0


def _frame_length(data: bytes, at: int) -> int | None:
    """The length of the frame starting at `at`, or None if no frame starts there."""
    if at + 2 > len(data):
        return None
    magic, payload = data[at], data[at + 1]
    if magic == _V2:
        if at + 3 > len(data):
            return None
        return 12 + payload + (13 if data[at + 2] & _SIGNED else 0)
    if magic == _V1:
        return 8 + payload
    return None


def read_tlog(path: str | Path, stats: TlogStats | None = None) -> Iterator[TlogRecord]:
    """The decoded records of the file at `path`, in order (module docstring). OSError if the
    file cannot be read."""
    data = Path(path).read_bytes()
    counts = stats if stats is not None else TlogStats()
    codec = mavlink.MAVLink(None)
    codec.robust_parsing = True
    at = 0
    end = len(data)
    while at + _STAMP.size < end:
        length = _frame_length(data, at + _STAMP.size)
        start = at + _STAMP.size
        if length is None or start + length > end:
            at += 1
            counts.skipped_bytes += 1
            continue
        try:
            message = codec.decode(bytearray(data[start:start + length]))
        except (mavlink.MAVError, struct.error, IndexError, KeyError):
            counts.undecoded += 1
            at += 1
            counts.skipped_bytes += 1
            continue
        counts.decoded += 1
        yield TlogRecord(_STAMP.unpack_from(data, at)[0], message)
        at = start + length
