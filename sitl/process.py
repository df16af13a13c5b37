"""Starting a closed loop's two processes: a listener that binds port 0 and prints the port it
got, and its peer, started once that port is known.

Every listener of this repository (`companion run --connect udpin:HOST:0`, `sitl`, `mission-io
serve`) prints `listening on <kind>:<host>:<port>` (host possibly `[IPv6]`) once its endpoint
is open, with the port the OS gave it. Never "find a free port, start the listener on it":
another process may take it in between. So the listener starts on port 0, `listening_port`
reads its line (and nothing after it, which stays in the pipe for the caller), and the peer is
given that port (usually `sitl ... --connect udpout:127.0.0.1:PORT`).

Used by the closed-loop tests' support modules and the closed-loop benchmarks alike (nothing
here imports `companion`: the processes are started by command line).
"""

from __future__ import annotations

import os
import re
import selectors
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from sitl.errors import SitlError

#: what a listener prints once its endpoint is open
LISTENING = re.compile(r"listening on [a-z]+:(?:\[[^\]]*\]|[^\s:]+):(?P<port>\d+)")


class ListeningError(SitlError, RuntimeError):
    """A listener that printed no usable `listening on` line (closed its stdout first, took
    too long, or printed port 0); the message says what it printed."""


def port_in_line(line: str) -> int:
    """The port a `listening on <kind>:<host>:<port>` line names; ListeningError if it names
    none or port 0 (a listener must print the port it bound)."""
    match = LISTENING.search(line)
    if match is None:
        raise ListeningError(f"no 'listening on KIND:HOST:PORT' in {line!r}")
    port = int(match["port"])
    if port == 0:
        raise ListeningError(f"the process printed port 0, not its bound port: {line!r}")
    return port


def listening_port(proc: subprocess.Popen[Any], timeout_s: float = 20.0) -> int:
    """The port in the `listening on ...` line `proc` prints on stdout.

    `proc` must have been started with ``stdout=subprocess.PIPE`` and its stdout not read yet.
    Reads up to the end of that line and no further (what follows stays in the pipe), for at
    most `timeout_s`. ListeningError, with the output seen, if the process closes stdout first,
    the deadline passes, or the line says port 0.
    """
    if proc.stdout is None:
        raise ListeningError("start the process with stdout=subprocess.PIPE")
    fd = proc.stdout.fileno()
    deadline = time.monotonic() + timeout_s
    seen = bytearray()
    line_start = 0
    with selectors.DefaultSelector() as selector:
        selector.register(fd, selectors.EVENT_READ)
        while True:
            remaining_s = deadline - time.monotonic()
            if remaining_s <= 0 or not selector.select(remaining_s):
                raise ListeningError(
                    f"no 'listening on' line within {timeout_s} s; stdout so far: {bytes(seen)!r}")
            # one byte at a time: nothing after the line is taken from the pipe
            byte = os.read(fd, 1)
            if not byte:
                try:
                    status: int | None = proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    status = None  # closed its stdout but still runs
                raise ListeningError(f"stdout closed (exit status {status}) before a "
                                     f"'listening on' line; stdout: {bytes(seen)!r}")
            seen += byte
            if byte != b"\n":
                continue
            line = seen[line_start:].decode(errors="replace")
            line_start = len(seen)
            if LISTENING.search(line) is not None:
                return port_in_line(line)


def stop(proc: subprocess.Popen[Any] | None, timeout_s: float = 30.0) -> None:
    """Terminate `proc` if it still runs, and reap it (killed if it outlasts `timeout_s`)."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def start_listening(args: Sequence[str], timeout_s: float, *, cwd: str | Path | None = None,
                    stderr: int | IO[Any] | None = subprocess.PIPE
                    ) -> tuple[subprocess.Popen[bytes], int]:
    """Start the listener `args` (stdout piped) and read back its port (`listening_port`);
    if that fails the listener is killed and the ListeningError raised."""
    proc = subprocess.Popen(list(args), cwd=cwd, stdout=subprocess.PIPE, stderr=stderr)
    try:
        return proc, listening_port(proc, timeout_s)
    except BaseException:
        proc.kill()
        proc.wait()
        raise


@dataclass(frozen=True)
class LoopRun:
    """How the listener ended: exit status, its stdout and stderr (b"" where not piped)."""

    status: int
    stdout: bytes
    stderr: bytes


def run_with_peer(listener: Sequence[str], peer: Callable[[int], Sequence[str]], *,
                  timeout_s: float, listen_timeout_s: float = 60.0,
                  cwd: str | Path | None = None,
                  listener_stderr: int | IO[Any] | None = subprocess.PIPE,
                  peer_stderr: int | IO[Any] | None = subprocess.DEVNULL,
                  peer_stop_s: float = 60.0) -> LoopRun:
    """The listener started (`start_listening`), then its peer `peer(port)` (stdout to
    /dev/null), then the listener to its end within `timeout_s`; whatever still runs after it
    is stopped (the listener killed, the peer terminated, within `peer_stop_s`)."""
    proc, port = start_listening(listener, listen_timeout_s, cwd=cwd, stderr=listener_stderr)
    peer_proc = None
    try:
        peer_proc = subprocess.Popen(list(peer(port)), cwd=cwd, stdout=subprocess.DEVNULL,
                                     stderr=peer_stderr)
        stdout, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        stop(peer_proc, peer_stop_s)
    return LoopRun(proc.returncode, stdout or b"", stderr or b"")


__all__ = ["LISTENING", "ListeningError", "LoopRun", "listening_port", "port_in_line",
           "run_with_peer", "start_listening", "stop"]
