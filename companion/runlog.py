"""What `companion run` says while it runs: key=value event lines and the status line.

Every line goes to stderr and starts with ``companion run:``, then ``event=NAME`` and the
event's fields as ``key=value`` (a value with spaces or quotes in double quotes, JSON-style),
so ``grep event=mode`` or ``grep 'event=status'`` picks a run's history out of a daemon's log
(journald, ``docker logs``). Events: ``connected``, ``mode`` (a mode or arming change),
``statustext`` (what the autopilot said, warnings and worse), ``phase`` (the job's step),
``status`` (the status line: `StatusLine`), ``end``.

The status line comes at a human rate (`status_hz`, 1 Hz by default, wall clock) from a loop
timer that re-arms itself (no task, no polling of anything but the vehicle's latest-value
cache): vehicle time, phase, mode and arming, mission item, position (north, east, up from
ODOMETRY, else latitude, longitude and relative altitude from GLOBAL_POSITION_INT), and the
errors so far (the autopilot's STATUSTEXT of severity ERROR or worse, frames refused for their
signature, unparsable frames).
"""

from __future__ import annotations

import asyncio
import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import IO, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.vehicle import Vehicle

Message = Any
_PLAIN = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-:/,+")


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return f"{value:.6g}" if abs(value) < 1e4 else f"{value:.1f}"
    text = "" if value is None else str(value)
    if text and all(c in _PLAIN for c in text):
        return text
    return json.dumps(text)


def format_event(event: str, **fields: Any) -> str:
    """One log line: ``companion run: event=NAME key=value ...`` (None values left out)."""
    parts = [f"event={event}"]
    parts += [f"{key}={_text(value)}" for key, value in fields.items() if value is not None]
    return "companion run: " + " ".join(parts)


def log_event(event: str, *, stream: IO[str] | None = None, **fields: Any) -> None:
    print(format_event(event, **fields), file=stream if stream is not None else sys.stderr,
          flush=True)


class RunLog:
    """The events and the status line of one connected vehicle (see the module docstring).
    `phase` is whatever the job last said it was doing (`set_phase`)."""

    def __init__(self, vehicle: Vehicle, status_hz: float = 1.0,
                 stream: IO[str] | None = None) -> None:
        self.vehicle = vehicle
        self.status_hz = status_hz
        self.stream = stream
        self.phase = "connected"
        self.errors = 0
        self.last_error: str | None = None
        self._mode: tuple[int, bool] | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._loop = asyncio.get_running_loop()

    def event(self, event: str, **fields: Any) -> None:
        log_event(event, stream=self.stream, **fields)

    def set_phase(self, phase: str) -> None:
        if phase != self.phase:
            self.phase = phase
            self.event("phase", phase=phase, t_s=self._time_s())

    def on_message(self, msg: Message) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            now = (int(msg.custom_mode), bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
            if now != self._mode:
                self._mode = now
                self.event("mode", mode=self.vehicle.modes.describe(now[0]), armed=now[1],
                           t_s=self._time_s())
        elif kind == "STATUSTEXT":
            severity = int(msg.severity)
            if severity > mavlink.MAV_SEVERITY_WARNING:
                return
            text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
            text = text.rstrip("\0").strip()
            if severity <= mavlink.MAV_SEVERITY_ERROR:
                self.errors += 1
                self.last_error = text
            self.event("statustext", severity=mavlink.enums["MAV_SEVERITY"][severity].name
                       .removeprefix("MAV_SEVERITY_").lower(), text=text, t_s=self._time_s())

    @contextmanager
    def running(self) -> Iterator[RunLog]:
        """Listen to the vehicle and print the status line for the body's duration."""
        with self.vehicle.link.listen(["HEARTBEAT", "STATUSTEXT"], self.on_message,
                                      source=self.vehicle.target):
            if self.status_hz > 0:
                self._timer = self._loop.call_later(1.0 / self.status_hz, self._tick)
            try:
                yield self
            finally:
                if self._timer is not None:
                    self._timer.cancel()
                    self._timer = None

    def _tick(self) -> None:
        self._timer = self._loop.call_later(1.0 / self.status_hz, self._tick)
        if not self.vehicle.link.closed:
            self.event("status", **self.status_fields())

    def _time_s(self) -> float | None:
        state = self.vehicle.latest("ODOMETRY")
        return round(state.time_usec / 1e6, 2) if state is not None else None

    def status_fields(self) -> dict[str, Any]:
        """What the status line says now."""
        vehicle = self.vehicle
        fields: dict[str, Any] = {"t_s": self._time_s(), "phase": self.phase,
                                  "mode": vehicle.mode, "armed": vehicle.armed}
        current = vehicle.latest("MISSION_CURRENT")
        if current is not None:
            total = getattr(current, "total", 0)
            fields["item"] = f"{current.seq}/{total}" if total else current.seq
        state = vehicle.latest("ODOMETRY")
        position = vehicle.latest("GLOBAL_POSITION_INT")
        if state is not None:
            fields.update(north_m=round(state.x, 1), east_m=round(state.y, 1),
                          up_m=round(-state.z, 1))
        elif position is not None:
            fields.update(lat_deg=position.lat / 1e7, lon_deg=position.lon / 1e7,
                          rel_alt_m=round(position.relative_alt / 1000, 1))
        stats = vehicle.link.stats
        fields.update(errors=self.errors, signing_rejects=stats.signing_rejects,
                      parse_errors=stats.parse_errors, last_error=self.last_error)
        if vehicle.quiet:
            fields["link"] = "quiet"
        return fields


__all__ = ["RunLog", "format_event", "log_event"]
