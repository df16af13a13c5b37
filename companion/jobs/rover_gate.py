"""The rover's headland gate (issue 11 §1.3): where its route enters and leaves each headland,
when it asks for one, where it stops short of it, when it lets it go.

Geometry (`headland_visits`, once per route): each headland polygon of the map
(`companion.planning.cooperative.read_headlands`) grown by `margin_m` — the rover's CoG kept
that far out, 1.0 m by default: the footprint's half-length (0.75 m) and 0.25 m for tracking
and braking — and the route's reference cut into *visits*: the runs of samples inside one grown
headland, in route order. Two visits must have room between them to stop (a vehicle holds one
headland at a time and waits only where it holds none: `companion.coop.headlands`).

Per control step (`HeadlandGating.step`, in the loop runner's receive callback; s is the
controller's projection on the reference, local arc length):

- the next visit is requested (`gate.request`) once s passes `request_ahead_m` before it (and
  the visit before it is released);
- until it is granted, the speed is limited to v = sqrt(2 a (s_stop - s)), a = `brake_m_s2`,
  s_stop = `stop_short_m` before the grown polygon: a smooth stop on the reference in the lane
  (the wheel speeds scaled down, the steering tracking as before), held at rest; a visit that
  begins where the rover stands (s_stop = 0) keeps it standing;
- once granted, the limit rises at `resume_m_s2` until the reference's own speed is below it;
- the visit is released (`gate.release`) once s is `release_m` past where the reference leaves
  the grown polygon (inside the next lane).

Determinism (lockstep): every step that requests or releases, and every step at which the
limit is lower than the route's top speed while the visit is not granted (braking for it or
stopped), calls `on_sync`: the job then holds the answer to the SITL's *next* state until the
gate has answered a ping (`companion.coop.client.GateClient.sync`, at most 2 s: a gate that
does not answer is lost), so that state's step sees
the server's state as it was while simulated time stood still. A grant therefore takes effect
at the first step after the server made it; with both vehicles in one clock group
(`sitl --clock-group`) a release at simulated time T is seen by the other vehicle by
T + one state period + the group's quantum, whatever the wall-clock load.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from companion.coop.gate import HeadlandGate
from companion.errors import CompanionError
from companion.planning.cooperative import Headland, HeadlandKey

FloatArray = NDArray[np.float64]


class HeadlandGeometryError(CompanionError, ValueError):
    """A route the gate cannot guard (two headlands with no room to stop between)."""


@dataclass(frozen=True)
class GateSettings:
    margin_m: float = 1.0
    stop_short_m: float = 0.3
    request_ahead_m: float = 8.0
    brake_m_s2: float = 0.3
    resume_m_s2: float = 0.3
    release_m: float = 0.5
    #: at rest below this speed (a wait is measured from the step the rover slowed for it)
    rest_speed_m_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("margin_m", "stop_short_m", "request_ahead_m", "brake_m_s2",
                     "resume_m_s2", "release_m", "rest_speed_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"GateSettings.{name} must be > 0, not {value!r}")


@dataclass(frozen=True)
class Visit:
    """One run of the reference inside a grown headland: samples i_in..i_out - 1 inside;
    s_* local arc lengths."""

    headland: HeadlandKey
    i_in: int
    i_out: int
    s_in_m: float
    s_out_m: float
    stop_s_m: float
    request_s_m: float
    #: the stop point, map CRS
    stop_xy: tuple[float, float]


def headland_visits(x_map: FloatArray, y_map: FloatArray, local_s_m: FloatArray,
                    origin_xy: tuple[float, float], headlands: Sequence[Headland],
                    settings: GateSettings) -> tuple[Visit, ...]:
    """The route's visits (module docstring), from the reference in the map's CRS, its local
    arc length at every sample, the map's origin and its headlands (local frame)."""
    x = np.asarray(x_map, float) - origin_xy[0]
    y = np.asarray(y_map, float) - origin_xy[1]
    s = np.asarray(local_s_m, float)
    runs: list[tuple[int, int, HeadlandKey]] = []
    for h in headlands:
        grown = h.area.buffer(settings.margin_m)
        shapely.prepare(grown)
        inside = shapely.contains_xy(grown, x, y)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            runs.append((int(a), int(b), h.key))
    runs.sort()
    out: list[Visit] = []
    for a, b, key in runs:
        s_in = float(s[a])
        s_out = float(s[min(b, len(s) - 1)])
        stop = max(0.0, s_in - settings.stop_short_m) if a > 0 else 0.0
        previous_free = out[-1].s_out_m + settings.release_m if out else 0.0
        if out and stop <= previous_free:
            prev = out[-1].headland
            raise HeadlandGeometryError(
                f"the route goes from headland {prev[1]} of parcel {prev[0]} into headland "
                f"{key[1]} of parcel {key[0]} with no room to stop between them "
                f"({stop - previous_free + settings.release_m:.1f} m): a vehicle holds one "
                "headland at a time")
        # the first visit: at once if the rover is (nearly) there already (its projection
        # may start a little before the reference)
        request = (max(previous_free, s_in - settings.request_ahead_m) if out
                   else s_in - settings.request_ahead_m if s_in > settings.request_ahead_m
                   else -math.inf)
        i_stop = int(np.searchsorted(s, stop))
        i_stop = min(i_stop, len(s) - 1)
        out.append(Visit(key, a, b, s_in, s_out, stop, request,
                         (float(x_map[i_stop]), float(y_map[i_stop]))))
    return tuple(out)


@dataclass
class VisitLog:
    """What happened at one visit (vehicle time, s)."""

    visit: Visit
    requested_s: float | None = None
    granted_s: float | None = None
    #: the first step the gate's limit was below the reference's speed while not granted
    held_from_s: float | None = None
    stopped_s: float = 0.0  # time at rest while held
    stopped_at_s_m: float | None = None  # where it stood (local arc length)
    released_s: float | None = None

    def to_dict(self, lane: Any = None) -> dict[str, Any]:
        v = self.visit
        waited = (None if self.held_from_s is None or self.granted_s is None
                  else self.granted_s - self.held_from_s)

        def r(value: float | None) -> float | None:
            return None if value is None else round(value, 3)

        return {"headland": {"parcel": v.headland[0], "side": v.headland[1]},
                "s_in_m": r(v.s_in_m), "s_out_m": r(v.s_out_m), "stop_s_m": r(v.stop_s_m),
                "stop_point": [round(v.stop_xy[0], 3), round(v.stop_xy[1], 3)],
                "requested_s": r(self.requested_s), "granted_s": r(self.granted_s),
                "held_from_s": r(self.held_from_s), "waited_s": r(waited),
                "stopped_s": round(self.stopped_s, 3),
                "stopped_at_s_m": r(self.stopped_at_s_m), "released_s": r(self.released_s),
                "lane": lane}


@dataclass(eq=False)
class HeadlandGating:
    """The per-step gate logic (module docstring). `top_speed_m_s`: the route's fastest
    reference speed (the braking zone starts where the limit drops below it)."""

    visits: tuple[Visit, ...]
    gate: HeadlandGate
    settings: GateSettings
    top_speed_m_s: float
    on_sync: Callable[[], None] | None = None
    log: list[VisitLog] = field(default_factory=list)
    #: why the job must stop (the gate lost before a grant), or None
    failure: str | None = None
    _next: int = 0
    _limit: float = math.inf
    _t_prev: float | None = None

    def __post_init__(self) -> None:
        self.log = [VisitLog(v) for v in self.visits]

    @property
    def holding(self) -> bool:
        """Held short of a headland (the limit is the gate's)."""
        return self._limit < self.top_speed_m_s

    def step(self, time_s: float, s_m: float, speed_m_s: float) -> float:
        """The speed limit for this step (inf: none)."""
        dt = 0.0 if self._t_prev is None else max(time_s - self._t_prev, 0.0)
        self._t_prev = time_s
        sync = False
        gate = self.gate
        # release what the track has left (it is inside the next lane)
        while self._next < len(self.visits):
            v, rec = self.visits[self._next], self.log[self._next]
            if rec.granted_s is None or s_m < v.s_out_m + self.settings.release_m:
                break
            gate.release(v.headland)
            rec.released_s = time_s
            self._next += 1
            sync = True
        wanted = math.inf
        if self._next < len(self.visits):
            v, rec = self.visits[self._next], self.log[self._next]
            if rec.requested_s is None and s_m >= v.request_s_m:
                gate.request(v.headland)
                rec.requested_s = time_s
                sync = True
            if rec.granted_s is None:
                if rec.requested_s is not None and gate.granted(v.headland):
                    rec.granted_s = time_s
                else:
                    wanted = math.sqrt(2.0 * self.settings.brake_m_s2
                                       * max(v.stop_s_m - s_m, 0.0))
                    lost = getattr(gate, "lost", None)
                    if lost and self.failure is None and wanted < self.top_speed_m_s:
                        self.failure = f"the headland gate was lost: {lost}"
        # rising at resume_m_s2 once the gate lets go; falling at once (the brake profile)
        limit = min(wanted, self._limit + self.settings.resume_m_s2 * dt)
        self._limit = limit if limit < self.top_speed_m_s else math.inf
        if self._next < len(self.visits):
            rec = self.log[self._next]
            if rec.granted_s is None and self._limit < self.top_speed_m_s:
                if rec.held_from_s is None:
                    rec.held_from_s = time_s
                if abs(speed_m_s) < self.settings.rest_speed_m_s:
                    rec.stopped_s += dt
                    rec.stopped_at_s_m = s_m
                sync = True  # polled every step while held: the grant is seen at once
        if sync and self.on_sync is not None:
            self.on_sync()
        return self._limit

    def released_all(self) -> bool:
        return self._next >= len(self.visits)

    def summary(self, lanes: Sequence[Any] = ()) -> dict[str, Any]:
        visits = [rec.to_dict(lanes[i] if i < len(lanes) else None)
                  for i, rec in enumerate(self.log)]
        waits = [v for v in visits if v["held_from_s"] is not None]
        return {"settings": {"margin_m": self.settings.margin_m,
                             "stop_short_m": self.settings.stop_short_m,
                             "request_ahead_m": self.settings.request_ahead_m,
                             "brake_m_s2": self.settings.brake_m_s2},
                "visits": visits, "waits": waits,
                "wait_s": round(sum((w["waited_s"] or 0.0) for w in waits), 3),
                "failure": self.failure}


__all__ = ["GateSettings", "HeadlandGating", "HeadlandGeometryError", "Visit", "VisitLog",
           "headland_visits"]
