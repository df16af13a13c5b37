"""mission_io.link.frames frames and unframes exactly as pymavlink does, for every message type
of the dialect (numeric arrays included); what it leaves alone (signed frames, garbage, bad
CRCs, MAVLink 1, partial frames) still reaches pymavlink's parser, with the same result as
before."""

from __future__ import annotations

import math
import re
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.link import LinkSettings, parse_url
from mission_io.link.codec import new_parser
from mission_io.link.frames import encode
from mission_io.link.link import Link

CLASSES = sorted(mavlink2.mavlink_map.values(), key=lambda cls: cls.id)
_RANGES = {"b": (-128, 127), "B": (0, 255), "h": (-(2**15), 2**15 - 1), "H": (0, 2**16 - 1),
           "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1), "q": (-(2**63), 2**63 - 1),
           "Q": (0, 2**64 - 1)}


def _scalar(kind: str, size: int) -> st.SearchStrategy[Any]:
    if kind in "fd":
        return st.floats(allow_nan=False, width=32 if kind == "f" else 64)
    if kind == "s":
        return st.binary(max_size=size)
    if kind == "c":
        return st.binary(min_size=1, max_size=1)
    low, high = _RANGES[kind]
    return st.one_of(st.just(0), st.integers(low, high))


@st.composite
def messages(draw: st.DrawFn, cls: Any | None = None) -> Any:
    """A message of a random type (or of `cls`) with random field values."""
    if cls is None:
        cls = draw(st.sampled_from(CLASSES))
    tokens = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format)
    wire: list[Any] = []
    for (count, kind), length in zip(tokens, cls.lengths, strict=True):
        size = int(count) if count else 1
        if kind == "s" or length == 1:
            wire.append(draw(_scalar(kind, size)))
        else:
            wire.append(draw(st.lists(_scalar(kind, 1), min_size=size, max_size=size)))
    return cls(*(wire[order] for order in cls.orders))


def _same(ours: Any, theirs: Any) -> None:
    assert ours.get_type() == theirs.get_type()
    if ours.get_type() == "BAD_DATA":
        assert (ours.reason, bytes(ours.data)) == (theirs.reason, bytes(theirs.data))
        return
    assert vars(ours.get_header()) == vars(theirs.get_header())
    assert (ours.get_msgbuf(), ours.get_payload(), ours.get_crc(), ours.get_signed()) == (
        theirs.get_msgbuf(), theirs.get_payload(), theirs.get_crc(), theirs.get_signed())
    mine, pymavlinks = vars(ours), vars(theirs)
    assert list(mine) == list(pymavlinks)  # the same attributes, in the same order
    for name, a in mine.items():
        b = pymavlinks[name]
        if name != "_header":
            assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), name


def pymavlink_parse(data: bytes) -> list[Any]:
    """What a link parsed before `frames`: pymavlink alone, a partial tail dropped."""
    return list(new_parser(1, 1, None).parse_buffer(data) or [])


@settings(max_examples=200, deadline=None)
@given(msg=messages(), seq=st.integers(0, 255), sysid=st.integers(1, 255),
       compid=st.integers(0, 255))
def test_encode_writes_the_bytes_pymavlink_writes(msg: Any, seq: int, sysid: int,
                                                  compid: int) -> None:
    theirs, ours = mavlink2.MAVLink(None, sysid, compid), mavlink2.MAVLink(None, sysid, compid)
    theirs.seq = ours.seq = seq
    frame = encode(msg, ours)
    assert frame is not None  # every type of the dialect, numeric arrays included
    assert frame == msg.pack(theirs)
    assert ours.seq == (seq + 1) % 256


def _zeros(cls: Any) -> Any:
    wire = [b"" if token.endswith("s") else [0] * length if length > 1 else 0
            for token, length in zip(re.findall(r"\d*[a-zA-Z]", cls.unpacker.format),
                                     cls.lengths, strict=True)]
    return cls(*(wire[order] for order in cls.orders))


def test_every_message_type_is_framed_here() -> None:
    mav = mavlink2.MAVLink(None, 1, 1)
    framed = [cls.msgname for cls in CLASSES if encode(_zeros(cls), mav) is not None]
    assert framed == [cls.msgname for cls in CLASSES]
    # the closed loop's messages, whose numeric arrays pymavlink used to frame
    assert {"ODOMETRY", "SET_ACTUATOR_CONTROL_TARGET", "ATTITUDE_QUATERNION",
            "ACTUATOR_OUTPUT_STATUS", "WHEEL_DISTANCE", "BATTERY_STATUS"} <= set(framed)


def test_an_array_field_shorter_than_its_length_is_refused_as_pymavlink_refuses_it() -> None:
    msg = mavlink2.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.5] * 7)
    for pack in (lambda: msg.pack(mavlink2.MAVLink(None, 1, 1)),
                 lambda: encode(msg, mavlink2.MAVLink(None, 1, 1))):
        try:
            pack()
        except IndexError:
            continue
        raise AssertionError("a 7-item controls[8] was packed")


_KEY = bytes(range(32))


def _signed(msg: Any) -> bytes:
    signer = mavlink2.MAVLink(None, 3, 4)
    signer.signing.secret_key = _KEY
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1000
    return bytes(msg.pack(signer))


@st.composite
def datagrams(draw: st.DrawFn) -> bytes:
    """Frames back to back, with the odd signed, MAVLink 1, corrupted or junk piece, and
    maybe a partial frame at the end."""
    parts: list[bytes] = []
    sender = mavlink2.MAVLink(None, draw(st.integers(1, 255)), draw(st.integers(0, 255)))
    for _ in range(draw(st.integers(1, 5))):
        msg = draw(messages())
        kind = draw(st.sampled_from(["plain"] * 6 + ["signed", "v1", "bad_crc", "junk"]))
        if kind == "signed":
            parts.append(_signed(msg))
        elif kind == "v1" and type(msg).id < 256:  # MAVLink 1 has one byte for the id
            parts.append(bytes(msg.pack(sender, force_mavlink1=True)))
        elif kind == "junk":
            parts.append(draw(st.binary(min_size=1, max_size=20)))
        else:
            frame = bytearray(msg.pack(sender))
            if kind == "bad_crc":
                frame[-1] ^= 0x5A
            parts.append(bytes(frame))
    data = b"".join(parts)
    if draw(st.booleans()):
        data = data[:draw(st.integers(1, len(data)))]
    return data


@settings(max_examples=200, deadline=None)
@given(data=datagrams())
def test_a_link_parses_a_datagram_as_pymavlink_does(data: bytes) -> None:
    link = Link(parse_url("udpin:127.0.0.1:0"), LinkSettings())
    ours = link._parse(link.mav, data, datagram=True)
    theirs = pymavlink_parse(data)
    assert [m.get_type() for m in ours] == [m.get_type() for m in theirs]
    for a, b in zip(ours, theirs, strict=True):
        _same(a, b)
    assert link.mav.buf_len() == 0  # a partial tail is never kept for the next datagram


def _filled(cls: Any) -> Any:
    """A message of `cls` with every field nonzero (no trailing zeros for the framing to cut);
    an array's items differ, so a field taken from the wrong items shows."""
    wire: list[Any] = []
    for token, length in zip(re.findall(r"\d*[a-zA-Z]", cls.unpacker.format), cls.lengths,
                             strict=True):
        one = 1.5 if token[-1] in "fd" else 1
        wire.append(b"ab" if token.endswith("s") else
                    [one + i for i in range(length)] if length > 1 else one)
    return cls(*(wire[order] for order in cls.orders))


def test_every_message_type_is_unframed_as_pymavlink_does() -> None:
    """Each type has its own generated decoder: every one of them, with its payload cut to one
    byte (all zeros) and whole, is what pymavlink's parser makes of the same bytes; array
    fields come out as lists, as pymavlink's."""
    sender = mavlink2.MAVLink(None, 7, 9)
    link = Link(parse_url("udpin:127.0.0.1:0"), LinkSettings())
    checked = 0
    for cls in CLASSES:
        for msg in (_zeros(cls), _filled(cls)):
            data = bytes(msg.pack(sender))
            ours = link._parse(link.mav, data, datagram=True)
            theirs = pymavlink_parse(data)
            assert len(ours) == len(theirs) == 1, cls.msgname
            _same(ours[0], theirs[0])
            checked += 1
    assert checked == 2 * len(CLASSES)
