"""The headland gate a vehicle's job asks before it enters a headland (issue 11 §1.3).

A job calls `request(h)` some way before its path enters headland `h` (non-blocking,
idempotent), checks `granted(h)` every control step, and holds short of the headland (the rover
stopped in its lane, the quadrotor hovering) until it is granted; it calls `release(h)` once it
has left `h` (inside its next lane, or parked/climbed away after its last one). A vehicle holds
at most one headland, and waits only while it holds none, so two vehicles cannot deadlock.

`OpenGate` grants everything at once: a vehicle working alone. A networked gate (a reservation
server shared by the vehicles) implements the same protocol.
"""

from __future__ import annotations

from typing import Protocol

from companion.planning.cooperative import HeadlandKey


class HeadlandGate(Protocol):
    def request(self, headland: HeadlandKey) -> None:
        """Ask for `headland` (non-blocking; asking again for one asked for is a no-op)."""

    def granted(self, headland: HeadlandKey) -> bool:
        """Whether this vehicle may enter `headland` now."""

    def release(self, headland: HeadlandKey) -> None:
        """This vehicle has left `headland` (releasing one not held is a no-op)."""


class OpenGate:
    """Every headland granted at once (one vehicle alone in the field)."""

    def request(self, headland: HeadlandKey) -> None:
        pass

    def granted(self, headland: HeadlandKey) -> bool:
        return True

    def release(self, headland: HeadlandKey) -> None:
        pass
