"""The clock group's datagrams: one little-endian header, then an optional UTF-8 text.

    magic  4s   b"SCG1"
    kind   B    Kind
    member B    the member's id (its MAVLink system id); 0 from the coordinator
    spare  H    0
    value  q    microseconds of simulated time (what each kind says below)
    arg    I    JOIN: the member's step (us); WELCOME: the member timeout (ms); else 0
    text        JOIN: the member's name; DROPPED / REJECT: why (at most MAX_TEXT bytes)

Kinds: JOIN (member -> coordinator, value = the member's time), WELCOME (value = the group's
time now), GRANT (value = the horizon: a member may take steps while its time is below it),
REPORT (value = the member's time, which has reached the horizon), LEAVE (value = its time),
DROPPED and REJECT (coordinator -> member, with the reason).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from sitl.errors import ClockGroupError

MAGIC = b"SCG1"
_HEADER = struct.Struct("<4sBBHqI")
MAX_TEXT = 96


class Kind(enum.IntEnum):
    JOIN = 1
    WELCOME = 2
    GRANT = 3
    REPORT = 4
    LEAVE = 5
    DROPPED = 6
    REJECT = 7


@dataclass(frozen=True, slots=True)
class Datagram:
    kind: Kind
    member: int = 0
    value_us: int = 0
    arg: int = 0
    text: str = ""

    def __post_init__(self) -> None:
        if not 0 <= self.member <= 255:
            raise ClockGroupError(f"clock group: member id {self.member} is not 0..255")
        if not 0 <= self.arg < 2**32:
            raise ClockGroupError(f"clock group: argument {self.arg} out of range")

    def pack(self) -> bytes:
        text = self.text.encode()[:MAX_TEXT]
        return _HEADER.pack(MAGIC, self.kind, self.member, 0, self.value_us, self.arg) + text


def unpack(data: bytes) -> Datagram:
    """The datagram in `data` (ClockGroupError for anything else: a stray sender)."""
    if len(data) < _HEADER.size or data[:4] != MAGIC or len(data) > _HEADER.size + MAX_TEXT:
        raise ClockGroupError(f"clock group: not a clock-group datagram ({len(data)} bytes)")
    _, kind, member, _, value, arg = _HEADER.unpack_from(data)
    try:
        return Datagram(Kind(kind), member, value, arg,
                        data[_HEADER.size:].decode(errors="replace"))
    except ValueError:
        raise ClockGroupError(f"clock group: unknown datagram kind {kind}") from None
