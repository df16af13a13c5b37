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
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mission_io.link import Link
from sitl import process

FIXTURES = Path(__file__).parent / "fixtures"
MISSIONS = FIXTURES / "missions"

LISTENING = process.LISTENING  # what a listener prints once its endpoint is open


def bound_port(link: Link) -> int:
    """The port `link` is bound to: open it on port 0 and read the port back with this."""
    address = link.local_address
    if address is None:
        raise AssertionError(f"{link.endpoint} is not bound to a port")
    return address[1]


def port_in_line(line: str) -> int:
    """The port a `listening on <kind>:<host>:<port>` line names (`sitl.process`); an
    AssertionError if the line has none or says port 0."""
    try:
        return process.port_in_line(line)
    except process.ListeningError as exc:
        raise AssertionError(str(exc)) from None


def listening_port(proc: subprocess.Popen[Any], timeout_s: float = 20.0) -> int:
    """`sitl.process.listening_port` (the port in the `listening on` line `proc` prints, read
    up to the end of that line and no further), failing as a test does: AssertionError with
    the output seen. From async code: ``await asyncio.to_thread(listening_port, proc)``."""
    try:
        return process.listening_port(proc, timeout_s)
    except process.ListeningError as exc:
        raise AssertionError(str(exc)) from None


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
