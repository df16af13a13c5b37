"""What the mission protocol's two sides share: timings, results, item <-> message conversion.

Source for every rule here: the MAVLink Mission Protocol (mavlink.io/en/services/mission.html)
and common.xml; see docs/peers.md for how MAVSDK, ArduPilot and PX4 apply it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.mission import MissionItem, MissionType, item_problem

Message = Any  # a pymavlink MAVLink_message; its classes carry no usable static types


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT (common.xml), plus TIMEOUT for a transfer that gave up on retries."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15
    TIMEOUT = 1000

    @property
    def label(self) -> str:
        """The name users know from the spec, e.g. MAV_MISSION_NO_SPACE."""
        return "TIMEOUT" if self is MissionResult.TIMEOUT else f"MAV_MISSION_{self.name}"

    @classmethod
    def from_wire(cls, value: int) -> MissionResult:
        try:
            return cls(value)
        except ValueError:
            return cls.ERROR


@dataclass(frozen=True, slots=True)
class ProtocolTiming:
    """Timeouts and retries: the spec's recommendation (items 250 ms, others 1500 ms, 5 retries),
    except that an item is re-requested up to 20 times (5 s of silence, PX4's protocol timeout,
    ArduPilot waits 8 s): at 20 % loss each way an item round trip fails 36 % of the time, so 5
    retries lose a 300-item transfer about half the time, 20 retries about once in 10^7."""

    item_timeout_s: float = 0.25
    default_timeout_s: float = 1.5
    retries: int = 5
    item_retries: int = 20

    def __post_init__(self) -> None:
        if (self.item_timeout_s <= 0 or self.default_timeout_s <= 0 or self.retries < 0
                or self.item_retries < 0):
            raise ValueError(f"bad protocol timing {self}")


MISSION_MESSAGE_TYPES = frozenset({
    "MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ITEM_INT",
    "MISSION_ITEM", "MISSION_ACK", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT", "MISSION_CURRENT",
})


def item_to_message(item: MissionItem, target: tuple[int, int]) -> Message:
    x, y = item.wire_xy()
    return mavlink.MAVLink_mission_item_int_message(
        target[0], target[1], item.seq, item.frame, item.command, item.current,
        item.autocontinue, item.param1, item.param2, item.param3, item.param4, x, y, item.z,
        int(item.mission_type))


def item_from_message(msg: Message) -> MissionItem:
    """MISSION_ITEM_INT, or the deprecated float MISSION_ITEM, as an item."""
    if msg.get_type() == "MISSION_ITEM_INT":
        x, y = MissionItem.xy_from_wire(msg.frame, msg.x, msg.y)
    else:
        x, y = float(msg.x), float(msg.y)
    return MissionItem(
        seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
        autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
        param3=msg.param3, param4=msg.param4, x=x, y=y, z=msg.z,
        mission_type=mission_type_of(msg))


_MISSION_TYPES = {int(t): t for t in MissionType}
# An enum member read from its class costs about as much as the rest of a message's handling
# (a descriptor call, in Python 3.11): the hot paths read module constants instead.
_MISSION = MissionType.MISSION
ACCEPTED = MissionResult.ACCEPTED


def mission_type_of(msg: Message) -> MissionType:
    """The message's mission_type (MISSION if it has none, or one we do not know)."""
    return _MISSION_TYPES.get(getattr(msg, "mission_type", 0), _MISSION)


_RESULT_BY_FIELD = {
    "command": MissionResult.UNSUPPORTED,
    "frame": MissionResult.UNSUPPORTED_FRAME,
    "x": MissionResult.INVALID_PARAM5_X,
    "y": MissionResult.INVALID_PARAM6_Y,
    "z": MissionResult.INVALID_PARAM7,
}


def check_item(item: MissionItem) -> MissionResult:
    """What a vehicle answers to one uploaded item: ACCEPTED or the reason it refuses it.

    Like ArduPilot's MissionItemProtocol: UNSUPPORTED for unknown commands, INVALID_PARAMn for
    unusable coordinates (NaN parameters 1-4 are allowed: PX4 uses NaN for "keep yaw").
    """
    problem = item_problem(item)
    return ACCEPTED if problem is None else _RESULT_BY_FIELD[problem[0]]
