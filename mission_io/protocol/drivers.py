"""Thin asyncio drivers that run the sans-I/O state machines on a `Link`.

The client functions raise `ProtocolError` with the result's name (`MAV_MISSION_NO_SPACE`,
`TIMEOUT`, ...) when an operation does not end in MAV_MISSION_ACCEPTED. Every wait is bounded
by the operation's own deadline (timeouts and retries per `ProtocolTiming`).
"""

from __future__ import annotations

import asyncio
import weakref
from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.errors import CommandArgumentError, CommandTimeoutError, ProtocolError
from mission_io.mission import MissionItem, MissionType
from mission_io.protocol.client import (
    ClearOperation,
    DownloadOperation,
    Operation,
    SetCurrentOperation,
    UploadOperation,
)
from mission_io.protocol.command import CommandServer
from mission_io.protocol.command_client import (
    CancelCommandOperation,
    Command,
    CommandAck,
    CommandInt,
    CommandLong,
    CommandOperation,
    CommandTiming,
)
from mission_io.protocol.common import (
    MISSION_MESSAGE_TYPES,
    Message,
    MissionResult,
    ProtocolTiming,
)
from mission_io.protocol.server import MissionServer

if TYPE_CHECKING:
    from mission_io.link import Link, Subscription

_CLIENT_TYPES = MISSION_MESSAGE_TYPES | {"COMMAND_ACK"}


async def run_operation(link: Link, op: Operation) -> MissionResult:
    """Run one client operation to its end; returns its result (never raises on a NACK).

    Messages are handled in the link's receive callback and timeouts by loop timers, so a
    request costs one event-loop iteration, not a task wake-up; the operation's own deadline
    and retry count bound the wait. An exception raised while handling a message or a timeout
    (a bug, in `op` or below) ends the wait at once and is raised here, as itself (see
    `Subscription`). With `link.settings.spin_s` > 0 the driver polls the event loop while the
    vehicle keeps answering within that time instead of blocking in it (a core stays busy for
    the length of the transfer); the default, 0, always blocks.
    """
    loop = asyncio.get_running_loop()
    finished: asyncio.Future[MissionResult] = loop.create_future()
    timer: asyncio.TimerHandle | None = None
    timer_at: float | None = None
    spin_s = link.settings.spin_s

    def after(replies: list[Message]) -> None:
        nonlocal timer, timer_at
        for msg in replies:
            link.send(msg)
        if op.result is not None:
            if not finished.done():
                finished.set_result(op.result)
            return
        # One lazy timer: a deadline that moved later (each answer moves it) leaves the armed
        # timer alone; it fires early, finds nothing due, and is armed again at the deadline.
        # (A cancel and a new timer per message cost more than the rest of the bookkeeping.)
        deadline = op.deadline_s
        if deadline is not None and (timer_at is None or deadline < timer_at):
            if timer is not None:
                timer.cancel()
            timer_at = deadline
            timer = loop.call_at(deadline, on_timer)

    def tick() -> None:
        nonlocal timer, timer_at
        timer = timer_at = None
        after(op.on_tick(loop.time()))

    last_heard = loop.time()

    def on_message(msg: Message) -> None:
        nonlocal last_heard
        if not finished.done():
            last_heard = now = loop.time()
            after(op.on_message(msg, now))

    with link.listen(_CLIENT_TYPES, on_message, source=op.target) as listener:
        on_timer = listener.guard(tick)  # a raising on_tick ends the wait like on_message
        try:
            after(op.start(loop.time()))
            while (spin_s > 0 and not finished.done()  # noqa: ASYNC110 - opt-in polling
                   and loop.time() - last_heard < spin_s):
                await asyncio.sleep(0)
            return await finished
        finally:
            if timer is not None:
                timer.cancel()


def _check(op: Operation, what: str) -> None:
    assert op.result is not None
    if op.result != MissionResult.ACCEPTED:
        detail = f" ({op.detail})" if op.detail else ""
        raise ProtocolError(op.result.label, f"{what} failed{detail}")


async def upload_mission(link: Link, target: tuple[int, int], items: Sequence[MissionItem],
                         mission_type: MissionType = MissionType.MISSION,
                         timing: ProtocolTiming = ProtocolTiming()) -> None:
    """Upload items (seq 0..n-1) to the vehicle `target` = (sysid, compid)."""
    op = UploadOperation(items, target, mission_type, timing)
    await run_operation(link, op)
    _check(op, f"upload of {len(items)} {mission_type.name.lower()} items")


async def download_mission(link: Link, target: tuple[int, int],
                           mission_type: MissionType = MissionType.MISSION,
                           timing: ProtocolTiming = ProtocolTiming()) -> list[MissionItem]:
    op = DownloadOperation(target, mission_type, timing)
    await run_operation(link, op)
    _check(op, f"download of the {mission_type.name.lower()}")
    return op.items


async def clear_mission(link: Link, target: tuple[int, int],
                        mission_type: MissionType = MissionType.MISSION,
                        timing: ProtocolTiming = ProtocolTiming()) -> None:
    op = ClearOperation(target, mission_type, timing)
    await run_operation(link, op)
    _check(op, f"clear of the {mission_type.name.lower()}")


async def set_current_item(link: Link, target: tuple[int, int], seq: int,
                           timing: ProtocolTiming = ProtocolTiming()) -> None:
    op = SetCurrentOperation(seq, target, timing)
    await run_operation(link, op)
    _check(op, f"set current item {seq}")


class ServerTimer:
    """One loop timer on a `MissionServer`'s deadline, on which its re-requests of missing
    items run; call `rearm()` after the server has handled a message, `cancel()` at the end.

    Given the `subscription` whose callback feeds the server, an exception from the timer's
    run (the server's `on_tick`, the send) is handed to that subscription's owner as one from
    the callback would be; without it, it goes to the loop's exception handler."""

    def __init__(self, link: Link, server: MissionServer, *,
                 subscription: Subscription | None = None) -> None:
        self._link = link
        self._server = server
        self._loop = asyncio.get_running_loop()
        self._handle: asyncio.TimerHandle | None = None
        self._on_deadline = self._fire if subscription is None else subscription.guard(self._fire)

    def rearm(self) -> None:
        deadline = self._server.deadline_s
        handle = self._handle
        if handle is not None:
            if deadline is not None and handle.when() <= deadline:
                return  # a later deadline: the timer fires early, finds nothing due, re-arms
            handle.cancel()
            self._handle = None
        if deadline is not None:
            self._handle = self._loop.call_at(deadline, self._on_deadline)

    def cancel(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None

    def _fire(self) -> None:
        self._handle = None
        replies = self._server.on_tick(self._loop.time())
        if replies:
            self._link.send_many(replies)
        self.rearm()


async def serve_missions(link: Link, server: MissionServer,
                         commands: CommandServer | None = None,
                         mission_current_rate_hz: float = 1.0) -> None:
    """Answer the mission (and, given `commands`, the command) protocol until cancelled.

    Streams MISSION_CURRENT at `mission_current_rate_hz` (the spec's ~1 Hz). DO_SET_MISSION_CURRENT
    goes to the mission server; every other command to `commands`. Like `run_operation`,
    messages are answered in the receive callback and re-requests run on a loop timer; an
    exception raised while answering (a bug, in `server`, `commands` or below) ends the serving
    and is raised here, as itself.
    """
    loop = asyncio.get_running_loop()
    types = set(MISSION_MESSAGE_TYPES)
    if commands is not None:
        types |= {"COMMAND_LONG", "COMMAND_INT"}

    def on_message(msg: Message) -> None:
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            replies = server.handle_command(msg)
            if replies is None:
                replies = commands.on_message(msg) if commands is not None else []
        else:
            replies = server.on_message(msg, loop.time())
        link.send_many(replies)
        timer.rearm()

    with link.listen(types, on_message) as listener:
        timer = ServerTimer(link, server, subscription=listener)
        try:
            while True:
                if mission_current_rate_hz > 0:
                    link.send(server.mission_current())
                    await asyncio.sleep(1.0 / mission_current_rate_hz)
                else:
                    await asyncio.Event().wait()  # until cancelled
        finally:
            timer.cancel()


# ------------------------------------------------------------------------------ commands

# One lock per (link, target system, target component, command id): a COMMAND_ACK names only
# the command, so two of the same in flight to one target could take each other's answer.
_COMMAND_LOCKS: weakref.WeakKeyDictionary[Link, dict[tuple[int, int, int], asyncio.Lock]] = (
    weakref.WeakKeyDictionary())


def _command_lock(link: Link, target: tuple[int, int], command: int) -> asyncio.Lock:
    locks = _COMMAND_LOCKS.setdefault(link, {})
    return locks.setdefault((target[0], target[1], command), asyncio.Lock())


async def send_command(link: Link, target: tuple[int, int], command: Command,
                       timing: CommandTiming = CommandTiming(),
                       on_progress: Callable[[int | None], None] | None = None) -> CommandAck:
    """Send `command` (a `CommandLong` or `CommandInt`) to `target` = (sysid, compid) and wait
    for its final COMMAND_ACK: resent with the confirmation counted up while unanswered,
    waited for longer while the vehicle says IN_PROGRESS (`on_progress(pct)` hears each),
    bounded by `timing` (see `command_client`).

    Returns the ACK when the result is MAV_RESULT_ACCEPTED; otherwise raises `CommandError`
    named by the result (`MAV_RESULT_DENIED`, ...; `CommandTimeoutError` for TIMEOUT), quoting
    the vehicle's STATUSTEXT heard meanwhile, which usually says why. One command id goes to
    one target at a time. If the caller is cancelled while the vehicle reports the command in
    progress, the command is cancelled on the vehicle too: COMMAND_CANCEL, retried for at most
    (retries + 1) * ack_timeout_s, before the cancellation goes on.
    """
    op = CommandOperation(command, target, timing, own_ids=(link.system_id, link.component_id),
                          on_progress=on_progress)
    texts: deque[str] = deque(maxlen=3)

    def on_text(msg: Message) -> None:
        text = msg.text
        texts.append(text.decode(errors="replace") if isinstance(text, bytes) else str(text))

    async with _command_lock(link, target, command.command):
        with link.listen(["STATUSTEXT"], on_text, source=target):
            try:
                await run_operation(link, op)
            except asyncio.CancelledError:
                if op.in_progress and not op.done:
                    await run_operation(link, CancelCommandOperation(op))
                raise
    error = op.error(tuple(texts))
    if error is not None:
        raise error
    return op.ack()


async def send_command_at(link: Link, target: tuple[int, int], command: int, lat_deg: float,
                          lon_deg: float, alt_m: float, *, frame: int, param1: float = 0.0,
                          param2: float = 0.0, param3: float = 0.0, param4: float = 0.0,
                          timing: CommandTiming = CommandTiming()) -> CommandAck:
    """`send_command` of a COMMAND_INT at a global position (degrees, metres in `frame`; a NaN
    latitude/longitude means "where the vehicle is"), e.g. MAV_CMD_DO_REPOSITION."""
    return await send_command(link, target, CommandInt.at(
        command, lat_deg, lon_deg, alt_m, frame=frame, param1=param1, param2=param2,
        param3=param3, param4=param4), timing)


async def request_message(link: Link, target: tuple[int, int], message_id: int,
                          *params: float, timing: CommandTiming = CommandTiming()) -> Message:
    """MAV_CMD_REQUEST_MESSAGE: the message `message_id` that the vehicle sends once it has
    accepted (`params` are the request's params 2-6, e.g. an index). Raises like
    `send_command`, and `CommandTimeoutError` if the message does not follow within
    (retries + 1) * ack_timeout_s."""
    msg_class = mavlink.mavlink_map.get(message_id)
    if msg_class is None or len(params) > 5:
        raise CommandArgumentError(f"cannot request message {message_id} with params {params}")
    padded = (*params, *([0.0] * (5 - len(params))))
    command = CommandLong(mavlink.MAV_CMD_REQUEST_MESSAGE, float(message_id), *padded)
    name = msg_class.msgname
    # subscribed before asking: some autopilots send the message before their ACK
    with link.subscribe([name], source=target, maxsize=1) as replies:
        await send_command(link, target, command, timing)
        try:
            async with asyncio.timeout(timing.ack_timeout_s * (timing.retries + 1)):
                return await replies.get()
        except TimeoutError:
            raise CommandTimeoutError("TIMEOUT", f"no {name} from {target[0]}/{target[1]} "
                                      "after REQUEST_MESSAGE was accepted",
                                      mavlink.MAV_CMD_REQUEST_MESSAGE) from None
