"""pymavlink's generated codec, as every link uses it.

MAVLink 2, always: the `v20` dialect module hard-codes ``WIRE_PROTOCOL_VERSION = "2.0"``, and
its `MAVLink_header.pack` writes the 0xFD frame unless a caller passes ``force_mavlink1=True``
(we never do). ``MAVLink.protocol_marker`` is set to 253 but never read by the codec, and the
``MAVLINK20`` environment variable only makes `mavutil` import the v20 module instead of v10,
so importing the v20 module directly is the whole trick (no process-wide state touched).
Incoming MAVLink 1 frames are still parsed.
"""

from __future__ import annotations

import functools
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.link.signing import check_signature

MAVLinkMessage: TypeAlias = Any  # pymavlink ships no type information; a MAVLink_message

MESSAGE_NAMES = frozenset(cls.msgname for cls in mavlink2.mavlink_map.values())
INVALID_SIGNATURE = "Invalid signature"  # pymavlink's MAVError text for a rejected frame


def new_parser(system_id: int, component_id: int, file: Any) -> Any:
    mav = mavlink2.MAVLink(file, system_id, component_id)
    mav.robust_parsing = True  # garbage becomes BAD_DATA messages instead of exceptions
    mav.check_signature = functools.partial(check_signature, mav)  # decode() calls this
    return mav


def reset_parser(parser: Any) -> None:
    # pymavlink has no public reset; these are the fields its __init__ sets for an empty buffer.
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
