"""How a link identifies itself and behaves (`LinkSettings`), and what its HEARTBEAT says."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.link.codec import MESSAGE_NAMES


def _check_uint(name: str, value: int, bits: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < (1 << bits):
        raise ValueError(f"{name} must be an integer in 0..{(1 << bits) - 1}, got {value!r}")


@dataclass(frozen=True)
class Heartbeat:
    """The content of a HEARTBEAT: ours (what we send) or a peer's (what we heard).

    Defaults describe a ground station: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE.
    """

    mav_type: int = mavlink2.MAV_TYPE_GCS
    autopilot: int = mavlink2.MAV_AUTOPILOT_INVALID
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = mavlink2.MAV_STATE_ACTIVE
    mavlink_version: int = 3

    def __post_init__(self) -> None:
        for name in ("mav_type", "autopilot", "base_mode", "system_status", "mavlink_version"):
            _check_uint(name, getattr(self, name), 8)
        _check_uint("custom_mode", self.custom_mode, 32)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True)
class LinkSettings:
    """How a link identifies itself and behaves. Validated when built.

    - `system_id`, `component_id`: our source ids (defaults: a GCS, 255/190 as Mission Planner).
    - `heartbeat_rate_hz`: our own HEARTBEAT rate (0 = none); `heartbeat` its initial content,
      changeable at run time with `Link.set_heartbeat`.
    - `queue_size`: default bound of a subscription's queue.
    - `signing_key`: 32-byte MAVLink 2 signing key; when set we sign everything we send and
      reject unsigned or badly signed frames except those `allow_unsigned` (all) or
      `allow_unsigned_types` (by name, e.g. ``{"RADIO_STATUS"}`` from a SiK radio) let through.
      `signing_link_id` goes into our signatures. `on_signing_reject(frame)` is called with
      each rejected frame's bytes (`signing.describe_frame` says what it was), in the receive
      callback: for a log line, so keep it short.
    - `tlog_path`: record every message sent and received (overwritten if it exists).
    - `tlog_clock_us`: the time each tlog record is stamped with, microseconds since the Unix
      epoch; None (the default): the wall clock. A simulator in a clock group stamps with its
      simulated time, so that the records of one simulated instant carry one stamp in every
      vehicle's tlog, and runs are repeatable.
    - `promiscuous`: deliver messages addressed to other systems/components too.
    - `max_remotes`: udpin remote addresses / tcpin clients kept (newest kept for UDP).
    - `connect_timeout_s`, `reconnect_interval_s`: TCP client connect deadline and retry pace.
    - `spin_s`: how long a request/answer driver on this link (the mission client's
      `run_operation`) keeps polling the event loop after the last answer before it blocks in
      it; 0 (the default) never polls. Polling trades a busy core for a shorter wake-up on a
      VM where waking a blocked process costs more than a loopback round trip.
    """

    system_id: int = 255
    component_id: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER
    heartbeat_rate_hz: float = 1.0
    heartbeat: Heartbeat = field(default_factory=Heartbeat)
    queue_size: int = 1000
    signing_key: bytes | None = None
    signing_link_id: int = 0
    allow_unsigned: bool = False
    allow_unsigned_types: frozenset[str] = frozenset()
    on_signing_reject: Callable[[bytes], None] | None = None
    tlog_path: str | None = None
    tlog_clock_us: Callable[[], int] | None = None
    promiscuous: bool = False
    max_remotes: int = 16
    connect_timeout_s: float = 5.0
    reconnect_interval_s: float = 1.0
    spin_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
                raise ValueError(f"{name} must be an integer in 1..255, got {value!r}")
        if not math.isfinite(self.heartbeat_rate_hz) or self.heartbeat_rate_hz < 0:
            raise ValueError(f"heartbeat_rate_hz must be >= 0, got {self.heartbeat_rate_hz!r}")
        if not isinstance(self.heartbeat, Heartbeat):
            raise ValueError(f"heartbeat must be a Heartbeat, got {self.heartbeat!r}")
        for name in ("queue_size", "max_remotes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.signing_key is not None and (
            not isinstance(self.signing_key, bytes) or len(self.signing_key) != 32
        ):
            raise ValueError("signing_key must be 32 bytes (e.g. sha256 of a passphrase)")
        _check_uint("signing_link_id", self.signing_link_id, 8)
        object.__setattr__(self, "allow_unsigned_types", frozenset(self.allow_unsigned_types))
        unknown = sorted(self.allow_unsigned_types - MESSAGE_NAMES)
        if unknown:
            raise ValueError(f"allow_unsigned_types: unknown MAVLink message types {unknown}")
        for name in ("connect_timeout_s", "reconnect_interval_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if self.on_signing_reject is not None and not callable(self.on_signing_reject):
            raise ValueError(f"on_signing_reject must be callable or None, got "
                             f"{self.on_signing_reject!r}")
        if self.tlog_clock_us is not None and not callable(self.tlog_clock_us):
            raise ValueError(f"tlog_clock_us must be callable or None, got {self.tlog_clock_us!r}")
        if not math.isfinite(self.spin_s) or not 0 <= self.spin_s <= 1.0:
            raise ValueError(f"spin_s must be in 0..1 s, got {self.spin_s!r}")

