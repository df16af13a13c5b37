"""Sans-I/O mission client (the GCS / companion side): upload, download, clear, set current.

Each operation is a small state machine. Feed it with `start(now_s)`, `on_message(msg, now_s)`
and `on_tick(now_s)` (call it at `deadline_s`); each returns the messages to send. When `done`,
`result` holds the outcome and, for a download, `items` the mission.

Protocol: MAVLink Mission Protocol (mavlink.io/en/services/mission.html): upload
MISSION_COUNT -> (MISSION_REQUEST_INT n -> MISSION_ITEM_INT n)* -> MISSION_ACK; download
MISSION_REQUEST_LIST -> MISSION_COUNT -> (MISSION_REQUEST_INT n -> MISSION_ITEM_INT n)* ->
MISSION_ACK; clear MISSION_CLEAR_ALL -> MISSION_ACK. A deprecated MISSION_REQUEST is answered
with MISSION_ITEM_INT; any error ACK ends the operation.
"""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.mission import MissionItem, MissionType
from mission_io.protocol.common import (
    ACCEPTED,
    Message,
    MissionResult,
    ProtocolTiming,
    item_from_message,
    item_to_message,
    mission_type_of,
)
from mission_io.protocol.operation import Operation as Operation  # run_operation's argument

MAV_CMD_DO_SET_MISSION_CURRENT = 224


class _Operation:
    """Bookkeeping shared by every client operation: target, deadline, retries, result."""

    def __init__(self, target: tuple[int, int], mission_type: MissionType = MissionType.MISSION,
                 timing: ProtocolTiming = ProtocolTiming()) -> None:
        self.target = target
        self.mission_type = mission_type
        self._wire_type = int(mission_type)  # as sent (int() of an enum member is not free)
        self.timing = timing
        self.result: MissionResult | None = None
        self.detail = ""
        self.deadline_s: float | None = None
        self._retries_left = timing.retries
        self._last_sent: list[Message] = []

    @property
    def done(self) -> bool:
        return self.result is not None

    def _arm(self, now_s: float, timeout_s: float, sent: list[Message],
             retries: int | None = None) -> list[Message]:
        """Send `sent`, to be resent on timeout up to `retries` times; progress resets retries."""
        self._retries_left = self.timing.retries if retries is None else retries
        self._timeout_s = timeout_s
        self._last_sent = sent
        self.deadline_s = now_s + timeout_s
        return sent

    def _finish(self, result: MissionResult, detail: str = "") -> None:
        self.result = result
        self.detail = detail
        self.deadline_s = None

    def on_tick(self, now_s: float) -> list[Message]:
        if self.done or self.deadline_s is None or now_s < self.deadline_s:
            return []
        if self._retries_left <= 0:
            self._finish(MissionResult.TIMEOUT, "no answer after retries")
            return []
        self._retries_left -= 1
        self.deadline_s = now_s + self._timeout_s
        return list(self._last_sent)

    def _ours(self, msg: Message) -> bool:
        header = msg.get_header()
        return (header.srcSystem, header.srcComponent) == self.target and (
            mission_type_of(msg) == self.mission_type)

    def _ack(self, result: MissionResult) -> Message:
        return mavlink.MAVLink_mission_ack_message(
            self.target[0], self.target[1], int(result), self._wire_type)

    def _error_ack(self, msg: Message) -> bool:
        """An error ACK ends the operation early. An ACCEPTED one cannot be an answer to a
        download (the client sends the final ACK), so it is a stale duplicate: ignored."""
        if msg.get_type() != "MISSION_ACK" or msg.type == ACCEPTED:
            return False
        self._finish(MissionResult.from_wire(msg.type), "the vehicle ended the transfer")
        return True


class UploadOperation(_Operation):
    """Upload `items` (seq 0..n-1, all of one mission type)."""

    def __init__(self, items: Sequence[MissionItem], target: tuple[int, int],
                 mission_type: MissionType = MissionType.MISSION,
                 timing: ProtocolTiming = ProtocolTiming()) -> None:
        super().__init__(target, mission_type, timing)
        for n, item in enumerate(items):
            if item.seq != n or item.mission_type != mission_type:
                raise ValueError(f"item {n}: seq {item.seq} / type {item.mission_type.name}")
        # Encode every item once up front: a bad item fails before anything is sent.
        self._messages = [item_to_message(item, target) for item in items]
        self.count = len(items)
        self.highest_requested = -1

    def start(self, now_s: float) -> list[Message]:
        count = mavlink.MAVLink_mission_count_message(
            self.target[0], self.target[1], self.count, self._wire_type)
        return self._arm(now_s, self.timing.default_timeout_s, [count])

    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        if self.result is not None or not self._ours(msg):
            return []
        kind = msg.get_type()
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = msg.seq
            if not 0 <= seq < self.count:
                self._finish(MissionResult.INVALID_SEQUENCE, f"vehicle asked for item {seq}")
                return [self._ack(MissionResult.INVALID_SEQUENCE)]
            if seq > self.highest_requested:
                self.highest_requested = seq
            # The vehicle re-requests what it misses (MAVSDK never resends on its own either);
            # we still resend the last item if the vehicle goes quiet, in case its ACK was lost.
            return self._arm(now_s, self.timing.default_timeout_s, [self._messages[seq]])
        if kind == "MISSION_ACK":
            result = MissionResult.from_wire(msg.type)
            if result != ACCEPTED:
                self._finish(result, "the vehicle refused the mission")
            elif self.highest_requested == self.count - 1:
                self._finish(result)
            # else: an ACCEPTED before the last item was asked for is a late duplicate of an
            # earlier transfer's ACK (seen through a reordering link): not ours, ignore it.
        return []


class DownloadOperation(_Operation):
    """Download the vehicle's list of one mission type."""

    def __init__(self, target: tuple[int, int],
                 mission_type: MissionType = MissionType.MISSION,
                 timing: ProtocolTiming = ProtocolTiming()) -> None:
        super().__init__(target, mission_type, timing)
        self.count: int | None = None
        self._received: list[Message] = []  # MISSION_ITEM(_INT) n at index n
        self._items: list[MissionItem] = []

    @property
    def items(self) -> list[MissionItem]:
        """The items received so far, in order. Converted from the messages when asked, not
        as each arrives: the next request goes out sooner."""
        done = len(self._items)
        if done < len(self._received):
            self._items.extend(item_from_message(msg) for msg in self._received[done:])
        return self._items

    def start(self, now_s: float) -> list[Message]:
        request = mavlink.MAVLink_mission_request_list_message(
            self.target[0], self.target[1], self._wire_type)
        return self._arm(now_s, self.timing.default_timeout_s, [request])

    def _request_next(self, now_s: float) -> list[Message]:
        assert self.count is not None
        received = len(self._received)
        if received == self.count:
            self._finish(ACCEPTED)
            return [self._ack(ACCEPTED)]
        request = mavlink.MAVLink_mission_request_int_message(
            self.target[0], self.target[1], received, self._wire_type)
        return self._arm(now_s, self.timing.item_timeout_s, [request], self.timing.item_retries)

    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        if self.result is not None or not self._ours(msg):
            return []
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            if self.count is None:
                self.count = msg.count
                return self._request_next(now_s)
            return []  # a duplicate COUNT (our REQUEST_LIST was resent)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if self.count is not None and msg.seq == len(self._received):
                self._received.append(msg)
                return self._request_next(now_s)
            return []  # duplicate or out of order: the pending request stands
        self._error_ack(msg)
        return []


class ClearOperation(_Operation):
    """MISSION_CLEAR_ALL for one mission type."""

    def start(self, now_s: float) -> list[Message]:
        clear = mavlink.MAVLink_mission_clear_all_message(
            self.target[0], self.target[1], self._wire_type)
        return self._arm(now_s, self.timing.default_timeout_s, [clear])

    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        if not self.done and self._ours(msg) and msg.get_type() == "MISSION_ACK":
            self._finish(MissionResult.from_wire(msg.type))
        return []


class SetCurrentOperation(_Operation):
    """MAV_CMD_DO_SET_MISSION_CURRENT (which supersedes MISSION_SET_CURRENT), answered by
    COMMAND_ACK; done when the vehicle accepts it."""

    def __init__(self, seq: int, target: tuple[int, int],
                 timing: ProtocolTiming = ProtocolTiming()) -> None:
        super().__init__(target, MissionType.MISSION, timing)
        self.seq = seq
        self._confirmation = 0

    def _command(self) -> Message:
        return mavlink.MAVLink_command_long_message(
            self.target[0], self.target[1], MAV_CMD_DO_SET_MISSION_CURRENT,
            self._confirmation, float(self.seq), 0, 0, 0, 0, 0, 0)

    def start(self, now_s: float) -> list[Message]:
        return self._arm(now_s, self.timing.default_timeout_s, [self._command()])

    def on_tick(self, now_s: float) -> list[Message]:
        out = super().on_tick(now_s)
        if out:  # a resent COMMAND_LONG counts up its confirmation field (common.xml)
            self._confirmation = min(self._confirmation + 1, 255)
            self._last_sent = [self._command()]
            out = list(self._last_sent)
        return out

    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        if self.done or (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
            return []
        if msg.get_type() == "COMMAND_ACK" and msg.command == MAV_CMD_DO_SET_MISSION_CURRENT:
            if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                self.deadline_s = now_s + self.timing.default_timeout_s
            elif msg.result == mavlink.MAV_RESULT_ACCEPTED:
                self._finish(MissionResult.ACCEPTED)
            else:
                self._finish(MissionResult.DENIED, f"COMMAND_ACK result {msg.result}")
        return []

