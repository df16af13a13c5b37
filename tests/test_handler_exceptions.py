"""An exception raised in a link callback reaches whoever awaits: the listener's owner, the
protocol drivers (`run_operation`, `serve_missions`, `ServerTimer`) and TaskGroups.

Every protocol deadline here is seconds long, so an operation that lost the exception and
waited for its timeout instead would take far longer than the bound the tests allow.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.link import Heartbeat, Link, LinkSettings, open_link
from mission_io.mission import MissionItem
from mission_io.protocol import (
    CommandServer,
    DownloadOperation,
    MissionServer,
    ProtocolTiming,
    ServerSettings,
    UploadOperation,
    run_operation,
    serve_missions,
)
from mission_io.protocol.common import Message
from mission_io.protocol.drivers import ServerTimer

PROMPT_S = 1.0  # the exception must surface within this of being raised
SLOW = ProtocolTiming(item_timeout_s=3.0, default_timeout_s=3.0, retries=1, item_retries=1)
VEHICLE_SETTINGS = LinkSettings(system_id=1, component_id=1,
                                heartbeat=Heartbeat(mav_type=mavlink2.MAV_TYPE_GROUND_ROVER))
QUIET_GCS = LinkSettings(heartbeat_rate_hz=0.0)
TARGET = (1, 1)


class Boom(Exception):
    """The bug a handler has."""

    def __init__(self) -> None:
        super().__init__("boom")
        self.raised_at_s = time.monotonic()


async def wait_to_be_stopped() -> None:
    """What an owner does while its callbacks work: wait (bounded, so a lost exception fails
    the test with TimeoutError instead of hanging it)."""
    async with asyncio.timeout(10):
        await asyncio.Event().wait()


def prompt(error: BaseException) -> bool:
    assert isinstance(error, Boom)
    return time.monotonic() - error.raised_at_s < PROMPT_S


def items(n: int) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=3, command=16, x=44.6 + i * 1e-5, y=7.9, z=30.0)
            for i in range(n)]


@contextlib.asynccontextmanager
async def served(server: MissionServer) -> AsyncIterator[Link]:
    """A vehicle answering with `server` on a loopback port, and a GCS link to it."""
    async with open_link("udpin:127.0.0.1:0", VEHICLE_SETTINGS) as vehicle:
        assert vehicle.local_address is not None
        async with asyncio.TaskGroup() as group:
            serving = group.create_task(serve_missions(vehicle, server))
            async with open_link(f"udpout:127.0.0.1:{vehicle.local_address[1]}") as gcs:
                await gcs.wait_heartbeat(TARGET, timeout_s=5)
                yield gcs
            serving.cancel()


@contextlib.asynccontextmanager
async def raw_gcs(vehicle: Link) -> AsyncIterator[Link]:
    """A quiet GCS link to `vehicle`, heard by it before the body runs."""
    assert vehicle.local_address is not None
    async with open_link(f"udpout:127.0.0.1:{vehicle.local_address[1]}", QUIET_GCS) as gcs:
        gcs.send(gcs.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, 0, 0, 0, 0))
        await vehicle.wait_heartbeat((255, 190), timeout_s=5)
        yield gcs


# --------------------------------------------------------------------------- the link itself


async def test_a_raising_listener_ends_its_owners_wait_with_that_exception() -> None:
    calls: list[int] = []

    def handler(msg: Message) -> None:
        calls.append(msg.value)
        raise Boom

    async with open_link("udpin:127.0.0.1:0", VEHICLE_SETTINGS) as vehicle, \
            raw_gcs(vehicle) as gcs:
        with vehicle.subscribe(["NAMED_VALUE_INT"]) as witness:
            with pytest.raises(Boom) as info, \
                    vehicle.listen(["NAMED_VALUE_INT"], handler) as listener:
                gcs.send(gcs.mav.named_value_int_encode(0, b"n", 1))
                gcs.send(gcs.mav.named_value_int_encode(0, b"n", 2))
                await wait_to_be_stopped()  # ended by the handler's error
            assert prompt(info.value)
            assert listener.closed and listener.error is info.value
            assert calls == [1]  # closed at the first error: the second message is not handled
            async with asyncio.timeout(5):  # other subscribers still got both messages
                assert [(await witness.get()).value for _ in range(2)] == [1, 2]


async def test_a_guarded_timer_callback_ends_its_owners_wait_with_that_exception() -> None:
    def tick() -> None:
        raise Boom

    loop = asyncio.get_running_loop()
    async with open_link("udpin:127.0.0.1:0", VEHICLE_SETTINGS) as vehicle:
        with pytest.raises(Boom) as info, \
                vehicle.listen(["MISSION_COUNT"], lambda msg: None) as listener:
            loop.call_later(0.01, listener.guard(tick))
            await wait_to_be_stopped()
        assert prompt(info.value) and listener.closed


async def test_a_raising_listener_in_a_task_reaches_its_task_group() -> None:
    async def listen_forever(link: Link) -> None:
        def handler(msg: Message) -> None:
            raise Boom

        with link.listen(["NAMED_VALUE_INT"], handler):
            await wait_to_be_stopped()

    async with open_link("udpin:127.0.0.1:0", VEHICLE_SETTINGS) as vehicle, \
            raw_gcs(vehicle) as gcs:
        with pytest.raises(ExceptionGroup) as info:
            async with asyncio.TaskGroup() as group:
                group.create_task(listen_forever(vehicle))
                await asyncio.sleep(0)  # the task subscribes
                gcs.send(gcs.mav.named_value_int_encode(0, b"n", 1))
                await wait_to_be_stopped()  # cancelled by the group when its task fails
        (error,) = info.value.exceptions
        assert prompt(error)


async def test_an_unowned_listener_reports_to_the_loop_exception_handler() -> None:
    loop = asyncio.get_running_loop()
    reported: asyncio.Future[dict[str, Any]] = loop.create_future()

    def handler(msg: Message) -> None:
        raise Boom

    loop.set_exception_handler(lambda _loop, context: reported.set_result(context))
    try:
        async with open_link("udpin:127.0.0.1:0", VEHICLE_SETTINGS) as vehicle, \
                raw_gcs(vehicle) as gcs:
            listener = vehicle.listen(["NAMED_VALUE_INT"], handler)  # no `with`: no owner
            gcs.send(gcs.mav.named_value_int_encode(0, b"n", 1))
            async with asyncio.timeout(5):
                context = await reported
            assert context["exception"] is listener.error
            assert isinstance(listener.error, Boom) and listener.closed
    finally:
        loop.set_exception_handler(None)


# --------------------------------------------------------------------------- the client driver


class FailingDownload(DownloadOperation):
    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        if msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 3:
            raise Boom
        return super().on_message(msg, now_s)


class FailingUpload(UploadOperation):
    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        if msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 3:
            raise Boom
        return super().on_message(msg, now_s)


class FailingTick(UploadOperation):
    def on_tick(self, now_s: float) -> list[Message]:
        raise Boom


@pytest.mark.parametrize("kind", ["download", "upload"])
async def test_run_operation_raises_what_on_message_raised(kind: str) -> None:
    server = MissionServer(ServerSettings(timing=SLOW))
    async with served(server) as gcs:
        op: DownloadOperation | UploadOperation
        if kind == "download":
            await run_operation(gcs, UploadOperation(items(8), TARGET, timing=SLOW))
            op = FailingDownload(TARGET, timing=SLOW)
        else:
            op = FailingUpload(items(8), TARGET, timing=SLOW)
        with pytest.raises(Boom) as info:
            await run_operation(gcs, op)
        assert prompt(info.value)
        assert op.result is None  # it never came to an end of its own, TIMEOUT included


async def test_run_operation_raises_what_on_tick_raised() -> None:
    # nobody answers: the first deadline fires on_tick (0.1 s), which raises; without the
    # exception the operation would retry for 20 x 0.1 s and end in TIMEOUT
    async with open_link("udpout:127.0.0.1:9", QUIET_GCS) as gcs:
        timing = ProtocolTiming(default_timeout_s=0.1, retries=20)
        with pytest.raises(Boom) as info:
            await run_operation(gcs, FailingTick(items(2), TARGET, timing=timing))
        assert prompt(info.value)


# --------------------------------------------------------------------------- the server driver


class FailingServer(MissionServer):
    def __init__(self, *, on_message: bool = False, on_tick: bool = False) -> None:
        super().__init__(ServerSettings(timing=ProtocolTiming(item_timeout_s=0.05)))
        self._fail_on_message = on_message
        self._fail_on_tick = on_tick

    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        if self._fail_on_message:
            raise Boom
        return super().on_message(msg, now_s)

    def on_tick(self, now_s: float) -> list[Message]:
        if self._fail_on_tick and self.deadline_s is not None and now_s >= self.deadline_s:
            raise Boom
        return super().on_tick(now_s)


class FailingCommands(CommandServer):
    def on_message(self, msg: Message) -> list[Message]:
        raise Boom


async def serving_raises(server: MissionServer, commands: CommandServer | None,
                         first_message: Any) -> BaseException:
    """Serve on a loopback link, send `first_message(gcs)` to it; what serve_missions raised
    (through its TaskGroup)."""
    async with open_link("udpin:127.0.0.1:0", VEHICLE_SETTINGS) as vehicle, \
            raw_gcs(vehicle) as gcs:
        with pytest.raises(ExceptionGroup) as info:
            async with asyncio.TaskGroup() as group:
                group.create_task(serve_missions(vehicle, server, commands))
                await asyncio.sleep(0)  # it subscribes
                gcs.send(first_message(gcs))
                await wait_to_be_stopped()  # cancelled by the group when serving fails
        (error,) = info.value.exceptions
        return error


def mission_count(gcs: Link) -> Any:
    return gcs.mav.mission_count_encode(*TARGET, 3, 0)


async def test_serve_missions_raises_what_the_mission_server_raised() -> None:
    error = await serving_raises(FailingServer(on_message=True), None, mission_count)
    assert prompt(error)


async def test_serve_missions_raises_what_a_command_handler_raised() -> None:
    def arm(gcs: Link) -> Any:
        return gcs.mav.command_long_encode(*TARGET, 400, 0, 1, 0, 0, 0, 0, 0, 0)

    error = await serving_raises(MissionServer(), FailingCommands(), arm)
    assert prompt(error)


async def test_serve_missions_raises_what_its_re_request_timer_raised() -> None:
    # MISSION_COUNT opens an upload; the GCS then stays silent, so the server's re-request
    # timer (50 ms) runs on_tick, which raises
    error = await serving_raises(FailingServer(on_tick=True), None, mission_count)
    assert prompt(error)


async def test_a_server_timer_without_a_subscription_reports_to_the_loop() -> None:
    loop = asyncio.get_running_loop()
    reported: asyncio.Future[dict[str, Any]] = loop.create_future()
    loop.set_exception_handler(lambda _loop, context: reported.set_result(context))
    try:
        async with open_link("udpin:127.0.0.1:0", VEHICLE_SETTINGS) as vehicle, \
                raw_gcs(vehicle) as gcs:
            server = FailingServer(on_tick=True)
            timer = ServerTimer(vehicle, server)
            with vehicle.subscribe(["MISSION_COUNT"]) as counts:
                gcs.send(mission_count(gcs))
                async with asyncio.timeout(5):
                    server.on_message(await counts.get(), loop.time())
            timer.rearm()
            async with asyncio.timeout(5):
                context = await reported
            assert isinstance(context["exception"], Boom)
    finally:
        loop.set_exception_handler(None)
