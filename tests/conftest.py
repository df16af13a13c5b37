"""Shared test helpers: ports read back after binding port 0, and fixture paths.

No test picks a "free" port and binds it later: between the check and the bind another process
(a parallel test run, a ground station) may take it. A listener binds port 0 and the port the
OS gave it is read back: from the `Link` for an in-process endpoint (`bound_port`), from the
`listening on <kind>:<host>:<port>` line for a `mission-io serve` or `sitl` subprocess
(`listening_port`). A subprocess that connects out (udpout) is given the port of the test's own
listener, bound first.
"""

from __future__ import annotations

import asyncio
import logging
import os
import re
import selectors
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mission_io.link import Link

FIXTURES = Path(__file__).parent / "fixtures"
MISSIONS = FIXTURES / "missions"

# What `mission-io serve` and `sitl` print once their endpoint is open (host may be [IPv6]).
LISTENING = re.compile(r"listening on [a-z]+:(?:\[[^\]]*\]|[^\s:]+):(?P<port>\d+)")


def bound_port(link: Link) -> int:
    """The port `link` is bound to: open it on port 0 and read the port back with this."""
    address = link.local_address
    if address is None:
        raise AssertionError(f"{link.endpoint} is not bound to a port")
    return address[1]


def port_in_line(line: str) -> int:
    """The port a `listening on <kind>:<host>:<port>` line names; AssertionError if the line
    has none or says port 0 (the CLI must print the port it bound)."""
    match = LISTENING.search(line)
    if match is None:
        raise AssertionError(f"no 'listening on KIND:HOST:PORT' in {line!r}")
    port = int(match["port"])
    if port == 0:
        raise AssertionError(f"the process printed port 0, not its bound port: {line!r}")
    return port


def listening_port(proc: subprocess.Popen[Any], timeout_s: float = 20.0) -> int:
    """The port in the `listening on <kind>:<host>:<port>` line `proc` prints on stdout.

    `proc` must have been started with ``stdout=subprocess.PIPE`` and its stdout not read yet.
    Reads up to the end of that line and no further (what follows stays in the pipe), for at
    most `timeout_s`. Raises AssertionError, with the output seen, if the process closes
    stdout first, the deadline passes, or the line says port 0 (the CLI must print the port
    it bound). From async code: ``await asyncio.to_thread(listening_port, proc)``.
    """
    if proc.stdout is None:
        raise AssertionError("start the process with stdout=subprocess.PIPE")
    fd = proc.stdout.fileno()
    deadline = time.monotonic() + timeout_s
    seen = bytearray()
    line_start = 0
    with selectors.DefaultSelector() as selector:
        selector.register(fd, selectors.EVENT_READ)
        while True:
            remaining_s = deadline - time.monotonic()
            if remaining_s <= 0 or not selector.select(remaining_s):
                raise AssertionError(
                    f"no 'listening on' line within {timeout_s} s; stdout so far: {bytes(seen)!r}")
            # one byte at a time: nothing after the line is taken from the pipe
            byte = os.read(fd, 1)
            if not byte:
                try:
                    status: int | None = proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    status = None  # closed its stdout but still runs
                raise AssertionError(f"stdout closed (exit status {status}) before a "
                                     f"'listening on' line; stdout: {bytes(seen)!r}")
            seen += byte
            if byte != b"\n":
                continue
            line = seen[line_start:].decode(errors="replace")
            line_start = len(seen)
            if LISTENING.search(line) is not None:
                return port_in_line(line)


# --------------------------------------------------------------------------- hidden exceptions


class _ErrorRecords(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(autouse=True)
def no_hidden_loop_exceptions(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Fail any test during which asyncio's default exception handler ran or asyncio logged an
    ERROR ("Exception in callback ...", "Task exception was never retrieved"): an exception
    raised in a loop callback or an orphaned task is lost there, and a test that passes anyway
    hides a bug. A test that expects such an exception installs its own handler with
    `loop.set_exception_handler`, which takes the place of the default one."""
    contexts: list[dict[str, Any]] = []
    default = asyncio.BaseEventLoop.default_exception_handler

    def recording(self: asyncio.BaseEventLoop, context: dict[str, Any]) -> None:
        contexts.append(context)
        default(self, context)

    monkeypatch.setattr(asyncio.BaseEventLoop, "default_exception_handler", recording)
    errors = _ErrorRecords()
    logger = logging.getLogger("asyncio")
    logger.addHandler(errors)
    try:
        yield
    finally:
        logger.removeHandler(errors)
    reports = [f"{c.get('message')}: {c.get('exception')!r}" for c in contexts]
    reports += [f"asyncio logged: {record.getMessage().splitlines()[0]}"
                for record in errors.records]
    if reports:
        pytest.fail("asyncio's loop exception handler was called:\n  " + "\n  ".join(reports),
                    pytrace=False)
