"""MAVLink 2 framing for the common case, built on the tables of pymavlink's generated dialect.

pymavlink's per-message framing costs more than a loopback round trip: `parse_buffer` feeds a
datagram through its byte-stream state machine (`parse_char`, twice per frame) before `decode`
rebuilds the message, and `MAVLink.send` makes a header object, a CRC object and four copies
per frame. On a mission transfer, where each item waits for one frame in and one frame out,
that was about half our client's time per item (benchmarks/bench_mission_transfer.py). So for
the frames that make up nearly all traffic — MAVLink 2, unsigned, of a known message type
without numeric arrays — a link frames and unframes them here, with pymavlink's own message
classes and their tables (`unpacker`, `orders`, `crc_extra`, `ordered_fieldnames`), and
produces exactly what pymavlink produces (tests/test_link_frames.py checks every message type
of the dialect both ways). Everything else — signed frames, MAVLink 1, unknown ids, messages
with arrays, garbage, a bad CRC — still goes through pymavlink's parser and `send`, unchanged.

Frame layout (mavlink.io, "MAVLink 2 Packet Serialization"): 0xFD, payload length,
incompat_flags, compat_flags, seq, sysid, compid, msgid (3 bytes, little-endian), payload
(trailing zero bytes cut, at least one byte kept), CRC-16/MCRF4XX over everything after the
0xFD and then the message's CRC_EXTRA byte, little-endian; a signature (13 bytes) follows when
incompat_flags has bit 0 set.
"""

from __future__ import annotations

import operator
import re
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.link.codec import MAVLinkMessage

_MAGIC_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")
_HEADER_LEN = 10
_CRC = struct.Struct("<H")
_MAX_PAYLOAD = 255


_mcrf4xx: Callable[..., int] | None = getattr(mavlink2, "mcrf4xx", None)


def _crc16_python(data: bytes | memoryview, extra: bytes) -> int:
    accumulator = mavlink2.x25crc(bytes(data))
    accumulator.accumulate(extra)
    return int(accumulator.crc)


def _crc16_c(data: bytes | memoryview, extra: bytes) -> int:
    assert _mcrf4xx is not None
    return _mcrf4xx(extra, _mcrf4xx(data, 0xFFFF))


# CRC-16/MCRF4XX of `data` then the CRC_EXTRA byte `extra`: in C (`fastcrc`, which pymavlink
# uses when it is installed, and pymavlink 2.4.50 requires) if pymavlink found it, else in
# pymavlink's Python loop
_crc16 = _crc16_c if _mcrf4xx is not None else _crc16_python


class _Plan:
    """How one message type is framed: its class, CRC_EXTRA, struct, field orders."""

    __slots__ = ("cls", "crc_extra", "declared", "has_text", "msg_id", "size", "unpacker",
                 "wire_values")

    crc_extra: bytes  # the message's CRC_EXTRA, as the one byte the CRC runs over last

    def __init__(self, cls: Any, wire_attributes: list[str]) -> None:
        self.cls = cls
        self.msg_id: int = cls.id
        self.crc_extra = bytes((cls.crc_extra,))
        self.unpacker: struct.Struct = cls.unpacker
        self.size: int = cls.unpacker.size
        # the field values in wire order, as one tuple
        getter = operator.attrgetter(*wire_attributes)
        self.wire_values: Callable[[Any], tuple[Any, ...]] = (
            getter if len(wire_attributes) > 1 else (lambda msg: (getter(msg),)))
        # wire order -> declaration order, the order the class's __init__ takes
        picker = operator.itemgetter(*cls.orders)
        self.declared: Callable[[tuple[Any, ...]], tuple[Any, ...]] = (
            picker if len(cls.orders) > 1 else (lambda values: (picker(values),)))
        self.has_text = "s" in cls.unpacker.format


def _wire_attributes(cls: Any) -> list[str] | None:
    """The attributes that hold each field's wire value, in wire order; None if this class is
    not framed here. pymavlink keeps a char[] field's bytes in ``_<name>_raw`` (and a decoded
    str in ``<name>``); asked of a sample instance, so another pymavlink layout is noticed."""
    if not cls.orders or any(length != 1 for length in cls.lengths):
        return None  # numeric arrays take several struct items per field: left to pymavlink
    wire_tokens = re.findall(r"\d*[a-zA-Z]", cls.unpacker.format)
    if len(wire_tokens) != len(cls.ordered_fieldnames):
        return None
    samples = [b"" if token.endswith("s") else 0 for token in wire_tokens]
    try:
        sample = cls(*(samples[order] for order in cls.orders))
    except Exception:
        return None
    attributes = []
    for name, token in zip(cls.ordered_fieldnames, wire_tokens, strict=True):
        if token.endswith("s"):
            raw = f"_{name}_raw"
            if isinstance(getattr(sample, raw, None), bytes):
                attributes.append(raw)
            elif isinstance(getattr(sample, name, None), bytes):
                attributes.append(name)
            else:
                return None
        else:
            attributes.append(name)
    return attributes


def _plans() -> dict[int, _Plan]:
    plans = {}
    for msg_id, cls in mavlink2.mavlink_map.items():
        attributes = _wire_attributes(cls)
        if attributes is not None:
            plans[msg_id] = _Plan(cls, attributes)
    return plans


_PLANS = _plans()
_PLAN_BY_CLASS = {plan.cls: plan for plan in _PLANS.values()}


def encode(msg: MAVLinkMessage, mav: Any) -> bytes | None:
    """`msg` as an unsigned MAVLink 2 frame from `mav`'s ids with its next sequence number
    (which it advances), byte for byte what `mav.send(msg)` would write; None if this message
    type is not framed here (then use `mav.send`). Signing is the caller's to rule out."""
    plan = _PLAN_BY_CLASS.get(type(msg))
    if plan is None:
        return None
    payload = plan.unpacker.pack(*plan.wire_values(msg))
    trimmed = payload.rstrip(b"\0")
    if not trimmed:
        trimmed = payload[:1]
    seq = mav.seq
    mav.seq = (seq + 1) & 0xFF
    msg_id = plan.msg_id
    header = _HEADER.pack(_MAGIC_V2, len(trimmed), 0, 0, seq, mav.srcSystem, mav.srcComponent,
                          msg_id & 0xFFFF, msg_id >> 16)
    body = header + trimmed
    return body + _CRC.pack(_crc16(memoryview(body)[1:], plan.crc_extra))


def decode_datagram(data: bytes) -> tuple[list[MAVLinkMessage], int]:
    """The messages of the well-formed, unsigned MAVLink 2 frames of known, array-free types at
    the start of `data`, and where they end: the caller hands `data[end:]` to pymavlink's
    parser, which deals with whatever else is there exactly as it always has."""
    msgs: list[MAVLinkMessage] = []
    offset = 0
    end = len(data)
    plans = _PLANS
    view = memoryview(data)
    while end - offset >= _HEADER_LEN + 2 and data[offset] == _MAGIC_V2:
        mlen = data[offset + 1]
        if data[offset + 2]:  # incompat_flags: signed (or unknown) frames are pymavlink's
            break
        frame_end = offset + _HEADER_LEN + mlen + 2
        if frame_end > end:
            break
        msg_id = data[offset + 7] | (data[offset + 8] << 8) | (data[offset + 9] << 16)
        plan = plans.get(msg_id)
        if plan is None:
            break
        crc_end = frame_end - 2
        crc = data[crc_end] | (data[crc_end + 1] << 8)
        if crc != _crc16(view[offset + 1:crc_end], plan.crc_extra):
            break
        payload = data[offset + _HEADER_LEN:crc_end]
        if mlen < plan.size:
            payload += bytes(plan.size - mlen)
        elif mlen > plan.size:  # a newer dialect's extension fields: not ours to read
            payload = payload[:plan.size]
        values = plan.declared(plan.unpacker.unpack(payload))
        if plan.has_text:
            values = tuple(v.rstrip(b"\0") if isinstance(v, bytes) else v for v in values)
        msg = plan.cls(*values)
        msgbuf = bytearray(data[offset:frame_end])
        # what pymavlink's decode() records on the message, so the two are interchangeable
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6:-2]
        msg._crc = crc
        msg._header = mavlink2.MAVLink_header(
            msg_id, 0, data[offset + 3], mlen, data[offset + 4], data[offset + 5],
            data[offset + 6])
        msgs.append(msg)
        offset = frame_end
    return msgs, offset
