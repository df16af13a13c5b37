"""The demo's processes: start them, read what they print, wait for them under deadlines, and
stop every one of them, whatever happens.

Each child runs in its own session (a Ctrl-C at the terminal reaches only the demo, which then
stops the children in order) and, on Linux, with PR_SET_PDEATHSIG = SIGTERM (prctl(2)), set
by a two-line launcher before it execs the real command: if the demo itself is killed, the
kernel stops its children, so none is orphaned. Its stdout and stderr are read by the event
loop (no thread, no polling) into ``logs/NAME.log`` and a short tail kept for error messages;
`Child.listening` waits for its ``listening on KIND:HOST:PORT`` line. Its exit is waited for
by one thread blocked in waitid(2) (nothing polls); the child is then reaped with wait4(2),
whose resource usage is the process's CPU time, exactly.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from companion.demo.errors import ProcessError

#: prctl(PR_SET_PDEATHSIG, SIGTERM), then exec: the child dies with the demo (Linux only)
_LAUNCHER = (
    "import ctypes, os, signal, sys\n"
    "if sys.platform.startswith('linux'):\n"
    "    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)\n"
    "    if os.getppid() != int(sys.argv[1]):\n"
    "        sys.exit(1)\n"
    "os.execv(sys.argv[2], sys.argv[2:])\n"
)
_LISTENING = re.compile(r"listening on (\w+):(\[[^\]]+\]|[^\s:]+):(\d+)")
_TAIL_LINES = 20


@dataclass(frozen=True)
class ProcessRecord:
    """What one child did: its command line, exit status (negative: the signal that ended it;
    None: still running), CPU seconds (user + system) and wall seconds alive."""

    name: str
    argv: tuple[str, ...]
    pid: int
    status: int | None
    cpu_s: float
    wall_s: float

    def as_json(self) -> dict[str, Any]:
        return {"name": self.name, "argv": list(self.argv), "pid": self.pid,
                "status": self.status, "cpu_s": round(self.cpu_s, 3),
                "wall_s": round(self.wall_s, 3)}


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU of a running process, from /proc (0 where there is no /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Child:
    """One started process (`Supervisor.start`)."""

    def __init__(self, name: str, argv: Sequence[str], popen: subprocess.Popen[bytes],
                 log: IO[str], loop: asyncio.AbstractEventLoop) -> None:
        self.name = name
        self.argv = tuple(argv)
        self.popen = popen
        self.pid = popen.pid
        self.started_s = time.monotonic()
        self.ended_s: float | None = None
        self.status: int | None = None
        self.cpu_s = 0.0
        self.tail: collections.deque[str] = collections.deque(maxlen=_TAIL_LINES)
        self._log = log
        self._loop = loop
        self._lock = threading.Lock()  # the reaping thread against kill()
        self._exited: asyncio.Future[int] = loop.create_future()
        self._line_waiters: list[tuple[re.Pattern[str], asyncio.Future[re.Match[str]]]] = []
        self.stdout_lines: list[str] = []
        threading.Thread(target=self._reap, name=f"wait {name}", daemon=True).start()

    # ------------------------------------------------------------------ exit
    def _reap(self) -> None:
        with contextlib.suppress(ChildProcessError, InterruptedError):
            os.waitid(os.P_PID, self.pid, os.WEXITED | os.WNOWAIT)  # blocks; reaps nothing
        with self._lock:
            try:
                _, status, usage = os.wait4(self.pid, 0)
                code = os.waitstatus_to_exitcode(status)
                cpu = usage.ru_utime + usage.ru_stime
            except ChildProcessError:
                code, cpu = -1, 0.0
            self.popen.returncode = code  # reaped here: Popen must not wait for it again
            self.status = code
            self.cpu_s = cpu
        self._loop.call_soon_threadsafe(self._on_exit, code)

    def _on_exit(self, code: int) -> None:
        self.ended_s = time.monotonic()
        if not self._exited.done():
            self._exited.set_result(code)

    @property
    def running(self) -> bool:
        return self.status is None

    def cpu_now_s(self) -> float:
        """CPU so far (exact once it has exited)."""
        return self.cpu_s if self.status is not None else _proc_cpu_s(self.pid)

    def record(self) -> ProcessRecord:
        end = self.ended_s if self.ended_s is not None else time.monotonic()
        return ProcessRecord(self.name, self.argv, self.pid, self.status, self.cpu_now_s(),
                             end - self.started_s)

    def send(self, sig: int) -> None:
        """Send `sig` unless it has been reaped (then its pid may be another process's)."""
        with self._lock:
            if self.status is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.pid, sig)

    async def wait(self, timeout_s: float | None = None) -> int:
        """The exit status; ProcessError if it runs past `timeout_s` (it is left running)."""
        try:
            async with asyncio.timeout(timeout_s):
                return await asyncio.shield(self._exited)
        except TimeoutError:
            raise ProcessError(f"{self.name} still running after {timeout_s:g} s"
                               f"{self._last_words()}") from None

    async def stop(self, grace_s: float = 10.0, sig: int = signal.SIGTERM) -> int:
        """`sig`, then SIGKILL if it has not exited within `grace_s`; the exit status."""
        if self.status is None:
            self.send(sig)
            try:
                async with asyncio.timeout(grace_s):
                    return await asyncio.shield(self._exited)
            except TimeoutError:
                self.send(signal.SIGKILL)
        return await asyncio.shield(self._exited)

    # ------------------------------------------------------------------ output
    def on_line(self, stream: str, line: str) -> None:
        self._log.write(f"{stream}: {line}\n")
        self.tail.append(line)
        if stream == "stdout":
            self.stdout_lines.append(line)
        for pattern, future in list(self._line_waiters):
            match = pattern.search(line)
            if match is not None and not future.done():
                future.set_result(match)
                self._line_waiters.remove((pattern, future))

    def on_eof(self) -> None:
        self._log.flush()

    def _last_words(self) -> str:
        last = [line for line in self.tail if line.strip()]
        return f" (last output: {last[-1].strip()})" if last else ""

    def describe_exit(self) -> str:
        """`NAME exited with status N (last output: ...)`."""
        how = (f"was ended by signal {-self.status}" if self.status is not None
               and self.status < 0 else f"exited with status {self.status}")
        return f"{self.name} {how}{self._last_words()}"

    async def line(self, pattern: str | re.Pattern[str], timeout_s: float) -> re.Match[str]:
        """The first line of stdout (from now, or already seen) matching `pattern`, within
        `timeout_s`; ProcessError if it exits first or the deadline passes."""
        regex = re.compile(pattern) if isinstance(pattern, str) else pattern
        for seen in self.stdout_lines:
            if (match := regex.search(seen)) is not None:
                return match
        future: asyncio.Future[re.Match[str]] = self._loop.create_future()
        self._line_waiters.append((regex, future))
        exited: asyncio.Future[Any] = asyncio.ensure_future(asyncio.shield(self._exited))
        waits: set[asyncio.Future[Any]] = {future, exited}
        try:
            async with asyncio.timeout(timeout_s):
                done, _ = await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        except TimeoutError:
            raise ProcessError(f"{self.name}: no line matching {regex.pattern!r} within "
                               f"{timeout_s:g} s{self._last_words()}") from None
        finally:
            exited.cancel()
            with contextlib.suppress(ValueError):
                self._line_waiters.remove((regex, future))
        if future in done:
            return future.result()
        raise ProcessError(f"before saying what was expected: {self.describe_exit()}")

    async def listening(self, timeout_s: float) -> tuple[str, str, int]:
        """(kind, host, port) of its `listening on KIND:HOST:PORT` line."""
        match = await self.line(_LISTENING, timeout_s)
        return match.group(1), match.group(2), int(match.group(3))


class _LineReader(asyncio.Protocol):
    def __init__(self, child: Child, stream: str) -> None:
        self.child = child
        self.stream = stream
        self.buffer = b""

    def data_received(self, data: bytes) -> None:
        self.buffer += data
        *lines, self.buffer = self.buffer.split(b"\n")
        for line in lines:
            self.child.on_line(self.stream, line.decode(errors="replace").rstrip("\r"))

    def eof_received(self) -> bool | None:
        if self.buffer:
            self.child.on_line(self.stream, self.buffer.decode(errors="replace"))
            self.buffer = b""
        self.child.on_eof()
        return None


class Supervisor:
    """Starts children, and stops every one still running when it is closed (in the reverse
    order of their start: the companions before their SITLs, the SITLs before the clock
    group)."""

    def __init__(self, log_dir: Path, *, env: dict[str, str] | None = None,
                 on_start: Callable[[Child], None] | None = None) -> None:
        self.log_dir = log_dir
        self.env = env
        self.on_start = on_start
        self.children: list[Child] = []
        self._logs: list[IO[str]] = []
        self._transports: list[asyncio.BaseTransport] = []

    def _spawn(self, name: str, argv: Sequence[str], cwd: Path | None
               ) -> tuple[subprocess.Popen[bytes], IO[str]]:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{name}.log", "w", buffering=1)  # noqa: SIM115 - closed in close()
        self._logs.append(log)
        log.write(f"# {' '.join(argv)}\n")
        launcher = [sys.executable, "-c", _LAUNCHER, str(os.getpid()), *argv]
        try:
            popen = subprocess.Popen(launcher, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     start_new_session=True, cwd=cwd, env=self.env)
        except OSError as exc:
            raise ProcessError(f"{name}: cannot start {argv[0]}: {exc.strerror or exc}"
                               ) from None
        return popen, log

    async def start(self, name: str, argv: Sequence[str], cwd: Path | None = None) -> Child:
        loop = asyncio.get_running_loop()
        popen, log = self._spawn(name, argv, cwd)
        child = Child(name, argv, popen, log, loop)
        self.children.append(child)
        assert popen.stdout is not None and popen.stderr is not None
        for stream, pipe in (("stdout", popen.stdout), ("stderr", popen.stderr)):
            transport, _ = await loop.connect_read_pipe(
                lambda s=stream: _LineReader(child, s), pipe)  # type: ignore[misc]
            self._transports.append(transport)
        if self.on_start is not None:
            self.on_start(child)
        return child

    async def close(self, grace_s: float = 10.0) -> None:
        """Stop every child still running (SIGTERM, then SIGKILL after `grace_s`), last
        started first; wait for each; close the logs."""
        for child in reversed(self.children):
            if child.running:
                await child.stop(grace_s)
        for child in self.children:
            with contextlib.suppress(ProcessError):  # not reaped after SIGKILL: say nothing
                await child.wait(grace_s)
        for transport in self._transports:
            transport.close()
        for log in self._logs:
            log.close()

    def records(self) -> list[ProcessRecord]:
        return [child.record() for child in self.children]


__all__ = ["Child", "ProcessRecord", "Supervisor"]
