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
import struct
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z, MAVLink signing's epoch
_SIGNATURE_TIMESTAMP = struct.Struct("<IH")
_NEW_STREAM_LAG = 6000 * 1000  # 60 s in 10 µs units: how far behind a new stream may start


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
