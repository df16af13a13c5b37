"""A TaskGroup whose body's own exception reaches the caller as itself.

`asyncio.TaskGroup` wraps an exception raised in its `async with` body in a
`BaseExceptionGroup` even when no task failed; a context manager that owns its tasks in a group
(the link, the headland gate's server and client) hands its caller back the caller's own
exception instead. Anything else (a task's failure) stays a group.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator


@contextlib.asynccontextmanager
async def task_group() -> AsyncIterator[asyncio.TaskGroup]:
    body_error: BaseException | None = None
    unwrap = False
    try:
        async with asyncio.TaskGroup() as group:
            try:
                yield group
            except BaseException as exc:
                body_error = exc
                raise
    except BaseExceptionGroup as group_error:
        if body_error is None or group_error.exceptions != (body_error,):
            raise
        unwrap = True
    if unwrap and body_error is not None:
        raise body_error  # outside the except: its own context, not the group's


__all__ = ["task_group"]
