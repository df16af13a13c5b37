"""The headland reservations, sans-I/O: who holds which headland, who waits for it, in what
order (issue 11 §1.3; the transport is `companion.coop.server`, the vehicles' side
`companion.coop.client`).

The rule:

- a headland has at most one holder; the vehicles that asked for it while it was held wait in
  a FIFO queue, and it goes to the queue's head when the holder releases it;
- a vehicle holds or waits for at most one headland at a time: asking for a second while it
  holds or waits for one is refused (`ReservationError`) — it must release the first;
- a vehicle that disappears — its connection closes (`leave`), or it is silent for
  `heartbeat_timeout_s` (`expire`) — loses what it holds and its places in the queues, so the
  other is never stuck behind it.

Why it cannot deadlock: a vehicle that waits holds nothing, so in the wait-for graph (an edge
from each waiting vehicle to the holder of its headland) a holder has no edge out; every path
has length one and there is no cycle. Why nobody starves: the queue is FIFO and every holder
either releases (it drives through the headland and out) or disappears and is expired, so each
waiter moves up one place per release.

Times are passed in (`now_s`, the transport's monotonic clock); nothing here reads a clock,
sleeps or does I/O. Every call returns the vehicles whose state changed, for the transport to
tell them.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from companion.errors import CompanionError
from companion.planning.cooperative import SIDES, HeadlandKey

MAX_NAME = 32


class ReservationError(CompanionError, ValueError):
    """A request the rule refuses (a second headland while holding one, a bad key or name)."""


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What one vehicle holds and waits for (None: nothing)."""

    vehicle: str
    held: HeadlandKey | None
    waiting: HeadlandKey | None


def check_key(value: object) -> HeadlandKey:
    """A headland key (parcel >= 0, side start/end) from a wire value; ReservationError."""
    if (isinstance(value, tuple | list) and len(value) == 2 and isinstance(value[0], int)
            and not isinstance(value[0], bool) and value[0] >= 0 and value[1] in SIDES):
        return (int(value[0]), str(value[1]))
    raise ReservationError(f"a headland is [parcel, side] with side one of {SIDES}, "
                           f"not {value!r}")


def check_name(value: object) -> str:
    if isinstance(value, str) and 0 < len(value) <= MAX_NAME and value.isprintable():
        return value
    raise ReservationError(f"a vehicle name is 1..{MAX_NAME} printable characters, "
                           f"not {value!r}")


class Reservations:
    """The reservation table (module docstring)."""

    def __init__(self, heartbeat_timeout_s: float = 5.0) -> None:
        if not (math.isfinite(heartbeat_timeout_s) and heartbeat_timeout_s > 0):
            raise ReservationError(f"heartbeat_timeout_s must be > 0, not "
                                   f"{heartbeat_timeout_s!r}")
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._holder: dict[HeadlandKey, str] = {}
        self._queue: dict[HeadlandKey, deque[str]] = {}
        self._held: dict[str, HeadlandKey] = {}
        self._waiting: dict[str, HeadlandKey] = {}
        self._heard: dict[str, float] = {}
        #: every grant as it happened: (now_s, vehicle, headland)
        self.grants: list[tuple[float, str, HeadlandKey]] = []

    # ------------------------------------------------------------------ queries

    @property
    def vehicles(self) -> tuple[str, ...]:
        return tuple(self._heard)

    def state(self, vehicle: str) -> VehicleState:
        return VehicleState(vehicle, self._held.get(vehicle), self._waiting.get(vehicle))

    def holder(self, headland: HeadlandKey) -> str | None:
        return self._holder.get(headland)

    def queue(self, headland: HeadlandKey) -> tuple[str, ...]:
        return tuple(self._queue.get(headland, ()))

    def next_deadline(self) -> float | None:
        """When the quietest vehicle expires (None: no vehicle)."""
        return min(self._heard.values()) + self.heartbeat_timeout_s if self._heard else None

    # ------------------------------------------------------------------ events

    def join(self, vehicle: str, now_s: float) -> None:
        """A vehicle connected (ReservationError if one of that name is there)."""
        check_name(vehicle)
        if vehicle in self._heard:
            raise ReservationError(f"a vehicle named {vehicle!r} is already connected")
        self._heard[vehicle] = now_s

    def heard(self, vehicle: str, now_s: float) -> None:
        """Anything from `vehicle` (its heartbeat, a request) keeps it alive."""
        if vehicle in self._heard:
            self._heard[vehicle] = max(self._heard[vehicle], now_s)

    def request(self, vehicle: str, headland: HeadlandKey, now_s: float) -> list[str]:
        """`vehicle` asks for `headland`: granted at once if free (and nobody is queued
        before it), else queued. Asking again for the one held or waited for is a no-op."""
        self._known(vehicle)
        self.heard(vehicle, now_s)
        headland = check_key(headland)
        mine = self._held.get(vehicle) or self._waiting.get(vehicle)
        if mine == headland:
            return []
        if mine is not None:
            what = "holds" if vehicle in self._held else "waits for"
            raise ReservationError(f"{vehicle} {what} headland {mine[1]} of parcel {mine[0]}: "
                                   "a vehicle holds or waits for one headland at a time "
                                   "(release it first)")
        self._queue.setdefault(headland, deque()).append(vehicle)
        self._waiting[vehicle] = headland
        return self._grant(headland, now_s)

    def release(self, vehicle: str, headland: HeadlandKey, now_s: float) -> list[str]:
        """`vehicle` is out of `headland` (or no longer wants it); a no-op if it neither
        holds nor waits for it."""
        self._known(vehicle)
        self.heard(vehicle, now_s)
        headland = check_key(headland)
        changed: list[str] = []
        if self._held.get(vehicle) == headland:
            del self._held[vehicle]
            del self._holder[headland]
            changed.append(vehicle)
            changed += self._grant(headland, now_s)
        elif self._waiting.get(vehicle) == headland:
            del self._waiting[vehicle]
            self._queue[headland].remove(vehicle)
            changed.append(vehicle)
            changed += self._grant(headland, now_s)
        return changed

    def leave(self, vehicle: str, now_s: float) -> list[str]:
        """`vehicle` is gone (its connection closed): what it held goes to the next in line.
        Returns the other vehicles whose state changed."""
        if vehicle not in self._heard:
            return []
        changed: list[str] = []
        for key in (self._held.get(vehicle), self._waiting.get(vehicle)):
            if key is not None:
                changed += self.release(vehicle, key, now_s)
        del self._heard[vehicle]
        return [v for v in changed if v != vehicle]

    def expire(self, now_s: float) -> tuple[list[str], list[str]]:
        """The vehicles silent for `heartbeat_timeout_s` leave; (expired, changed others)."""
        gone = [v for v, t in self._heard.items() if now_s - t >= self.heartbeat_timeout_s]
        changed: list[str] = []
        for v in gone:
            changed += self.leave(v, now_s)
        return gone, [v for v in dict.fromkeys(changed) if v not in gone]

    # ------------------------------------------------------------------ inside

    def _known(self, vehicle: str) -> None:
        if vehicle not in self._heard:
            raise ReservationError(f"unknown vehicle {vehicle!r} (join first)")

    def _grant(self, headland: HeadlandKey, now_s: float) -> list[str]:
        queue = self._queue.get(headland)
        if headland in self._holder or not queue:
            return []
        vehicle = queue.popleft()
        if not queue:
            del self._queue[headland]
        del self._waiting[vehicle]
        self._holder[headland] = vehicle
        self._held[vehicle] = headland
        self.grants.append((now_s, vehicle, headland))
        return [vehicle]


__all__ = ["ReservationError", "Reservations", "VehicleState", "check_key", "check_name"]
