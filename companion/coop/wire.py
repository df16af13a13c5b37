"""The headland gate's wire format: JSON lines over TCP (one object per line, UTF-8).

Vehicle -> server:

    {"op": "hello", "vehicle": "rover"}                        first, once
    {"op": "request", "id": 7, "headland": [0, "start"]}
    {"op": "release", "id": 8, "headland": [0, "start"]}
    {"op": "ping", "id": 9}                                     the heartbeat (and a sync)

Server -> vehicle:

    {"op": "welcome", "heartbeat_timeout_s": 5.0}               the answer to hello: a
                                                                vehicle silent this long
                                                                is dropped
    {"op": "state", "id": 7, "held": [0, "start"] | null, "waiting": ... | null}
    {"op": "state", "held": ..., "waiting": ...}                pushed when it changes
    {"op": "error", "id": 7, "error": "one line"}               a refused op (or hello)

Every op with an id gets exactly one answer with that id, in order; a state always says the
whole of what the vehicle holds and waits for, so a lost push is repaired by the next answer.
"""

from __future__ import annotations

import json
from typing import Any

from companion.errors import CompanionError
from companion.planning.cooperative import HeadlandKey

#: the longest line either side accepts (bytes)
MAX_LINE = 4096


class GateWireError(CompanionError, ValueError):
    """A line that is not a message of this protocol."""


def encode(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode() + b"\n"


def decode(line: bytes) -> dict[str, Any]:
    try:
        data = json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise GateWireError(f"not a JSON line: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("op"), str):
        raise GateWireError("not a message (a JSON object with an 'op')")
    return data


def key_to_wire(key: HeadlandKey | None) -> list[Any] | None:
    return None if key is None else [key[0], key[1]]


def key_from_wire(value: Any) -> HeadlandKey | None:
    if value is None:
        return None
    if (isinstance(value, list) and len(value) == 2 and isinstance(value[0], int)
            and isinstance(value[1], str)):
        return (value[0], value[1])
    raise GateWireError(f"not a headland [parcel, side]: {value!r}")


def parse_address(text: str, option: str = "--headlands") -> tuple[str, int]:
    """HOST:PORT; GateWireError naming `option`."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise GateWireError(f"{option}: expected HOST:PORT, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise GateWireError(f"{option}: port {port!r} in {text!r} is not a number") from None
    if not 1 <= number <= 65535:
        raise GateWireError(f"{option}: port {number} is not 1..65535")
    return host, number


__all__ = ["MAX_LINE", "GateWireError", "decode", "encode", "key_from_wire", "key_to_wire",
           "parse_address"]
