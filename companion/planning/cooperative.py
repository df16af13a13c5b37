"""The in-field work split: which lanes the rover works and which the quadrotor, in what order,
and when, so that the two are never in the same headland at the same time (issue 11 §1.3).

Pure planning over a map folder (`companion map build`); no MAVLink. Inputs are the map's lanes
(`corridors.geojson`, carried out to a mouth in each headland as `lanes.lane_passes` does) and
its headlands (`rows.geojson`, features `kind: "headland"` with `parcel` and `side`).

**Estimated times** (stated models, not measurements; the closed loop's tracks are judged by
`companion.planning.cooccupancy`):

- rover: a lane at `RoverTiming.lane_speed_m_s` (the route planner's default); a headland turn
  from one lane's exit pose to the next lane's entry pose as the obstacle-free Reeds-Shepp
  bound with the route planner's radius and cost model (`curves.shortest_paths`, the estimate
  `route` uses for pairs it has not planned yet);
- quadrotor: a lane at `CopterTiming.lane_speed_m_s` (the paper's 3 m/s in the rows), a turn
  as the straight flight between the two mouths at `transit_speed_m_s` plus `turn_s` (stop,
  yaw about, go).

A vehicle is *in a headland* from where its lane line enters the headland polygon to where
the next lane line leaves it (the lane ends between the polygon's edge and the mouth count).

**The rule** (`split_work`):

1. every lane the rover does not fit (`lanes.lane_passes` refuses it) goes to the quadrotor;
2. the lanes the rover fits, across the parcel in order, are cut in two blocks, one edge's to
   the rover and the other's to the quadrotor: every cut and both edges are tried, and the one
   whose schedule finishes first (makespan, waits included) is kept; ties: fewer waits, then
   more lanes to the rover;
3. each vehicle's lanes are ordered by `order.choose_order` on its own turn times (both
   entry sides are tried: the schedule decides);
   Where the vehicles stand, when known (`starts_from`, `companion field --rover-start
   --copter-start`), narrows 2-3: the rover's edge is the one it stands nearer to than the
   quadrotor, and each vehicle enters its first lane from the headland it stands in (a
   quadrotor put down in one headland would otherwise cross the canopy to the other);
4. `schedule`: the two vehicles' headland visits are each a reservation of that headland; they
   are granted in order of request, never overlapping and `gap_s` apart. A vehicle whose
   headland is taken waits *inside its lane*, stopped short of the headland (for the first
   lane: before entering the field), until it is free: every wait is a `Segment` of kind
   "wait", saying where and for whom. A vehicle holds at most one headland at a time and waits
   only where it holds none, so the schedule cannot deadlock.

Before the first lane a vehicle enters its first headland from outside (`enter`), and after
its last lane it leaves the headland it comes out in within `leave_s` (`leave`): the rover
drives to its parking spot, the quadrotor climbs away.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import LineString, Point, shape
from shapely.geometry.base import BaseGeometry

from companion.planning.curves import CostModel, shortest_paths
from companion.planning.errors import MapFolderError, PlanningError, RouteError
from companion.planning.lanes import lane_passes
from companion.planning.mapdata import MapLane, VineyardMap
from companion.planning.order import choose_order
from companion.planning.route import RouteSettings
from companion.planning.vehicle import RoverGeometry

FloatArray = NDArray[np.float64]
HeadlandKey = tuple[int, str]  # (parcel, side)
LaneKey = tuple[int, int]  # (parcel, lane)
VEHICLES = ("rover", "copter")
SIDES = ("start", "end")
OTHER = {"start": "end", "end": "start"}


# ------------------------------------------------------------------------------ the inputs


@dataclass(frozen=True, eq=False)
class Headland:
    """One headland: the turning area at one side of a parcel (local frame of the map)."""

    parcel: int
    side: str
    area: BaseGeometry

    @property
    def key(self) -> HeadlandKey:
        return (self.parcel, self.side)


@dataclass(frozen=True, eq=False)
class LaneWork:
    """One lane to work: its line from the start-side mouth to the end-side mouth (local
    frame), whether the rover fits it (and why not), and the length of each end of the line
    that lies inside that side's headland."""

    parcel: int
    lane: int
    line: FloatArray
    rover_fits: bool
    in_headland_m: dict[str, float]
    why_not_rover: str = ""

    @property
    def key(self) -> LaneKey:
        return (self.parcel, self.lane)

    @property
    def length_m(self) -> float:
        return float(np.hypot(*np.diff(self.line, axis=0).T).sum())

    @property
    def inner_m(self) -> float:
        """The length between the two headlands."""
        return max(0.0, self.length_m - sum(self.in_headland_m.values()))

    def mouth(self, side: str) -> FloatArray:
        return self.line[0] if side == "start" else self.line[-1]

    def outward_rad(self, side: str) -> float:
        d = self.line[0] - self.line[1] if side == "start" else self.line[-1] - self.line[-2]
        return math.atan2(float(d[1]), float(d[0]))


@dataclass(frozen=True)
class RoverTiming:
    lane_speed_m_s: float = RouteSettings().lane_speed_m_s
    turn_radius_m: float = RouteSettings().rrt.radius_m
    cost: CostModel = field(default_factory=lambda: RouteSettings().cost)
    leave_s: float = 10.0

    def __post_init__(self) -> None:
        _positive(self, ("lane_speed_m_s", "turn_radius_m", "leave_s"))


@dataclass(frozen=True)
class CopterTiming:
    lane_speed_m_s: float = 3.0  # docs/paper.md: cruise 3 m/s in the rows
    transit_speed_m_s: float = 3.0
    turn_s: float = 4.0
    leave_s: float = 5.0

    def __post_init__(self) -> None:
        _positive(self, ("lane_speed_m_s", "transit_speed_m_s", "turn_s", "leave_s"))


@dataclass(frozen=True)
class SplitSettings:
    rover: RoverTiming = field(default_factory=RoverTiming)
    copter: CopterTiming = field(default_factory=CopterTiming)
    #: wall of time between two vehicles' stays in one headland
    gap_s: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gap_s) and self.gap_s >= 0.0):
            raise ValueError(f"SplitSettings.gap_s must be >= 0, got {self.gap_s!r}")


def _positive(obj: object, names: Sequence[str]) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{type(obj).__name__}.{name} must be > 0, got {value!r}")


def read_headlands(m: VineyardMap) -> tuple[Headland, ...]:
    """The headland polygons of the map folder `m` was read from (rows.geojson), in the map's
    local frame. MapFolderError naming the file when it has none or a bad one."""
    path = f"{m.source}/rows.geojson"
    try:
        with open(path) as f:
            data = json.load(f)
    except OSError as exc:
        raise MapFolderError(path, f"cannot read: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise MapFolderError(path, f"line {exc.lineno}: not JSON: {exc.msg}") from exc
    out = []
    for k, feature in enumerate(data.get("features", []) if isinstance(data, dict) else []):
        props = feature.get("properties") or {}
        if props.get("kind") != "headland":
            continue
        try:
            geom = shape(feature["geometry"])
            parcel, side = int(props["parcel"]), str(props["side"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise MapFolderError(path, f"feature {k}: bad headland: {exc}") from exc
        if side not in SIDES or geom.geom_type not in ("Polygon", "MultiPolygon"):
            raise MapFolderError(path, f"feature {k}: a headland is a (Multi)Polygon with "
                                       f"side start or end, not {geom.geom_type} {side!r}")
        out.append(Headland(parcel, side, _to_local(m, geom)))
    if not out:
        raise MapFolderError(path, "no headland polygons (kind: headland)")
    return tuple(out)


def _to_local(m: VineyardMap, geom: BaseGeometry) -> BaseGeometry:
    def local(lonlat: FloatArray) -> FloatArray:
        return np.column_stack(m.from_lonlat(lonlat[:, 0], lonlat[:, 1]))

    return shapely.transform(geom, local)


def lane_works(m: VineyardMap, headlands: Sequence[Headland],
               geometry: RoverGeometry | None = None) -> list[LaneWork]:
    """Every lane of the map as a LaneWork: the rover's lane line when it fits (`lanes`),
    else the corridor's centre line carried straight out of its ends by as much as the rover's
    lanes are on average (at least 3 m), for the quadrotor."""
    g = geometry if geometry is not None else RoverGeometry()
    by_key = {h.key: h for h in headlands}
    fitted: list[tuple[MapLane, FloatArray | None, str]] = []
    for lane in m.lanes:
        try:
            (lp,) = lane_passes(dataclasses.replace(m, lanes=(lane,)), g)
            fitted.append((lane, lp.line, ""))
        except RouteError as exc:
            fitted.append((lane, None, str(exc)))
    extra = [float(np.hypot(*(line[0] - lane.centre[0]))) for lane, line, _ in fitted
             if line is not None]
    reach = max(3.0, float(np.mean(extra))) if extra else 3.0
    out = []
    for lane, line, why in fitted:
        if line is None:
            line = _carried_out(lane.centre, reach)
        ends = {side: _inside_length(line, side, by_key.get((lane.parcel, side)))
                for side in SIDES}
        out.append(LaneWork(lane.parcel, lane.lane, line, not why, ends, why))
    return out


def _carried_out(c: FloatArray, reach_m: float) -> FloatArray:
    def direction(a: FloatArray, b: FloatArray) -> FloatArray:
        d = a - b
        return np.asarray(d / max(float(np.hypot(*d)), 1e-12), float)
    # the end tangents from the chords over the last ~3 m (the map's line is a few cm noisy)
    k = max(1, min(len(c) - 1, int(np.searchsorted(
        np.cumsum(np.hypot(*np.diff(c, axis=0).T)), 3.0)) + 1))
    start = c[0] + reach_m * direction(c[0], c[k])
    end = c[-1] + reach_m * direction(c[-1], c[-1 - k])
    return np.vstack([start, c, end])


def _inside_length(line: FloatArray, side: str, headland: Headland | None) -> float:
    """The length of the line's `side` end that lies inside the headland: from the mouth back
    to where the line first leaves the polygon."""
    if headland is None:
        return 0.0
    pts = line if side == "start" else line[::-1]
    geom = LineString(pts)
    outside = geom.difference(headland.area)
    if outside.is_empty:
        return float(geom.length)
    # the distance along the line from the mouth to the first point outside
    first = min((geom.project(p) for p in _points(outside)), default=geom.length)
    return float(first)


def _points(g: BaseGeometry) -> list[Point]:
    if hasattr(g, "geoms"):
        return [Point(c) for part in g.geoms for c in part.coords]
    return [Point(c) for c in g.coords]


# ------------------------------------------------------------------------------ estimates


def lane_time_s(vehicle: str, lane: LaneWork, s: SplitSettings, part: str = "inner") -> float:
    speed = s.rover.lane_speed_m_s if vehicle == "rover" else s.copter.lane_speed_m_s
    length = lane.inner_m if part == "inner" else lane.in_headland_m[part]
    return length / speed


def turn_time_s(vehicle: str, a: LaneWork, side: str, b: LaneWork, s: SplitSettings) -> float:
    """Mouth to mouth: from leaving `a` on `side` to entering `b` on the same side (module
    docstring)."""
    pa, pb = a.mouth(side), b.mouth(side)
    if vehicle == "copter":
        return float(np.hypot(*(pb - pa))) / s.copter.transit_speed_m_s + s.copter.turn_s
    start = np.array([pa[0], pa[1], a.outward_rad(side)])
    goal = np.array([pb[0], pb[1], b.outward_rad(side) + math.pi])
    r = s.rover
    paths = shortest_paths(start[None], goal[None], r.turn_radius_m, r.cost, True, 1, True)
    return float(paths.cost_s[0])


def transit_time_s(vehicle: str, a: LaneWork, side_a: str, b: LaneWork, side_b: str,
                   s: SplitSettings) -> float:
    """Between parcels: from leaving `a` on `side_a` to entering `b` on `side_b`."""
    if a.parcel == b.parcel and side_a == side_b:
        return turn_time_s(vehicle, a, side_a, b, s)
    pa, pb = a.mouth(side_a), b.mouth(side_b)
    if vehicle == "copter":
        return float(np.hypot(*(pb - pa))) / s.copter.transit_speed_m_s + s.copter.turn_s
    start = np.array([pa[0], pa[1], a.outward_rad(side_a)])
    goal = np.array([pb[0], pb[1], b.outward_rad(side_b) + math.pi])
    r = s.rover
    return float(shortest_paths(start[None], goal[None], r.turn_radius_m, r.cost, True, 1,
                                True).cost_s[0])


# ------------------------------------------------------------------------------ the plan


@dataclass(frozen=True)
class Segment:
    """One piece of a vehicle's timeline (times in seconds from the start of the phase)."""

    vehicle: str
    kind: str  # "enter", "lane", "turn", "transit", "leave", "wait"
    start_s: float
    end_s: float
    headland: HeadlandKey | None = None  # the headland it occupies (None: none)
    lane: LaneKey | None = None  # the lane driven, or the next lane (turn, enter, wait)
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"vehicle": self.vehicle, "kind": self.kind, "start_s": round(self.start_s, 3),
                "end_s": round(self.end_s, 3),
                "headland": None if self.headland is None else
                {"parcel": self.headland[0], "side": self.headland[1]},
                "lane": None if self.lane is None else
                {"parcel": self.lane[0], "lane": self.lane[1]}, "note": self.note}


@dataclass(frozen=True)
class VehicleWork:
    """A vehicle's lanes in working order, and the side each is entered from."""

    vehicle: str
    lanes: tuple[LaneKey, ...]
    entry_sides: tuple[str, ...]


@dataclass(frozen=True)
class CooperativePlan:
    work: dict[str, VehicleWork]
    segments: tuple[Segment, ...]  # both vehicles, by start time
    rule: str
    makespan_s: float
    estimated_busy_s: dict[str, float]
    candidates: int

    @property
    def waits(self) -> tuple[Segment, ...]:
        return tuple(s for s in self.segments if s.kind == "wait")

    def timeline(self, vehicle: str) -> tuple[Segment, ...]:
        return tuple(s for s in self.segments if s.vehicle == vehicle)

    def headland_visits(self) -> dict[HeadlandKey, list[tuple[str, float, float]]]:
        out: dict[HeadlandKey, list[tuple[str, float, float]]] = {}
        for seg in self.segments:
            if seg.headland is not None and seg.kind != "wait":
                out.setdefault(seg.headland, []).append((seg.vehicle, seg.start_s, seg.end_s))
        return {k: sorted(v, key=lambda x: x[1]) for k, v in out.items()}

    def to_dict(self) -> dict[str, Any]:
        return {"rule": self.rule, "makespan_s": round(self.makespan_s, 3),
                "candidates": self.candidates,
                "estimated_busy_s": {k: round(v, 3) for k, v in self.estimated_busy_s.items()},
                "work": {v: {"lanes": [list(k) for k in w.lanes],
                             "entry_sides": list(w.entry_sides)} for v, w in self.work.items()},
                "waits": [w.to_dict() for w in self.waits],
                "segments": [s.to_dict() for s in self.segments]}


@dataclass(frozen=True)
class _Step:
    kind: str
    duration_s: float
    headland: HeadlandKey | None
    lane: LaneKey | None
    note: str = ""


def _steps(vehicle: str, work: VehicleWork, lanes: dict[LaneKey, LaneWork],
           s: SplitSettings) -> list[_Step]:
    """A vehicle's timeline before scheduling: durations and the headland each piece is in."""
    out: list[_Step] = []
    leave_s = s.rover.leave_s if vehicle == "rover" else s.copter.leave_s
    seq = [lanes[k] for k in work.lanes]
    for i, (lane, entry) in enumerate(zip(seq, work.entry_sides, strict=True)):
        exit_side = OTHER[entry]
        if i == 0:
            out.append(_Step("enter", lane_time_s(vehicle, lane, s, entry),
                             (lane.parcel, entry), lane.key, f"into lane {lane.lane}"))
        out.append(_Step("lane", lane_time_s(vehicle, lane, s), None, lane.key))
        here = (lane.parcel, exit_side)
        if i + 1 == len(seq):
            out.append(_Step("leave", lane_time_s(vehicle, lane, s, exit_side) + leave_s,
                             here, lane.key, "out of the field"))
            break
        nxt, nxt_entry = seq[i + 1], work.entry_sides[i + 1]
        there = (nxt.parcel, nxt_entry)
        if here == there:
            out.append(_Step("turn", lane_time_s(vehicle, lane, s, exit_side)
                             + turn_time_s(vehicle, lane, exit_side, nxt, s)
                             + lane_time_s(vehicle, nxt, s, nxt_entry), here, nxt.key,
                             f"lane {lane.lane} to lane {nxt.lane}"))
        else:  # to another parcel: out of one headland, across, into the other
            out.append(_Step("turn", lane_time_s(vehicle, lane, s, exit_side), here, nxt.key,
                             f"out of lane {lane.lane}"))
            out.append(_Step("transit",
                             transit_time_s(vehicle, lane, exit_side, nxt, nxt_entry, s),
                             None, nxt.key, f"to parcel {nxt.parcel}"))
            out.append(_Step("enter", lane_time_s(vehicle, nxt, s, nxt_entry), there,
                             nxt.key, f"into lane {nxt.lane}"))
    return out


def schedule(works: dict[str, VehicleWork], lanes: dict[LaneKey, LaneWork],
             s: SplitSettings) -> list[Segment]:
    """Both vehicles' timelines with the headland reservations (module docstring, 4)."""
    steps = {v: _steps(v, w, lanes, s) for v, w in works.items() if w.lanes}
    pos = dict.fromkeys(steps, 0)
    now = dict.fromkeys(steps, 0.0)
    free_at: dict[HeadlandKey, tuple[float, str]] = {}
    out: list[Segment] = []

    def run_free(v: str) -> None:
        # the pieces outside any headland go on at once
        while pos[v] < len(steps[v]) and steps[v][pos[v]].headland is None:
            st = steps[v][pos[v]]
            out.append(Segment(v, st.kind, now[v], now[v] + st.duration_s, None, st.lane,
                               st.note))
            now[v] += st.duration_s
            pos[v] += 1

    for v in steps:
        run_free(v)
    while True:
        pending = [v for v in steps if pos[v] < len(steps[v])]
        if not pending:
            break
        # the earliest request first (ties: the order of VEHICLES)
        v = min(pending, key=lambda k: (now[k], VEHICLES.index(k) if k in VEHICLES else 9))
        # the block of consecutive headland pieces is reserved at once
        block = []
        i = pos[v]
        while i < len(steps[v]) and steps[v][i].headland is not None:
            block.append(steps[v][i])
            i += 1
        start = now[v]
        offset = 0.0
        for st in block:
            assert st.headland is not None
            held = free_at.get(st.headland)
            if held is not None and held[1] != v:
                start = max(start, held[0] + s.gap_s - offset)
            offset += st.duration_s
        if start > now[v] + 1e-9:
            first = block[0]
            assert first.headland is not None
            other = free_at[first.headland][1] if first.headland in free_at else "?"
            where = ("before entering the field" if first.kind == "enter" and pos[v] == 0
                     else "stopped in the lane short of the headland")
            out.append(Segment(v, "wait", now[v], start, None, first.lane,
                               f"{where}: headland {first.headland[1]} of parcel "
                               f"{first.headland[0]} is taken by the {other}"))
        t = start
        for st in block:
            assert st.headland is not None
            out.append(Segment(v, st.kind, t, t + st.duration_s, st.headland, st.lane,
                               st.note))
            t += st.duration_s
            free_at[st.headland] = (t, v)
        now[v] = t
        pos[v] = i
        run_free(v)
    return sorted(out, key=lambda seg: (seg.start_s, seg.vehicle))


class _Estimates:
    """Turn times and orders, each computed once per split (the cuts share them)."""

    def __init__(self, lanes: dict[LaneKey, LaneWork], s: SplitSettings) -> None:
        self.lanes = lanes
        self.s = s
        self._turns: dict[tuple[str, LaneKey, str, LaneKey], float] = {}
        self._orders: dict[tuple[str, tuple[LaneKey, ...], str], VehicleWork] = {}

    def turn_s(self, vehicle: str, a: LaneWork, side: str, b: LaneWork) -> float:
        key = (vehicle, a.key, side, b.key)
        if key not in self._turns:
            self._turns[key] = turn_time_s(vehicle, a, side, b, self.s)
        return self._turns[key]

    def order(self, vehicle: str, keys: list[LaneKey], first_side: str) -> VehicleWork:
        key = (vehicle, tuple(keys), first_side)
        if key not in self._orders:
            self._orders[key] = _order(vehicle, keys, self, first_side)
        return self._orders[key]


def _order(vehicle: str, keys: list[LaneKey], est: _Estimates, first_side: str
           ) -> VehicleWork:
    """The vehicle's lanes parcel by parcel, each parcel's by `order.choose_order` on its
    turn times; the first lane entered from `first_side`."""
    lanes = est.lanes
    out_keys: list[LaneKey] = []
    sides: list[str] = []
    side = first_side
    for parcel in sorted({k[0] for k in keys}):
        ls = [lanes[k] for k in sorted(keys) if k[0] == parcel]
        n = len(ls)
        cost = {sd: np.array([[0.0 if i == j else est.turn_s(vehicle, ls[i], sd, ls[j])
                               for j in range(n)] for i in range(n)]) for sd in SIDES}
        start_cost = {sd: np.zeros(n) + (0.0 if sd == side else 1e6) for sd in SIDES}
        best, _ = choose_order(n, cost, start_cost)
        entry = best.entry_sides()
        for idx, sd in zip(best.lanes, entry, strict=True):
            out_keys.append(ls[idx].key)
            sides.append(sd)
        side = OTHER[entry[-1]]
    return VehicleWork(vehicle, tuple(out_keys), tuple(sides))


def start_side(headlands: Sequence[Headland], xy: FloatArray) -> str:
    """The side of the headland nearest to `xy` (inside one: that one's) — where a vehicle
    standing at `xy` enters its first lane from: a vehicle put down in one headland does not
    start by crossing the rows to the other (the quadrotor would fly through the canopy)."""
    if not headlands:
        raise PlanningError("the map has no headlands to start from")
    p = Point(float(xy[0]), float(xy[1]))
    return min(headlands, key=lambda h: h.area.distance(p)).side


@dataclass(frozen=True)
class Starts:
    """What is known of where the vehicles stand (`starts_from`): the side each enters its
    first lane from, and whether the rover takes the first edge's lanes (None: either)."""

    sides: dict[str, str] = field(default_factory=dict)
    rover_first: bool | None = None


def starts_from(headlands: Sequence[Headland], lanes: Sequence[LaneWork],
                xy: dict[str, FloatArray]) -> Starts:
    """`Starts` for the vehicles standing at `xy` (the map's local frame; those known): each
    enters from its nearest headland (`start_side`), and the rover takes the edge it stands
    nearer to than the quadrotor does (alone: the nearer edge), so neither crosses the
    parcel to begin."""
    fits = sorted((ln for ln in lanes if ln.rover_fits), key=lambda ln: ln.key)
    sides = {v: start_side(headlands, p) for v, p in xy.items()}
    if not fits or "rover" not in xy:
        return Starts(sides)

    def lean(p: FloatArray) -> float:  # > 0: nearer the first edge
        pt = Point(float(p[0]), float(p[1]))
        return (LineString(fits[-1].line).distance(pt) - LineString(fits[0].line).distance(pt))

    other = lean(xy["copter"]) if "copter" in xy else 0.0
    return Starts(sides, lean(xy["rover"]) >= other)


def split_work(lanes: Sequence[LaneWork], settings: SplitSettings | None = None,
               starts: Starts | None = None) -> CooperativePlan:
    """Assign, order and schedule every lane (module docstring: the rule) under what is
    known of the vehicles' starts (`starts_from`). PlanningError when there are no lanes."""
    s = settings if settings is not None else SplitSettings()
    if not lanes:
        raise PlanningError("no lanes to split")
    known = starts if starts is not None else Starts()
    given = known.sides
    for v, side in given.items():
        if v not in VEHICLES or side not in SIDES:
            raise PlanningError(f"start side {v}={side!r}: a vehicle of {VEHICLES} and a "
                                f"side of {SIDES}")
    by_key = {ln.key: ln for ln in lanes}
    forced = sorted(ln.key for ln in lanes if not ln.rover_fits)
    fits = sorted(ln.key for ln in lanes if ln.rover_fits)
    best: tuple[tuple[float, int, int], CooperativePlan] | None = None
    candidates = 0
    est = _Estimates(by_key, s)
    cuts = range(len(fits) + 1)
    firsts = [tuple(given.get(v, sd) for v, sd in zip(VEHICLES, pair, strict=True))
              for pair in itertools.product(SIDES, SIDES)]
    edges = (True, False) if known.rover_first is None else (known.rover_first,)
    for k, rover_first, sides in itertools.product(cuts, edges,
                                                   sorted(set(firsts), key=firsts.index)):
        rover_keys = fits[:k] if rover_first else fits[len(fits) - k:]
        copter_keys = sorted(set(fits) - set(rover_keys) | set(forced))
        works = {"rover": est.order("rover", rover_keys, sides[0]) if rover_keys
                 else VehicleWork("rover", (), ()),
                 "copter": est.order("copter", copter_keys, sides[1]) if copter_keys
                 else VehicleWork("copter", (), ())}
        segments = schedule(works, by_key, s)
        candidates += 1
        makespan = max(seg.end_s for seg in segments)
        waits = sum(1 for seg in segments if seg.kind == "wait")
        score = (round(makespan, 6), waits, -len(rover_keys))
        if best is None or score < best[0]:
            busy = {v: sum(seg.end_s - seg.start_s for seg in segments
                           if seg.vehicle == v and seg.kind != "wait") for v in VEHICLES}
            rule = (f"the quadrotor takes the {len(forced)} lane(s) the rover does not fit; "
                    f"of the {len(fits)} the rover fits, the rover takes "
                    f"{len(rover_keys)} from the {'first' if rover_first else 'last'} edge "
                    f"and the quadrotor the rest: of every cut and edge, the earliest "
                    f"finish with both never in one headland at once ({s.gap_s:g} s apart)")
            best = (score, CooperativePlan(works, tuple(segments), rule, makespan, busy, 0))
    assert best is not None
    return dataclasses.replace(best[1], candidates=candidates)


def plan_cooperative(m: VineyardMap, settings: SplitSettings | None = None,
                     geometry: RoverGeometry | None = None,
                     starts: dict[str, FloatArray] | None = None) -> CooperativePlan:
    """`split_work` on a map read with `mapdata.load_map`; `starts`: where a vehicle stands
    (the map's local frame), for those whose start is known."""
    headlands = read_headlands(m)
    lanes = lane_works(m, headlands, geometry)
    return split_work(lanes, settings, starts_from(headlands, lanes, starts or {}))


__all__ = ["CooperativePlan", "CopterTiming", "Headland", "LaneWork", "RoverTiming",
           "Segment", "SplitSettings", "Starts", "VehicleWork", "lane_works", "plan_cooperative",
           "read_headlands", "schedule", "split_work", "start_side", "starts_from"]
