"""The quadrotor's in-row route (paper §4.2.1; issue 10): the rover's lanes and lane order,
with the quadrotor's own rules.

* Lanes: the map's corridors through `lanes.lane_passes`, the same lane extractor as the
  rover's, but on the mid-line of the two row axes (no sideways shift: the quadrotor keeps
  its distance from the row *axes*, >= `min_row_distance_m`, where the rover keeps its
  footprint off the canopy), carried straight out of the rows to a mouth in each headland
  (beyond the farther row end by the map's row-end keep-out, half the rotor span and
  `mouth_extra_m`). Each lane is simplified (Douglas-Peucker, `simplify_m`): the map's
  centre line is a few centimetres noisy, and every vertex would be a corner to round.
* Turns: a quadrotor turns on the spot, so there is no multi-point turn and no turning
  radius to respect: from a lane's mouth straight out to a headland line common to both
  mouths, across it, and straight into the next lane (three legs, 90° corners that the
  reference rounds with its small arcs, `companion.guidance.copter_reference`).
* Order: `order.choose_order` on the time of those connections (the boustrophedon wins for
  parallel lanes: the nearest lane is the cheapest turn); directions alternate.
* Start: from `start_xy` (home) a straight transit to the first lane's mouth; without one
  the route starts at that mouth.
* A work order (`order`: the cooperative split's lanes for the quadrotor, `companion.coop.work`)
  replaces the order's choice: exactly those lanes, in that order, each entered from its
  stated side, with the same turns and transits. Two lanes of one parcel one after the other
  must be joined through a headland (the next entered on the side the last one leaves by):
  a crossing over the rows at lane height would not keep the 1 m from the row axes, and a
  transit over the canopy between lanes is not built (`RouteError` says which lanes).

The route is checked as it will be flown: the 2D path with its corners rounded (the reference
builder on flat ground) stays >= `min_row_distance_m` from every row axis and inside the
parcel (the grid's OUTSIDE cells); else `RouteError` names where.

Frames: the planning frame of `mapdata` (x east, y north of the map's CRS, origin at the
grid's north-west corner); `CopterRoute.lonlat()` gives WGS-84.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from companion.guidance.copter_reference import (
    CopterPhase,
    CopterReferenceSettings,
    build_copter_reference,
)
from companion.planning.errors import RouteError, StartPoseError
from companion.planning.lanes import LanePass, lane_passes
from companion.planning.mapdata import VineyardMap
from companion.planning.order import Order, choose_order
from companion.planning.vehicle import RoverGeometry

FloatArray = NDArray[np.float64]
OTHER = {"start": "end", "end": "start"}
LaneKey = tuple[int, int]  # (parcel, lane), as corridors.geojson numbers them


@dataclass(frozen=True)
class CopterProfile:
    """The quadrotor as the route planner sees it.

    - `span_m`: rotor tip to tip (the Q4T's 620 mm motor diagonal plus a 15-inch propeller:
      ≈ 1.0 m), the footprint the lane mouths must fit in the headland;
    - `min_row_distance_m`: the paper's ">= 1 m from the rows" (§4.2.1), from the row axes;
    - `speed_m_s`: the cruise speed; `turn_speed_m_s`: the speed in the headland corners
      (the reference's arcs: √(1.5 m/s² · 1 m)), both only for the order's time estimate;
    - `simplify_m`: Douglas-Peucker tolerance of the lane lines;
    - `mouth_extra_m`: beyond the row end keep-out and half the span, to the mouth;
    - `max_lanes`: fly only the first N lanes of the order (None: all).
    """

    span_m: float = 1.0
    min_row_distance_m: float = 1.0
    speed_m_s: float = 3.0
    turn_speed_m_s: float = 1.22
    simplify_m: float = 0.05
    mouth_extra_m: float = 2.5
    max_lanes: int | None = None

    def __post_init__(self) -> None:
        for name in ("span_m", "min_row_distance_m", "speed_m_s", "turn_speed_m_s",
                     "simplify_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"CopterProfile.{name} must be > 0, got {value!r}")
        if not (math.isfinite(self.mouth_extra_m) and self.mouth_extra_m >= 0):
            raise ValueError("CopterProfile.mouth_extra_m must be >= 0")
        if self.max_lanes is not None and (isinstance(self.max_lanes, bool)
                                           or not isinstance(self.max_lanes, int)
                                           or self.max_lanes < 1):
            raise ValueError(f"CopterProfile.max_lanes must be None or >= 1, got "
                             f"{self.max_lanes!r}")

    def footprint(self) -> RoverGeometry:
        """The span as a square footprint, for the lane mouths' clearance checks (one disc
        covers it)."""
        return RoverGeometry(length_m=self.span_m, width_m=self.span_m, front_axle_m=0.0,
                             rear_axle_m=self.span_m / 2, track_m=self.span_m,
                             footprint_discs=1)


@dataclass(frozen=True, eq=False)
class CopterLeg:
    """One straight piece of the route: `kind` "transit", "lane" or "turn"; for a lane its
    (parcel, lane) key and the side it is entered from."""

    kind: str
    start: FloatArray
    end: FloatArray
    lane: tuple[int, int] | None = None
    from_side: str | None = None

    @property
    def length_m(self) -> float:
        return float(np.hypot(*(self.end - self.start)))


@dataclass(frozen=True, eq=False)
class CopterRoute:
    """The route (planning frame) and how it was chosen."""

    map: VineyardMap
    profile: CopterProfile
    points: FloatArray  # K × 2, the route's vertices: start, then every leg's end
    legs: tuple[CopterLeg, ...]
    passes: tuple[LanePass, ...]  # in flying order
    entry_sides: tuple[str, ...]
    orders: tuple[dict[str, Any], ...]
    start_source: str
    min_row_distance_m: float  # of the rounded path, from any row axis
    lanes_available: int

    @property
    def length_m(self) -> float:
        return float(np.hypot(*np.diff(self.points, axis=0).T).sum())

    @property
    def start(self) -> FloatArray:
        return self.points[0]

    def lonlat(self) -> tuple[FloatArray, FloatArray]:
        return self.map.to_lonlat(self.points[:, 0], self.points[:, 1])


def _simplified(line: FloatArray, tolerance_m: float) -> FloatArray:
    out = np.asarray(shapely.LineString(line).simplify(tolerance_m, preserve_topology=False)
                     .coords, float)
    return out if len(out) >= 2 else line[[0, -1]]


def headland_path(a: LanePass, b: LanePass, side: str, min_leg_m: float = 0.3) -> FloatArray:
    """From lane `a`'s mouth on `side` to lane `b`'s mouth on the same side: out along `a`'s
    outward direction to a line through the farther mouth, across, and in (the vertices,
    first and last the mouths). An out or in leg shorter than `min_leg_m` is left out (the
    crossing then runs slightly askew): a corner that close to the next would be rounded
    with a tiny arc, flown slowly."""
    pa, pb = a.mouth(side), b.mouth(side)
    heading = a.outward_rad(side)
    u = np.array([math.cos(heading), math.sin(heading)])
    sb = float(np.dot(pb - pa, u))
    s = max(0.0, sb)
    pts = [pa]
    if s >= min_leg_m:
        pts.append(pa + s * u)
    if s - sb >= min_leg_m:
        pts.append(pb + (s - sb) * u)
    pts.append(pb)
    return np.array(pts)


def _path_length(p: FloatArray) -> float:
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def _order_costs(lanes: list[LanePass], profile: CopterProfile) -> dict[str, FloatArray]:
    """Seconds from leaving lane i on a side to entering lane j on that side."""
    n = len(lanes)
    cost: dict[str, FloatArray] = {}
    for side in ("start", "end"):
        c = np.full((n, n), np.inf)
        for i in range(n):
            for j in range(n):
                if i != j:
                    c[i, j] = _path_length(headland_path(lanes[i], lanes[j], side)) \
                        / profile.turn_speed_m_s
        cost[side] = c
    return cost


def _row_distance(m: VineyardMap, xy: FloatArray) -> tuple[FloatArray, NDArray[np.intp]]:
    """Distance of each point to the nearest row axis, and that row's index in `m.rows`."""
    points = shapely.points(xy[:, 0], xy[:, 1])
    tree = shapely.STRtree([shapely.LineString(row.axis) for row in m.rows])
    (pi, ri), dist = tree.query_nearest(points, return_distance=True, all_matches=False)
    best = np.full(len(xy), np.inf)
    which = np.full(len(xy), -1, np.intp)
    best[pi] = dist
    which[pi] = ri
    return best, which


def flown_path(points: FloatArray) -> tuple[FloatArray, NDArray[np.int_]]:
    """The route's 2D path with its corners rounded as the quadrotor's reference flies them
    (the reference builder on flat ground), and each sample's phase; only the in-row part
    (before the climb to the return)."""
    ref = build_copter_reference(points[:, ::-1], lambda n, e: np.zeros(np.shape(n)),
                                 settings=CopterReferenceSettings())
    pos = ref.trajectory.position_ned_m
    in_row = np.flatnonzero(ref.phase == int(CopterPhase.CLIMB))
    end = int(in_row[0]) if in_row.size else len(pos)
    return np.column_stack([pos[:end, 1], pos[:end, 0]]), ref.phase[:end]


def check_route(m: VineyardMap, points: FloatArray, profile: CopterProfile) -> float:
    """The least distance of the flown path from any row axis; `RouteError` when it is
    below `min_row_distance_m` or leaves the parcel."""
    xy, _phase = flown_path(points)
    dist, which = _row_distance(m, xy)
    worst = int(np.argmin(dist))
    if dist[worst] < profile.min_row_distance_m - 1e-9:
        row = m.rows[int(which[worst])]
        raise RouteError(f"the route passes {dist[worst]:.2f} m from row {row.id} (parcel "
                         f"{row.parcel}) at ({xy[worst, 0]:.1f}, {xy[worst, 1]:.1f}) (local "
                         f"frame): the quadrotor keeps {profile.min_row_distance_m:g} m")
    value = m.value_at(xy[:, 0], xy[:, 1])
    out = np.flatnonzero((value < 0) | (value == m.values["outside"]))
    if out.size:
        i = int(out[0])
        raise RouteError(f"the route leaves the parcel at ({xy[i, 0]:.1f}, {xy[i, 1]:.1f}) "
                         "(local frame)")
    return float(dist[worst])


def plan_copter_route(m: VineyardMap, profile: CopterProfile | None = None,
                      start_xy: FloatArray | None = None,
                      order: Sequence[tuple[LaneKey, str]] | None = None) -> CopterRoute:
    """The quadrotor's route through `m` (module docstring). `start_xy`: home (planning
    frame), or None to start at the first lane's mouth. `order`: the lanes to fly, in order,
    each with the side it is entered from (a work order); None: every lane, in the order
    `choose_order` finds."""
    p = profile if profile is not None else CopterProfile()
    start = None
    if start_xy is not None:
        start = np.asarray(start_xy, float).reshape(2)
        value = int(m.value_at(start[:1], start[1:])[0])
        if value < 0 or value == m.values["outside"]:
            raise StartPoseError("the start is outside the parcel (off the map's boundary)")
        if value == m.values["row"]:
            raise StartPoseError("the start is inside a vine row")
    passes = []
    for ln in lane_passes(m, p.footprint(), mouth_extra_m=p.mouth_extra_m, centre_reach_m=0.0):
        passes.append(LanePass(ln.parcel, ln.lane, ln.rows, _simplified(ln.line, p.simplify_m),
                               ln.spacing_m, ln.width_m, ln.min_clearance_m))
    if not passes:
        raise RouteError(f"{m.source}: no lane the quadrotor fits")
    plan_order: list[tuple[LanePass, str]] = []
    orders: list[dict[str, Any]] = []
    if order is not None:
        plan_order = _work_order(m, passes, order)
        orders.append({"chosen": "work order",
                       "lanes": [[ln.parcel, ln.lane, sd] for ln, sd in plan_order]})
    else:
        by_parcel: dict[int, list[LanePass]] = {}
        for ln in passes:
            by_parcel.setdefault(ln.parcel, []).append(ln)
        here = start
        for parcel in sorted(by_parcel):
            lanes = sorted(by_parcel[parcel], key=lambda ln: ln.lane)
            cost = _order_costs(lanes, p)
            start_cost = None
            if here is not None:
                start_cost = {side: np.array([float(np.hypot(*(ln.mouth(side) - here)))
                                              / p.speed_m_s for ln in lanes])
                              for side in ("start", "end")}
            chosen, scores = choose_order(len(lanes), cost, start_cost)
            plan_order += [(lanes[i], sd) for i, sd in
                           zip(chosen.lanes, chosen.entry_sides(), strict=True)]
            orders.append(_order_info(parcel, lanes, chosen, scores))
            last, side = plan_order[-1]
            here = last.mouth(OTHER[side])
    available = len(plan_order)
    if p.max_lanes is not None:
        plan_order = plan_order[:p.max_lanes]
    first, first_side = plan_order[0]
    if start is None:
        start = first.mouth(first_side)
        start_source = (f"default: the mouth of lane {first.lane} (rows {first.rows[0]}-"
                        f"{first.rows[1]}, parcel {first.parcel}) on its {first_side} side")
    else:
        start_source = "given"
    legs: list[CopterLeg] = []
    if float(np.hypot(*(first.mouth(first_side) - start))) > 1e-3:
        legs.append(CopterLeg("transit", start, first.mouth(first_side), None, None))
    for k, (ln, side) in enumerate(plan_order):
        line = ln.driven(side)
        for a, b in itertools.pairwise(line):
            legs.append(CopterLeg("lane", a, b, ln.key, side))
        if k + 1 == len(plan_order):
            break
        nxt, nside = plan_order[k + 1]
        exit_side = OTHER[side]
        if nxt.parcel == ln.parcel and nside == exit_side:
            path = headland_path(ln, nxt, exit_side)
            kind = "turn"
        else:  # to another parcel: straight (checked like everything else)
            path = np.array([ln.mouth(exit_side), nxt.mouth(nside)])
            kind = "transit"
        for a, b in itertools.pairwise(path):
            legs.append(CopterLeg(kind, a, b, None, None))
    points = np.vstack([start[None], *[leg.end[None] for leg in legs]])
    min_dist = check_route(m, points, p)
    return CopterRoute(m, p, points, tuple(legs), tuple(ln for ln, _ in plan_order),
                       tuple(sd for _, sd in plan_order), tuple(orders), start_source,
                       min_dist, available)


def _work_order(m: VineyardMap, passes: list[LanePass],
                order: Sequence[tuple[LaneKey, str]]) -> list[tuple[LanePass, str]]:
    """The work order's lanes as passes; `RouteError` for a lane the map does not have, a bad
    side, or two lanes of one parcel that no headland turn joins (module docstring)."""
    by_key = {ln.key: ln for ln in passes}
    out: list[tuple[LanePass, str]] = []
    if not order:
        raise RouteError("work order: no lanes")
    for (parcel, lane), side in order:
        found = by_key.get((parcel, lane))
        if found is None:
            have = ", ".join(f"{p}/{n}" for p, n in sorted(by_key))
            raise RouteError(f"work order: lane {lane} of parcel {parcel} is not in the map "
                             f"{m.source} (its lanes, parcel/lane: {have})")
        if side not in OTHER:
            raise RouteError(f"work order: lane {lane} of parcel {parcel}: entry side must be "
                             f"start or end, not {side!r}")
        if out:
            last, last_side = out[-1]
            if last.parcel == parcel and side != OTHER[last_side]:
                raise RouteError(
                    f"work order: lane {lane} of parcel {parcel} is entered from its {side} "
                    f"side, but lane {last.lane} before it leaves by its {OTHER[last_side]} "
                    "side: in one parcel the next lane must be entered on the side the last "
                    "one leaves by (the quadrotor does not cross the rows between lanes)")
        out.append((found, side))
    return out


def _order_info(parcel: int, lanes: list[LanePass], order: Order,
                scores: dict[str, float]) -> dict[str, Any]:
    return {"parcel": parcel, "chosen": order.name, "turns_s": round(order.turns_s, 2),
            "candidates_turns_s": {k: round(v, 2) for k, v in scores.items()},
            "lanes": [lanes[i].lane for i in order.lanes], "first_side": order.first_side}
