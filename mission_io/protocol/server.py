"""Sans-I/O mission server: what an autopilot does with the mission protocol.

Feed `on_message(msg, now_s)` with every mission message addressed to the vehicle and call
`on_tick(now_s)` at `deadline_s`; both return the messages to send. The stored lists are in
`stored[mission_type]`.

Differences from ArduPilot, on purpose (docs/peers.md): uploads are atomic — items are staged
and the stored list is replaced only on success, so an error ACK or a timeout leaves it unchanged
(ArduPilot truncates on MISSION_COUNT); missing items are re-requested after 250 ms (the spec's
item timeout; MAVSDK and QGC never resend an item unasked, so a slow re-request stalls them
under loss). A second uploader while a transfer is open gets MAV_MISSION_DENIED, as ArduPilot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.mission import MissionItem, MissionType
from mission_io.protocol.command import (
    INT32_MAX,
    CommandReply,
    bad_param,
    statustext,
    whole_number,
)
from mission_io.protocol.common import (
    ACCEPTED,
    Message,
    MissionResult,
    ProtocolTiming,
    check_item,
    item_from_message,
    item_to_message,
    mission_type_of,
)

MAV_CMD_DO_SET_MISSION_CURRENT = 224


@dataclass(frozen=True, slots=True)
class ServerSettings:
    capacity: int = 1000  # items per mission type; more gets MAV_MISSION_NO_SPACE
    timing: ProtocolTiming = ProtocolTiming()

    def __post_init__(self) -> None:
        if self.capacity < 0:
            raise ValueError("capacity must be >= 0")


@dataclass(slots=True)
class _Upload:
    partner: tuple[int, int]
    mission_type: MissionType
    count: int
    items: list[MissionItem] = field(default_factory=list)
    deadline_s: float = 0.0
    retries_left: int = 0


class MissionServer:
    """The vehicle side of the mission protocol, for one system/component."""

    def __init__(self, settings: ServerSettings = ServerSettings(),
                 on_change: Callable[[MissionType, tuple[MissionItem, ...]], None] | None = None
                 ) -> None:
        self.settings = settings
        self.stored: dict[MissionType, tuple[MissionItem, ...]] = {t: () for t in MissionType}
        self.current_seq = 0
        self._upload: _Upload | None = None
        # The last finished upload, to re-ACK its final item if our ACK was lost.
        self._finished: tuple[tuple[int, int], MissionType, int] | None = None
        self._on_change = on_change

    # -- inputs ------------------------------------------------------------------------------

    @property
    def deadline_s(self) -> float | None:
        return self._upload.deadline_s if self._upload is not None else None

    def on_tick(self, now_s: float) -> list[Message]:
        up = self._upload
        if up is None or now_s < up.deadline_s:
            return []
        if up.retries_left <= 0:
            self._upload = None  # give up; the stored list is unchanged
            return [self._ack(up.partner, up.mission_type, MissionResult.OPERATION_CANCELLED)]
        up.retries_left -= 1
        up.deadline_s = now_s + self.settings.timing.item_timeout_s
        return [self._request(up)]

    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        handler = _HANDLERS.get(msg.get_type())
        return handler(self, msg, now_s) if handler is not None else []

    def set_current(self, seq: int) -> bool:
        """MAV_CMD_DO_SET_MISSION_CURRENT: False if seq is not in the mission."""
        if not 0 <= seq < len(self.stored[MissionType.MISSION]):
            return False
        self.current_seq = seq
        return True

    def mission_current(self) -> Message:
        total = len(self.stored[MissionType.MISSION])
        return mavlink.MAVLink_mission_current_message(self.current_seq, total)

    def handle_command(self, msg: Message) -> list[Message] | None:
        """COMMAND_LONG/INT for the mission (DO_SET_MISSION_CURRENT); None if not ours.

        common.xml: param1 is the item, -1 for the current one; param2 (reset) must be 0 or 1
        (NaN: the default, 0); anything else is an invalid parameter, DENIED with a
        STATUSTEXT. "The command will ACK with MAV_RESULT_FAILED if the sequence number is out
        of range (including if there is no mission item)." There are no jump counters here to
        reset, so a reset changes nothing else."""
        if msg.command != MAV_CMD_DO_SET_MISSION_CURRENT:
            return None
        what = "Set current"
        seq = whole_number(msg.param1, -1, INT32_MAX)
        reply: CommandReply
        if seq is None:
            reply = bad_param(what, 1, "item", msg.param1)
        elif not (math.isnan(msg.param2) or msg.param2 in (0, 1)):
            reply = bad_param(what, 2, "reset", msg.param2)
        elif not self.set_current(self.current_seq if seq == -1 else seq):
            reply = CommandReply(mavlink.MAV_RESULT_FAILED, (), f"{what}: no item {seq}")
        else:
            reply = CommandReply.accepted(self.mission_current())
        ack = mavlink.MAVLink_command_ack_message(
            msg.command, reply.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        out = [ack]
        if reply.text:
            out.append(statustext(mavlink.MAV_SEVERITY_WARNING, reply.text))
        return [*out, *reply.extra]

    # -- handlers ----------------------------------------------------------------------------

    def _count(self, msg: Message, now_s: float) -> list[Message]:
        partner = _source(msg)
        mtype = mission_type_of(msg)
        up = self._upload
        if up is not None and up.partner != partner:
            return [self._ack(partner, mtype, MissionResult.DENIED)]
        if msg.count > self.settings.capacity:
            self._upload = None
            return [self._ack(partner, mtype, MissionResult.NO_SPACE)]
        if msg.count == 0:
            self._upload = None
            self._store(mtype, ())
            self._finished = None
            return [self._ack(partner, mtype, MissionResult.ACCEPTED)]
        # A repeated COUNT from the same partner restarts its upload (its first request got lost).
        self._upload = _Upload(partner, mtype, msg.count)
        self._finished = None
        return self._rearm(self._upload, now_s)

    def _item(self, msg: Message, now_s: float) -> list[Message]:
        partner, mtype = _source(msg), mission_type_of(msg)
        up = self._upload
        if up is None or up.partner != partner or up.mission_type != mtype:
            if self._finished == (partner, mtype, msg.seq + 1):
                return [self._ack(partner, mtype, MissionResult.ACCEPTED)]
            return []
        if msg.seq != len(up.items):
            return []  # a duplicate, or ahead of what we asked: the pending request stands
        item = item_from_message(msg)
        verdict = check_item(item)
        if verdict != ACCEPTED:
            self._upload = None
            return [self._ack(partner, mtype, verdict)]
        up.items.append(item)
        if len(up.items) < up.count:
            return self._rearm(up, now_s)
        self._upload = None
        self._store(mtype, tuple(up.items))
        self._finished = (partner, mtype, up.count)
        return [self._ack(partner, mtype, MissionResult.ACCEPTED)]

    def _request_list(self, msg: Message, now_s: float) -> list[Message]:
        mtype = mission_type_of(msg)
        partner = _source(msg)
        return [mavlink.MAVLink_mission_count_message(
            partner[0], partner[1], len(self.stored[mtype]), int(mtype))]

    def _request_item(self, msg: Message, now_s: float) -> list[Message]:
        # Downloads need no state: every request is answered from the stored list, and a
        # deprecated MISSION_REQUEST gets a MISSION_ITEM_INT too (the spec's advice).
        mtype, partner = mission_type_of(msg), _source(msg)
        items = self.stored[mtype]
        if not 0 <= msg.seq < len(items):
            return [self._ack(partner, mtype, MissionResult.INVALID_SEQUENCE)]
        return [item_to_message(items[msg.seq], partner)]

    def _clear_all(self, msg: Message, now_s: float) -> list[Message]:
        mtype, partner = mission_type_of(msg), _source(msg)
        if self._upload is not None and self._upload.mission_type == mtype:
            self._upload = None
        self._store(mtype, ())
        return [self._ack(partner, mtype, MissionResult.ACCEPTED)]

    def _set_current_msg(self, msg: Message, now_s: float) -> list[Message]:
        # Deprecated MISSION_SET_CURRENT: answered with MISSION_CURRENT (common.xml).
        self.set_current(msg.seq)
        return [self.mission_current()]

    def _ack_in(self, msg: Message, now_s: float) -> list[Message]:
        up = self._upload
        if up is not None and up.partner == _source(msg) and msg.type != 0:
            self._upload = None  # the uploader cancelled: keep what we had
        return []

    # -- helpers -----------------------------------------------------------------------------

    def _store(self, mtype: MissionType, items: tuple[MissionItem, ...]) -> None:
        self.stored[mtype] = items
        if mtype == MissionType.MISSION:
            self.current_seq = 0
        if self._on_change is not None:
            self._on_change(mtype, items)

    def _rearm(self, up: _Upload, now_s: float) -> list[Message]:
        up.retries_left = self.settings.timing.item_retries
        up.deadline_s = now_s + self.settings.timing.item_timeout_s
        return [self._request(up)]

    @staticmethod
    def _request(up: _Upload) -> Message:
        return mavlink.MAVLink_mission_request_int_message(
            up.partner[0], up.partner[1], len(up.items), int(up.mission_type))

    @staticmethod
    def _ack(partner: tuple[int, int], mtype: MissionType, result: MissionResult) -> Message:
        return mavlink.MAVLink_mission_ack_message(partner[0], partner[1], int(result), int(mtype))


def _source(msg: Message) -> tuple[int, int]:
    return int(msg.get_srcSystem()), int(msg.get_srcComponent())


_HANDLERS: dict[str, Callable[[MissionServer, Message, float], list[Message]]] = {
    "MISSION_COUNT": MissionServer._count,
    "MISSION_ITEM_INT": MissionServer._item,
    "MISSION_ITEM": MissionServer._item,
    "MISSION_REQUEST_LIST": MissionServer._request_list,
    "MISSION_REQUEST_INT": MissionServer._request_item,
    "MISSION_REQUEST": MissionServer._request_item,
    "MISSION_CLEAR_ALL": MissionServer._clear_all,
    "MISSION_SET_CURRENT": MissionServer._set_current_msg,
    "MISSION_ACK": MissionServer._ack_in,
}
