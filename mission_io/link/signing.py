"""MAVLink 2 signing: the checks our parsers make, and the clock our signatures carry.

`MAVLink.signing` holds ``secret_key`` (32 bytes), ``link_id``, ``sign_outgoing``,
``timestamp`` (10 µs units since 2015-01-01, raised to the wall clock before each send, as
`mavutil.setup_signing` does once) and ``allow_unsigned_callback``. When a key is set pymavlink
rejects an unsigned or badly signed frame unless that callback returns True (it is asked for
both cases, as in the C library); with ``robust_parsing`` the rejection comes back as a
``BAD_DATA`` message whose reason is ``"Invalid signature"``, which a link counts in
``stats.signing_rejects``. A signed frame is also rejected if its timestamp does not increase
for its (link_id, sysid, compid) stream (replay protection), or if a new stream starts more than
60 s behind our clock. Without a key, signed frames are accepted unchecked.
pymavlink's `check_signature` records a stream's timestamp *before* checking the HMAC, so one
forged frame with a far-future timestamp would make every genuine frame of that stream look
like a replay; our parsers use `check_signature`, the same rules in the safe order.
"""

from __future__ import annotations

import hashlib
import os
import string
import struct
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.errors import SigningKeyError

SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z, MAVLink signing's epoch
_SIGNATURE_TIMESTAMP = struct.Struct("<IH")
_NEW_STREAM_LAG = 6000 * 1000  # 60 s in 10 µs units: how far behind a new stream may start


KEY_BYTES = 32  # the MAVLink 2 secret key (mavlink.io, "Message Signing")
#: what a SiK radio injects unsigned into the stream; ArduPilot accepts it unsigned too
RADIO_UNSIGNED_TYPES = frozenset({"RADIO_STATUS"})


def read_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte key in the file at `path`: exactly 32 bytes, or 64 hexadecimal digits
    (surrounding whitespace allowed). `SigningKeyError` (one line naming the file) otherwise."""
    try:
        with open(path, "rb") as f:
            data = f.read(4096)
    except OSError as exc:
        raise SigningKeyError(f"signing key {os.fspath(path)}: cannot read: "
                              f"{exc.strerror or exc}") from None
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES and all(chr(c) in string.hexdigits for c in text):
        return bytes.fromhex(text.decode())
    raise SigningKeyError(f"signing key {os.fspath(path)}: expected {KEY_BYTES} bytes or "
                          f"{2 * KEY_BYTES} hex digits, found {len(data)} bytes")


def describe_frame(frame: bytes) -> str:
    """What a rejected frame was, for a log line: its message type, sender and whether it was
    signed (``COMMAND_LONG from 255:190, unsigned``); from the header alone."""
    if len(frame) >= 10 and frame[0] == mavlink2.PROTOCOL_MARKER_V2:
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        system, component, signed = frame[5], frame[6], bool(frame[2] & 1)
    elif len(frame) >= 6 and frame[0] == mavlink2.PROTOCOL_MARKER_V1:
        msg_id, system, component, signed = frame[5], frame[3], frame[4], False
    else:
        return "an unreadable frame"
    cls = mavlink2.mavlink_map.get(msg_id)
    name = cls.msgname if cls is not None else f"message {msg_id}"
    return f"{name} from {system}:{component}, {'badly signed' if signed else 'unsigned'}"


def signing_now() -> int:
    """The wall clock in signing units (10 µs since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_S) * 100_000)


def check_signature(mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's `MAVLink.check_signature`, but the HMAC is verified before the timestamp
    is trusted or recorded (pymavlink records first: a forged frame could block a stream)."""
    signing = mav.signing
    digest = hashlib.sha256(signing.secret_key)
    digest.update(msgbuf[:-6])
    if digest.digest()[:6] != msgbuf[-6:]:
        return False
    low, high = _SIGNATURE_TIMESTAMP.unpack(msgbuf[-12:-6])
    timestamp = low + (high << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            return False  # a replay (or a duplicated datagram)
    elif timestamp + _NEW_STREAM_LAG < signing.timestamp:
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def enable_signing(mav: Any, key: bytes, link_id: int, allow_unsigned: bool,
                   allow_unsigned_types: frozenset[str]) -> None:
    """Sign everything `mav` sends with `key` and reject unsigned frames, except all of them
    (`allow_unsigned`) or those of the message types named in `allow_unsigned_types`."""
    signing = mav.signing
    signing.secret_key = key
    signing.link_id = link_id
    signing.sign_outgoing = True
    signing.timestamp = signing_now()
    allowed_ids = frozenset(
        cls.id for cls in mavlink2.mavlink_map.values() if cls.msgname in allow_unsigned_types
    )
    signing.allow_unsigned_callback = (
        lambda _mav, msg_id: allow_unsigned or msg_id in allowed_ids
    )
