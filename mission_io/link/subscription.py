"""Subscriptions: bounded queues of received messages (or callbacks) for one type set and one
source."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
from collections.abc import AsyncIterator, Callable
from types import TracebackType
from typing import TYPE_CHECKING, Any, Literal, ParamSpec

from mission_io.errors import LinkError
from mission_io.link.codec import MAVLinkMessage

if TYPE_CHECKING:
    from mission_io.link.link import Link

OverflowPolicy = Literal["drop_oldest", "drop_newest"]
_P = ParamSpec("_P")


class Subscription:
    """A bounded queue of received messages matching a type set and a source.

    When full, policy ``"drop_oldest"`` (default; telemetry keeps the latest) discards the oldest
    queued message, ``"drop_newest"`` discards the arriving one; either way `dropped` (and the
    link's `stats.queue_drops`) counts it. Use as a context manager (unsubscribes on exit), then
    `await get()`, `get_nowait()` or ``async for msg in sub``. When the link or the subscription
    closes, queued messages are still handed out, then `get()` raises `LinkError` and iteration
    stops.

    A listening subscription (`Link.listen`) calls its callback instead of queueing. If the
    callback raises, the exception is not lost in the event loop: the subscription keeps it
    (`error`), closes (no further calls), and hands it to its owner, the task that entered it
    as a context manager: that task is cancelled at the await it is blocked in, and leaving the
    ``with`` block raises the callback's own exception instead of the CancelledError (the
    conversion `asyncio.timeout` makes for TimeoutError). So ``with link.listen(...):``
    around an ``await`` ends with the handler's exception one loop iteration after it was raised,
    and a task of a TaskGroup hands it to its group. `guard(fn)` gives loop timers and other
    callbacks of the same owner the same treatment. A subscription not entered with ``with``
    has no owner: the exception goes to the loop's exception handler, as before, and `error`.
    """

    def __init__(
        self,
        link: Link,
        types: frozenset[str] | None,
        source: tuple[int, int] | None,
        maxsize: int,
        policy: OverflowPolicy,
        callback: Callable[[MAVLinkMessage], None] | None = None,
    ) -> None:
        self.types = types
        self.source = source
        self.maxsize = maxsize
        self.policy = policy
        self.callback = callback
        self.dropped = 0
        self._link = link
        self._queue: collections.deque[MAVLinkMessage] = collections.deque()
        self._waiters: list[asyncio.Future[None]] = []
        self._closed = False
        self.error: Exception | None = None  # the first exception a callback of ours raised
        self._owner: asyncio.Task[Any] | None = None
        self._cancelled_owner = False  # we asked the owner to stop; undone on exit
        self._delivered = False  # the owner has seen `error` raised

    def _offer(self, msg: MAVLinkMessage, src_system: int, src_component: int) -> None:
        source = self.source
        if source is not None and (
            (source[0] != 0 and source[0] != src_system)
            or (source[1] != 0 and source[1] != src_component)
        ):
            return
        if self.callback is not None:
            if not self._closed:
                try:
                    self.callback(msg)
                except Exception as exc:
                    self._fail(exc)
            return
        queue = self._queue
        if len(queue) >= self.maxsize:
            self.dropped += 1
            self._link._stats.queue_drops += 1
            if self.policy == "drop_newest":
                return
            queue.popleft()
        queue.append(msg)
        if self._waiters:
            self._wake()

    def guard(self, fn: Callable[_P, None]) -> Callable[_P, None]:
        """`fn`, wrapped so that an exception it raises is handled like one from this
        subscription's callback (kept, the subscription closed, handed to the owner). For loop
        timers and other callbacks that serve the same owner, e.g. a protocol's retry timer."""

        @functools.wraps(fn)
        def guarded(*args: _P.args, **kwargs: _P.kwargs) -> None:
            try:
                fn(*args, **kwargs)
            except Exception as exc:
                self._fail(exc)

        return guarded

    def _fail(self, exc: Exception) -> None:
        first = self.error is None
        if first:
            self.error = exc
        self.close()
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:  # called by hand, outside the loop: the caller's own code
            raise exc from None
        owner = self._owner
        if owner is not None and owner is asyncio.current_task():
            self._delivered = True
            raise exc  # raised in the owner's own code: it propagates there by itself
        if owner is not None:
            if not self._cancelled_owner:
                self._cancelled_owner = True
                owner.cancel(f"a callback of {self!r} raised {exc!r}")
        elif first:  # nobody to hand it to: report it as asyncio would
            loop.call_exception_handler({
                "message": f"unhandled exception in a callback of {self!r}",
                "exception": exc,
            })

    def _wake(self) -> None:
        # Wake every getter; each re-checks the queue (robust to a getter cancelled meanwhile).
        for waiter in self._waiters:
            if not waiter.done():
                waiter.set_result(None)
        self._waiters.clear()

    def _close(self) -> None:
        self._closed = True
        self._wake()

    @property
    def closed(self) -> bool:
        return self._closed

    def qsize(self) -> int:
        return len(self._queue)

    def __len__(self) -> int:
        return len(self._queue)

    def get_nowait(self) -> MAVLinkMessage:
        """The oldest queued message; `asyncio.QueueEmpty` if none (`LinkError` if closed)."""
        if self._queue:
            return self._queue.popleft()
        if self._closed:
            raise LinkError(f"subscription closed on {self._link.endpoint}")
        raise asyncio.QueueEmpty

    def drain(self) -> list[MAVLinkMessage]:
        """Every queued message, oldest first, leaving the queue empty."""
        items = list(self._queue)
        self._queue.clear()
        return items

    async def get(self) -> MAVLinkMessage:
        """Wait for the next message (put a deadline around it: `asyncio.timeout`)."""
        while not self._queue:
            if self._closed:
                raise LinkError(f"subscription closed on {self._link.endpoint}")
            waiter = asyncio.get_running_loop().create_future()
            self._waiters.append(waiter)
            try:
                await waiter
            finally:
                if not waiter.done():
                    waiter.cancel()
                with contextlib.suppress(ValueError):
                    self._waiters.remove(waiter)
        return self._queue.popleft()

    def __aiter__(self) -> AsyncIterator[MAVLinkMessage]:
        return self

    async def __anext__(self) -> MAVLinkMessage:
        if self._closed and not self._queue:
            raise StopAsyncIteration
        try:
            return await self.get()
        except LinkError:
            raise StopAsyncIteration from None

    def close(self) -> None:
        """Unsubscribe; idempotent."""
        self._link._unsubscribe(self)

    def __enter__(self) -> Subscription:
        try:
            self._owner = asyncio.current_task()
        except RuntimeError:  # outside the event loop: nobody to hand a callback's error to
            self._owner = None
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        owner, self._owner = self._owner, None
        self.close()
        error = self.error
        if error is None or self._delivered:
            return
        self._delivered = True
        if self._cancelled_owner:
            self._cancelled_owner = False
            assert owner is not None
            owner.uncancel()
            if exc_type is asyncio.CancelledError:
                raise error from None  # ours, or the owner's own cancellation: the error wins
        raise error

    def __repr__(self) -> str:
        what = "all messages" if self.types is None else ",".join(sorted(self.types))
        kind = "listener" if self.callback is not None else "subscription"
        return f"<{kind} of {what} on {self._link.endpoint}>"
