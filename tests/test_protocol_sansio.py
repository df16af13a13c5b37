"""The mission protocol state machines against each other, on a simulated lossy wire.

Messages are packed and parsed by pymavlink on the way (so source ids and float32 rounding are
real), time is simulated, and loss is drawn from a seeded generator: deterministic and fast.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from typing import Any, Protocol

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.mission import MissionItem, MissionType
from mission_io.protocol import (
    ClearOperation,
    DownloadOperation,
    MissionResult,
    MissionServer,
    ServerSettings,
    SetCurrentOperation,
    UploadOperation,
)
from mission_io.protocol.client import Operation
from mission_io.protocol.common import Message, item_to_message

GCS = (255, 190)
VEHICLE = (1, 1)


def make_items(n: int, mission_type: MissionType = MissionType.MISSION) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=3, command=16, param1=float(i % 5), x=44.615 + i * 1e-5,
                        y=7.9244 + i * 2e-5, z=30.0 + i, mission_type=mission_type)
            for i in range(n)]


class Wire:
    """Both ends' codecs plus a seeded lossy channel and a simulated clock."""

    def __init__(self, loss: float = 0.0, seed: int = 0, max_burst: int | None = None) -> None:
        self.gcs = mavlink.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
        self.vehicle = mavlink.MAVLink(None, srcSystem=VEHICLE[0], srcComponent=VEHICLE[1])
        self.rng = random.Random(seed)
        self.loss = loss
        self.max_burst = max_burst  # at most this many losses in a row in one direction
        self._burst: dict[int, int] = {}
        self.now_s = 0.0
        self.sent = 0

    def carry(self, msgs: list[Any], sender: mavlink.MAVLink,
              receiver: mavlink.MAVLink) -> list[Any]:
        out: list[Any] = []
        for msg in msgs:
            self.sent += 1
            data = msg.pack(sender)
            burst = self._burst.get(id(sender), 0)
            if self.rng.random() < self.loss and (self.max_burst is None
                                                  or burst < self.max_burst):
                self._burst[id(sender)] = burst + 1
                continue
            self._burst[id(sender)] = 0
            out.extend(receiver.parse_buffer(data) or [])
        return out


class VehicleSide(Protocol):
    """What `run` drives on the vehicle's end: a MissionServer, or a command handler."""

    @property
    def deadline_s(self) -> float | None: ...

    def on_message(self, msg: Message, now_s: float) -> list[Message]: ...

    def on_tick(self, now_s: float) -> list[Message]: ...


def run(op: Operation, server: VehicleSide, wire: Wire, max_steps: int = 200_000) -> MissionResult:
    to_vehicle = wire.carry(op.start(wire.now_s), wire.gcs, wire.vehicle)
    to_gcs: list = []
    for _ in range(max_steps):
        for msg in to_vehicle:
            to_gcs += wire.carry(server.on_message(msg, wire.now_s), wire.vehicle, wire.gcs)
        to_vehicle = []
        for msg in to_gcs:
            to_vehicle += wire.carry(op.on_message(msg, wire.now_s), wire.gcs, wire.vehicle)
        to_gcs = []
        if op.result is not None:
            # deliver what is still in flight (e.g. the final ACK of a download)
            for msg in to_vehicle:
                server.on_message(msg, wire.now_s)
            return op.result
        if not to_vehicle:
            # nothing in flight: jump the clock to the next deadline of either side
            deadlines = [d for d in (op.deadline_s, server.deadline_s) if d is not None]
            wire.now_s = max(wire.now_s, min(deadlines)) if deadlines else wire.now_s + 1.0
            to_vehicle = wire.carry(op.on_tick(wire.now_s), wire.gcs, wire.vehicle)
            to_gcs = wire.carry(server.on_tick(wire.now_s), wire.vehicle, wire.gcs)
    raise AssertionError("operation never finished")


def wire_form(items: list[MissionItem]) -> list[MissionItem]:
    return [it.on_wire() for it in items]


def test_upload_then_download_returns_the_same_items() -> None:
    server, wire = MissionServer(), Wire()
    items = make_items(50)
    assert run(UploadOperation(items, VEHICLE), server, wire) == MissionResult.ACCEPTED
    assert list(server.stored[MissionType.MISSION]) == wire_form(items)
    down = DownloadOperation(VEHICLE)
    assert run(down, server, wire) == MissionResult.ACCEPTED
    assert down.items == wire_form(items)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_300_items_through_20_percent_loss_each_way(seed: int) -> None:
    server, wire = MissionServer(), Wire(loss=0.2, seed=seed)
    items = make_items(300)
    assert run(UploadOperation(items, VEHICLE), server, wire) == MissionResult.ACCEPTED
    assert list(server.stored[MissionType.MISSION]) == wire_form(items)
    down = DownloadOperation(VEHICLE)
    assert run(down, server, wire) == MissionResult.ACCEPTED
    assert down.items == wire_form(items)


def test_too_many_items_is_no_space_and_keeps_the_stored_mission() -> None:
    server, wire = MissionServer(ServerSettings(capacity=10)), Wire()
    assert run(UploadOperation(make_items(5), VEHICLE), server, wire) == MissionResult.ACCEPTED
    before = server.stored[MissionType.MISSION]
    op = UploadOperation(make_items(11), VEHICLE)
    assert run(op, server, wire) == MissionResult.NO_SPACE
    assert op.result is not None
    assert op.result.label == "MAV_MISSION_NO_SPACE"
    assert server.stored[MissionType.MISSION] == before


def test_an_unsupported_item_aborts_the_upload_atomically() -> None:
    server, wire = MissionServer(), Wire()
    run(UploadOperation(make_items(4), VEHICLE), server, wire)
    before = server.stored[MissionType.MISSION]
    bad = make_items(6)
    bad[3] = replace(bad[3], command=9999)
    assert run(UploadOperation(bad, VEHICLE), server, wire) == MissionResult.UNSUPPORTED
    assert server.stored[MissionType.MISSION] == before


def test_nan_latitude_is_invalid_param5() -> None:
    bad = make_items(3)
    bad[1] = replace(bad[1], x=math.nan)
    # NaN cannot be sent as an int32: the client refuses before sending anything.
    with pytest.raises(ValueError):
        UploadOperation(bad, VEHICLE)


def test_silent_vehicle_times_out_after_the_retries() -> None:
    wire = Wire(loss=1.0)
    op = UploadOperation(make_items(3), VEHICLE)
    assert run(op, MissionServer(), wire) == MissionResult.TIMEOUT
    # 1 COUNT + 5 retries at 1.5 s: the spec's recommendation
    assert wire.sent == 6
    assert wire.now_s == pytest.approx(6 * 1.5)


def test_fence_rally_and_mission_are_stored_separately() -> None:
    server, wire = MissionServer(), Wire()
    fence = [replace(it, command=5001, param1=4) for it in make_items(4, MissionType.FENCE)]
    rally = [replace(it, command=5100) for it in make_items(2, MissionType.RALLY)]
    for items, mtype in ((make_items(7), MissionType.MISSION), (fence, MissionType.FENCE),
                         (rally, MissionType.RALLY)):
        assert run(UploadOperation(items, VEHICLE, mtype), server, wire) == MissionResult.ACCEPTED
    assert [len(server.stored[t]) for t in MissionType] == [7, 4, 2]
    down = DownloadOperation(VEHICLE, MissionType.FENCE)
    assert run(down, server, wire) == MissionResult.ACCEPTED
    assert down.items == wire_form(fence)
    assert run(ClearOperation(VEHICLE, MissionType.FENCE), server, wire) == MissionResult.ACCEPTED
    assert [len(server.stored[t]) for t in MissionType] == [7, 0, 2]


def test_upload_of_zero_items_clears() -> None:
    server, wire = MissionServer(), Wire()
    run(UploadOperation(make_items(3), VEHICLE), server, wire)
    assert run(UploadOperation([], VEHICLE), server, wire) == MissionResult.ACCEPTED
    assert server.stored[MissionType.MISSION] == ()


def test_second_uploader_is_denied_while_a_transfer_is_open() -> None:
    server = MissionServer()
    other = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    first = vehicle.parse_buffer(
        mavlink.MAVLink_mission_count_message(1, 1, 5, 0).pack(
            mavlink.MAVLink(None, srcSystem=255, srcComponent=190)))[0]
    assert server.on_message(first, 0.0)[0].get_type() == "MISSION_REQUEST_INT"
    second = vehicle.parse_buffer(mavlink.MAVLink_mission_count_message(1, 1, 3, 0).pack(other))[0]
    (ack,) = server.on_message(second, 0.1)
    assert ack.get_type() == "MISSION_ACK" and ack.type == MissionResult.DENIED


def test_legacy_mission_request_is_answered_with_item_int() -> None:
    server, wire = MissionServer(), Wire()
    run(UploadOperation(make_items(3), VEHICLE), server, wire)
    (request,) = wire.carry([mavlink.MAVLink_mission_request_message(1, 1, 2, 0)], wire.gcs,
                            wire.vehicle)
    (reply,) = server.on_message(request, 0.0)
    assert reply.get_type() == "MISSION_ITEM_INT" and reply.seq == 2


def test_request_beyond_the_list_is_invalid_sequence() -> None:
    server, wire = MissionServer(), Wire()
    run(UploadOperation(make_items(3), VEHICLE), server, wire)
    (request,) = wire.carry([mavlink.MAVLink_mission_request_int_message(1, 1, 7, 0)], wire.gcs,
                            wire.vehicle)
    (reply,) = server.on_message(request, 0.0)
    assert reply.get_type() == "MISSION_ACK" and reply.type == MissionResult.INVALID_SEQUENCE


def test_download_ends_on_an_error_ack() -> None:
    op = DownloadOperation(VEHICLE)
    wire = Wire()
    op.start(0.0)
    (ack,) = wire.carry([mavlink.MAVLink_mission_ack_message(255, 190, 14, 0)], wire.vehicle,
                        wire.gcs)
    op.on_message(ack, 0.1)
    assert op.result == MissionResult.DENIED


def test_set_current() -> None:
    server, wire = MissionServer(), Wire()
    run(UploadOperation(make_items(5), VEHICLE), server, wire)

    class CommandSide:
        deadline_s = None

        def on_message(self, msg: Message, now_s: float) -> list[Message]:
            return server.handle_command(msg) or []

        def on_tick(self, now_s: float) -> list[Message]:
            return []

    assert run(SetCurrentOperation(3, VEHICLE), CommandSide(), wire) == MissionResult.ACCEPTED
    assert server.current_seq == 3
    assert run(SetCurrentOperation(9, VEHICLE), CommandSide(), wire) == MissionResult.DENIED
    assert server.current_seq == 3


def test_lost_final_ack_is_repeated_when_the_last_item_comes_again() -> None:
    server, wire = MissionServer(), Wire()
    items = make_items(2)
    run(UploadOperation(items, VEHICLE), server, wire)
    (again,) = wire.carry([item_to_message(items[1], VEHICLE)], wire.gcs, wire.vehicle)
    (ack,) = server.on_message(again, 5.0)
    assert ack.get_type() == "MISSION_ACK" and ack.type == MissionResult.ACCEPTED


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 40), loss=st.floats(0.0, 0.5), seed=st.integers(0, 2**32 - 1))
def test_property_transfers_complete_when_no_two_losses_in_a_row(n: int, loss: float,
                                                                 seed: int) -> None:
    # Never two losses in a row in one direction: then every stage's retries are enough (a
    # COUNT or REQUEST_LIST gets 6 tries, each item 21), so every transfer must complete.
    server, wire = MissionServer(), Wire(loss=loss, seed=seed, max_burst=1)
    items = make_items(n)
    assert run(UploadOperation(items, VEHICLE), server, wire) == MissionResult.ACCEPTED
    assert list(server.stored[MissionType.MISSION]) == wire_form(items)
    down = DownloadOperation(VEHICLE)
    assert run(down, server, wire) == MissionResult.ACCEPTED
    assert down.items == wire_form(items)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 40), loss=st.floats(0.0, 0.6), seed=st.integers(0, 2**32 - 1))
def test_property_transfers_under_any_loss_end_right_or_in_timeout(n: int, loss: float,
                                                                   seed: int) -> None:
    # Unbounded loss may exhaust the retries of either side; then the result says so and
    # nothing is half done: the vehicle holds the old mission or the whole new one (only if
    # its final ACK was what got lost), and a download got the stored items or a prefix.
    server, wire = MissionServer(), Wire(loss=loss, seed=seed)
    old, items = wire_form(make_items(3)), make_items(n)
    server.stored[MissionType.MISSION] = tuple(old)
    up = run(UploadOperation(items, VEHICLE), server, wire)
    stored = list(server.stored[MissionType.MISSION])
    possible = {MissionResult.ACCEPTED: [wire_form(items)],
                MissionResult.TIMEOUT: [old, wire_form(items)],  # our retries ran out
                MissionResult.OPERATION_CANCELLED: [old]}  # the vehicle's ran out
    assert up in possible, up
    assert stored in possible[up]
    down = DownloadOperation(VEHICLE)
    down_result = run(down, server, wire)
    assert down_result in (MissionResult.ACCEPTED, MissionResult.TIMEOUT)
    assert down.items == (stored if down_result == MissionResult.ACCEPTED
                          else stored[:len(down.items)])
