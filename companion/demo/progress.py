"""A progress bar per phase on stderr, and the simulated time it shows.

On a terminal the bar is redrawn in place twice a second; otherwise (a log, CI) a plain line
is written every `line_every_s` seconds and at the end of the phase. Nothing here waits: the
phase's ticker task calls `update` from its own timed sleep.

The simulated time is read off the tail of a SITL's `--record` tlog: in a clock group every
member stamps its tlog with simulated time (the SYSTEM_TIME Unix time, from
2026-01-01T00:00:00Z on every vehicle: README, "clock group"), and the link flushes its tlog
every second, so the last stamp in the file is the group's time to about a second of wall
time. A tlog record is an 8-byte big-endian microsecond stamp followed by one MAVLink packet
(MAVLink 2 starts with 0xFD, MAVLink 1 with 0xFE).
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import TextIO

#: simulated Unix time of every SITL's boot (sitl.autopilot.core: AutopilotSettings)
SIM_EPOCH_US = 1_767_225_600_000_000
_TAIL_BYTES = 4096
_MAX_SIM_US = 10 * 86_400 * 1_000_000  # a stamp further from the epoch is no stamp of ours


def tlog_sim_s(path: Path) -> float | None:
    """The latest simulated time (s since boot) recorded in the clock-group tlog `path`, or
    None while it holds none."""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            start = max(0, size - _TAIL_BYTES)
            f.seek(start)
            tail = f.read()
    except OSError:
        return None
    for i in range(len(tail) - 1, 7, -1):
        if tail[i] not in (0xFD, 0xFE):
            continue
        stamp = int.from_bytes(tail[i - 8:i], "big") - SIM_EPOCH_US
        if 0 <= stamp <= _MAX_SIM_US:
            return stamp / 1e6
    return None


def format_s(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "-"
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes}:{secs:02d}"


class PhaseProgress:
    """One phase's bar: `update(fraction, sim_s, note)`; `finish(ok, note)` ends it."""

    def __init__(self, label: str, *, stream: TextIO | None = None,
                 tty: bool | None = None, line_every_s: float = 5.0, width: int = 24) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.line_every_s = line_every_s
        self.width = width
        self.started_s = time.monotonic()
        self._last_line_s = -math.inf
        self._drawn = False
        self.fraction: float | None = None
        self.sim_s: float | None = None
        self.note = ""

    def _text(self, now: float) -> str:
        wall = now - self.started_s
        if self.fraction is not None:
            f = min(max(self.fraction, 0.0), 1.0)
            filled = round(f * self.width)
            bar = f"[{'#' * filled}{'-' * (self.width - filled)}] {100 * f:3.0f}%"
        else:
            bar = f"[{'.' * self.width}]     "
        sim = ""
        if self.sim_s is not None:
            ratio = self.sim_s / wall if wall > 0 else math.nan
            sim = f"  sim {format_s(self.sim_s)} ({ratio:.1f}x)"
        return f"{self.label:<7} {bar} wall {format_s(wall)}{sim}  {self.note}".rstrip()

    def update(self, fraction: float | None = None, sim_s: float | None = None,
               note: str | None = None) -> None:
        if fraction is not None:
            self.fraction = fraction
        if sim_s is not None:
            self.sim_s = sim_s
        if note is not None:
            self.note = note
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r\x1b[K" + self._text(now))
            self._drawn = True
            self.stream.flush()
        elif now - self._last_line_s >= self.line_every_s:
            self._last_line_s = now
            self.stream.write(self._text(now) + "\n")
            self.stream.flush()

    def finish(self, ok: bool, note: str = "") -> None:
        if ok and self.fraction is not None:
            self.fraction = 1.0
        self.note = note or ("done" if ok else "failed")
        text = self._text(time.monotonic())
        self.stream.write(("\r\x1b[K" if self.tty and self._drawn else "") + text + "\n")
        self.stream.flush()


__all__ = ["SIM_EPOCH_US", "PhaseProgress", "format_s", "tlog_sim_s"]
