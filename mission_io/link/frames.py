"""MAVLink 2 framing for the common case, built on the tables of pymavlink's generated dialect.

pymavlink's per-message framing costs more than a loopback round trip: `parse_buffer` feeds a
datagram through its byte-stream state machine (`parse_char`, twice per frame) before `decode`
rebuilds the message, and `MAVLink.send` makes a header object, a CRC object and four copies
per frame. On a mission transfer, where each item waits for one frame in and one frame out,
that was about half our client's time per item (benchmarks/bench_mission_transfer.py). So for
the frames that make up nearly all traffic — MAVLink 2, unsigned, of a known message type —
a link frames and unframes them here, with pymavlink's own message classes and their tables
(`unpacker`, `orders`, `lengths`, `crc_extra`, `ordered_fieldnames`), and produces exactly
what pymavlink produces (tests/test_link_frames.py checks every message type of the dialect
both ways). Numeric arrays (ODOMETRY's q and covariances, SET_ACTUATOR_CONTROL_TARGET's
controls: the closed loop's two messages) are framed here too: a field of length L > 1 is L
struct items on the wire and a list of them on the message, as pymavlink's `decode` makes it.
Everything else — signed frames, MAVLink 1, unknown ids, garbage, a bad CRC — still goes
through pymavlink's parser and `send`, unchanged.

Frame layout (mavlink.io, "MAVLink 2 Packet Serialization"): 0xFD, payload length,
incompat_flags, compat_flags, seq, sysid, compid, msgid (3 bytes, little-endian), payload
(trailing zero bytes cut, at least one byte kept), CRC-16/MCRF4XX over everything after the
0xFD and then the message's CRC_EXTRA byte, little-endian; a signature (13 bytes) follows when
incompat_flags has bit 0 set.
"""

from __future__ import annotations

import functools
import keyword
import re
import struct
from collections.abc import Callable
from typing import Any, cast

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.link.codec import MAVLinkMessage

_MAGIC_V2 = 0xFD
_HEADER_LEN = 10
_CRC = struct.Struct("<H")
_MAX_PAYLOAD = 255


def _mcrf4xx_python(data: bytes, crc: int) -> int:
    accumulator = mavlink2.x25crc()
    accumulator.crc = crc
    accumulator.accumulate(data)
    return int(accumulator.crc)


# CRC-16/MCRF4XX of `data` continued from `crc`: in C (`fastcrc`, which pymavlink uses when it
# is installed, and pymavlink 2.4.50 requires) if pymavlink found it, else pymavlink's Python loop
_mcrf4xx: Callable[[bytes, int], int] = getattr(mavlink2, "mcrf4xx", None) or _mcrf4xx_python

# What pymavlink's constructors and `decode` leave on every message and header, in this order
# (`vars()` order included). A pymavlink whose layout differs gets no generated decoders.
_MESSAGE_LAYOUT = ("_header", "_payload", "_msgbuf", "_crc", "_fieldnames", "_type", "_signed",
                   "_link_id", "_instances", "_instance_field", "_instance_offset")
_HEADER_LAYOUT = ("mlen", "seq", "srcSystem", "srcComponent", "msgId", "incompat_flags",
                  "compat_flags")
_LAYOUT_MATCHES = tuple(vars(mavlink2.MAVLink_header(0))) == _HEADER_LAYOUT


class _Plan:
    """How one message type is framed: its class, CRC_EXTRA, struct, field orders, and the
    two functions made for it (`pack`: message -> full payload; `decode`: one whole frame ->
    message)."""

    __slots__ = ("cls", "crc_extra", "decode", "id_bytes", "msg_id", "pack", "size")

    crc_extra: bytes  # the message's CRC_EXTRA, as the one byte the CRC runs over last

    def __init__(self, cls: Any, wire_attributes: list[str], layout_ok: bool) -> None:
        self.cls = cls
        self.msg_id: int = cls.id
        self.id_bytes = cls.id.to_bytes(3, "little")
        self.crc_extra = bytes((cls.crc_extra,))
        self.size: int = cls.unpacker.size
        self.pack: Callable[[Any], bytes] = _make_pack(cls, wire_attributes)
        has_text = "s" in cls.unpacker.format
        self.decode: Callable[[bytes, int, int], Any] = (
            _make_decode(cls) if layout_ok and not has_text and _LAYOUT_MATCHES
            else functools.partial(_decode_by_constructor, cls, has_text))


def _run(source: str, name: str, namespace: dict[str, Any]) -> Any:
    exec(compile(source, f"<mission_io.link.frames {name}>", "exec"), namespace)
    return namespace[name]


def _make_pack(cls: Any, wire_attributes: list[str]) -> Callable[[Any], bytes]:
    """msg -> its payload, untrimmed: the struct packing the attributes in wire order,
    without the tuple `attrgetter` would build. An array field is indexed item by item, as
    pymavlink's generated `pack` does (a shorter sequence raises IndexError there too)."""
    args: list[str] = []
    for name, length in zip(wire_attributes, cls.lengths, strict=True):
        if length == 1:  # a scalar, or a char[] (one "Ns" item)
            args.append(f"msg.{name}")
        else:
            args += [f"msg.{name}[{i}]" for i in range(length)]
    source = f"def pack(msg):\n    return _pack({', '.join(args)})\n"
    return cast(Callable[[Any], bytes], _run(source, "pack", {"_pack": cls.unpacker.pack}))


def _make_decode(cls: Any) -> Callable[[bytes, int, int], Any]:
    """(frame, payload length, crc) -> the message, exactly as pymavlink's `decode` builds it
    (the same attributes with the same values, in the same order), without its two-level
    constructor and the header it builds twice. `frame` is one whole unsigned MAVLink 2 frame
    of this type, its CRC checked. Generated per type, so the fields are assigned from the
    unpacked tuple directly in declaration order."""
    lines = [
        "def decode(frame, mlen, crc):",
        "    payload = frame[10:-2]",
        "    if mlen != SIZE:  # trailing zeros were cut, or a newer dialect's extensions",
        "        payload = (payload + PAD)[:SIZE]",
        "    v = unpack(payload)",
        "    header = new(Header)",
        "    header.mlen = mlen",
        "    header.seq = frame[4]",
        "    header.srcSystem = frame[5]",
        "    header.srcComponent = frame[6]",
        "    header.msgId = MSG_ID",
        "    header.incompat_flags = 0",
        "    header.compat_flags = frame[3]",
        "    msg = new(Cls)",
        "    msg._header = header",
        "    msgbuf = bytearray(frame)",
        "    msg._payload = msgbuf[6:-2]",
        "    msg._msgbuf = msgbuf",
        "    msg._crc = crc",
        "    msg._fieldnames = FIELDNAMES",
        "    msg._type = NAME",
        "    msg._signed = False",
        "    msg._link_id = None",
        "    msg._instances = None",
        "    msg._instance_field = INSTANCE_FIELD",
        "    msg._instance_offset = INSTANCE_OFFSET",
    ]
    for name, (tip, length) in zip(cls.fieldnames, _items(cls), strict=True):
        lines.append(f"    msg.{name} = v[{tip}]" if length == 1
                     else f"    msg.{name} = list(v[{tip}:{tip + length}])")
    lines.append("    return msg")
    namespace = {"SIZE": cls.unpacker.size, "PAD": bytes(cls.unpacker.size),
                 "unpack": cls.unpacker.unpack, "new": object.__new__,
                 "Header": mavlink2.MAVLink_header, "MSG_ID": cls.id, "Cls": cls,
                 "FIELDNAMES": cls.fieldnames, "NAME": cls.msgname,
                 "INSTANCE_FIELD": cls.instance_field, "INSTANCE_OFFSET": cls.instance_offset}
    return cast(Callable[[bytes, int, int], Any],
                _run("\n".join(lines) + "\n", "decode", namespace))


def _items(cls: Any) -> list[tuple[int, int]]:
    """Per field, in declaration order: its first item in the unpacked struct tuple and how
    many items it takes (pymavlink's `decode`: `sum(lengths[:order])`, `lengths[order]`)."""
    lengths = cls.lengths
    return [(sum(lengths[:order]), lengths[order]) for order in cls.orders]


def _decode_by_constructor(cls: Any, has_text: bool, frame: bytes, mlen: int, crc: int) -> Any:
    """What `decode` does for types whose constructor does more than store its arguments
    (char[] fields: pymavlink keeps the bytes and a decoded str), through the constructor."""
    size = cls.unpacker.size
    payload = frame[_HEADER_LEN:-2]
    if mlen != size:
        payload = (payload + bytes(size))[:size]
    wire = cls.unpacker.unpack(payload)
    values = [wire[tip] if length == 1 else list(wire[tip:tip + length])
              for tip, length in _items(cls)]
    if has_text:
        values = [v.rstrip(b"\0") if isinstance(v, bytes) else v for v in values]
    msg = cls(*values)
    msgbuf = bytearray(frame)
    # what pymavlink's decode() records on the message, so the two are interchangeable
    msg._msgbuf = msgbuf
    msg._payload = msgbuf[6:-2]
    msg._crc = crc
    msg._header = mavlink2.MAVLink_header(cls.id, 0, frame[3], mlen, frame[4], frame[5],
                                          frame[6])
    return msg


def _wire_attributes(cls: Any) -> tuple[list[str], bool] | None:
    """The attributes that hold each field's wire value, in wire order, and whether an
    instance holds exactly `_MESSAGE_LAYOUT` and then one attribute per field, named for it, in
    declaration order (then `_make_decode` builds it as pymavlink does); None if this class is
    not framed here. pymavlink keeps a char[] field's bytes in ``_<name>_raw`` (and a decoded
    str in ``<name>``); asked of a sample instance, so another pymavlink layout is noticed."""
    if not cls.orders:
        return None
    wire_tokens = re.findall(r"\d*[a-zA-Z]", cls.unpacker.format)
    if len(wire_tokens) != len(cls.ordered_fieldnames) or len(cls.lengths) != len(wire_tokens):
        return None
    for token, length in zip(wire_tokens, cls.lengths, strict=True):
        # a char[] is one "Ns" item of length 1; a numeric array "Lf" is L items, length L
        if length != (1 if token.endswith("s") else int(token[:-1] or 1)):
            return None
    samples = [b"" if token.endswith("s") else [0] * length if length > 1 else 0
               for token, length in zip(wire_tokens, cls.lengths, strict=True)]
    try:
        sample = cls(*(samples[order] for order in cls.orders))
    except Exception:
        return None
    attributes = []
    for name, token in zip(cls.ordered_fieldnames, wire_tokens, strict=True):
        if not name.isidentifier() or keyword.iskeyword(name):
            return None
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
    layout_ok = tuple(vars(sample)) == (*_MESSAGE_LAYOUT, *cls.fieldnames) and (
        sample._fieldnames is cls.fieldnames and sample._type == cls.msgname
        and sample._signed is False and sample._link_id is None and sample._instances is None
        and sample._instance_field == cls.instance_field
        and sample._instance_offset == cls.instance_offset)
    return attributes, layout_ok


def _plans() -> dict[int, _Plan]:
    plans = {}
    for msg_id, cls in mavlink2.mavlink_map.items():
        found = _wire_attributes(cls)
        if found is not None:
            plans[msg_id] = _Plan(cls, *found)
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
    payload = plan.pack(msg)
    trimmed = payload.rstrip(b"\0") or payload[:1]
    seq = mav.seq
    mav.seq = (seq + 1) & 0xFF
    # the header after the magic byte: length, incompat and compat flags, seq, ids, msgid
    header = bytes((len(trimmed), 0, 0, seq, mav.srcSystem, mav.srcComponent)) + plan.id_bytes
    # one CRC call over one joined buffer costs less than a call per piece
    crc = _mcrf4xx(b"".join((header, trimmed, plan.crc_extra)), 0xFFFF)
    return b"".join((b"\xfd", header, trimmed, _CRC.pack(crc)))


def decode_datagram(data: bytes) -> tuple[list[MAVLinkMessage], int]:
    """The messages of the well-formed, unsigned MAVLink 2 frames of known, array-free types at
    the start of `data`, and where they end: the caller hands `data[end:]` to pymavlink's
    parser, which deals with whatever else is there exactly as it always has."""
    end = len(data)
    if end >= _HEADER_LEN + 2 and data[1] + _HEADER_LEN + 2 == end:
        # the common case, a datagram of one frame: no loop, no copy
        if data[0] != _MAGIC_V2 or data[2]:  # incompat_flags: signed frames are pymavlink's
            return [], 0
        plan = _PLANS.get(data[7] | (data[8] << 8) | (data[9] << 16))
        if plan is None:
            return [], 0
        crc = data[-2] | (data[-1] << 8)
        if crc != _mcrf4xx(data[1:-2] + plan.crc_extra, 0xFFFF):
            return [], 0
        return [plan.decode(data, data[1], crc)], end
    msgs: list[MAVLinkMessage] = []
    offset = 0
    plans = _PLANS
    while end - offset >= _HEADER_LEN + 2 and data[offset] == _MAGIC_V2:
        mlen = data[offset + 1]
        if data[offset + 2]:  # incompat_flags: signed (or unknown) frames are pymavlink's
            break
        frame_end = offset + _HEADER_LEN + mlen + 2
        if frame_end > end:
            break
        plan = plans.get(data[offset + 7] | (data[offset + 8] << 8) | (data[offset + 9] << 16))
        if plan is None:
            break
        frame = data[offset:frame_end]
        crc = frame[-2] | (frame[-1] << 8)
        if crc != _mcrf4xx(frame[1:-2] + plan.crc_extra, 0xFFFF):
            break
        msgs.append(plan.decode(frame, mlen, crc))
        offset = frame_end
    return msgs, offset
