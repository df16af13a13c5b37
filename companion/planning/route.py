"""The rover's route through the vineyard (issue 9 §1): lanes, order, headland turns, the
transit from the start, and the time-stamped reference that the controller tracks.

1. Lanes: every corridor of the map, straight along its centre line and out to a mouth in each
   headland (`lanes`).
2. Turns: for every pair of lanes of a parcel and each headland side, the cheapest of the two
   direct connections, forward only (Dubins: a U-turn when the lanes are >= 2R apart, a loop
   when closer) and with reverse (Reeds-Shepp: multi-point turns), whose footprint is clear; a
   pair with neither is estimated optimistically and planned by RRT* when used.
3. Order: the cheapest by total time among the boustrophedon (adjacent lanes, every turn a loop
   or a multi-point turn), the Fields2Cover snake (skipping lanes) and a local search (`order`);
   the choice and every candidate's time are reported.
4. Connections: RRT* (`rrtstar`, forward-only and with reverse, the cheaper kept) from each lane
   mouth to the next, and from the start to the first lane; it returns at once with the direct
   connection when that is clear and therefore optimal, else grows its tree.
5. Reference: inside the lanes the centre line, at `lane_speed_m_s` with accelerations limited;
   in the headlands the DWA (`dwa`) following the RRT* path, which makes it smooth and drivable
   (steering rate, 23 deg, wheel speeds); samples every `period_s`.
6. Checks: the footprint along the whole reference against the obstacles (measured clearance,
   `clearance.ClearanceField.footprint_clearance`), curvature and steering within the limits.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planning.curves import CostModel, sample_paths, shortest_paths, wrap
from companion.planning.dwa import Dwa, DwaSettings, DwaState, GuidePath, Trajectory
from companion.planning.errors import RouteError, StartPoseError
from companion.planning.lanes import LanePass, lane_passes
from companion.planning.mapdata import VineyardMap
from companion.planning.order import Order, choose_order
from companion.planning.rrtstar import RrtResult, RrtSettings, RrtStar
from companion.planning.vehicle import RoverGeometry, counter_phase_steer_rad

FloatArray = NDArray[np.float64]
OTHER = {"start": "end", "end": "start"}


@dataclass(frozen=True)
class RouteSettings:
    lane_speed_m_s: float = 1.2
    accel_m_s2: float = 0.5
    period_s: float = 0.1
    turn_pad_m: float = 8.0
    rrt: RrtSettings = field(default_factory=lambda: RrtSettings(max_iterations=400,
                                                                stall_iterations=120))
    transit_iterations: int = 1500
    dwa: DwaSettings = field(default_factory=DwaSettings)
    #: the DWA's path runs on this far into the next lane, to converge on its line
    lead_in_m: float = 3.0
    #: the lane's reference blends from where the DWA ended onto the lane line over this
    blend_m: float = 3.0

    def __post_init__(self) -> None:
        for name in ("lane_speed_m_s", "accel_m_s2", "period_s", "turn_pad_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0.0):
                raise ValueError(f"RouteSettings.{name} must be > 0")

    @property
    def cost(self) -> CostModel:
        return self.rrt.cost


@dataclass(frozen=True, eq=False)
class Reference:
    """The time-stamped reference, local frame (module docstring of `route`): every column is
    an array of the same length. `segment` indexes `RoutePlan.segments`."""

    t: FloatArray
    x: FloatArray
    y: FloatArray
    theta: FloatArray
    speed: FloatArray
    curvature: FloatArray
    sideslip: FloatArray
    delta_front: FloatArray
    delta_rear: FloatArray
    segment: NDArray[np.intp]

    @property
    def length_m(self) -> float:
        return float(np.hypot(np.diff(self.x), np.diff(self.y)).sum())


@dataclass(frozen=True, eq=False)
class Connection:
    """A planned headland turn or transit: from -> to poses and the RRT* result."""

    kind: str  # "turn" or "transit"
    start: FloatArray
    goal: FloatArray
    result: RrtResult
    reverse: bool
    side: str | None = None
    lanes: tuple[tuple[int, int] | None, tuple[int, int]] | None = None


@dataclass(frozen=True, eq=False)
class RoutePlan:
    map: VineyardMap
    geometry: RoverGeometry
    passes: tuple[LanePass, ...]  # in driving order
    entry_sides: tuple[str, ...]
    connections: tuple[Connection, ...]
    reference: Reference
    segments: tuple[dict[str, Any], ...]
    orders: tuple[dict[str, Any], ...]  # per parcel: the chosen order and the candidates
    start: FloatArray
    start_source: str
    min_clearance_m: float
    max_junction_gap_m: float
    planning_s: float
    timings_s: dict[str, float]

    @property
    def duration_s(self) -> float:
        return float(self.reference.t[-1] - self.reference.t[0])


# --------------------------------------------------------------------------------------------
# connections


def _region(a: FloatArray, b: FloatArray, pad: float) -> tuple[float, float, float, float]:
    return (min(a[0], b[0]) - pad, max(a[0], b[0]) + pad, min(a[1], b[1]) - pad,
            max(a[1], b[1]) + pad)


def _direct_costs(m: VineyardMap, g: RoverGeometry, s: RouteSettings, starts: FloatArray,
                  goals: FloatArray) -> FloatArray:
    """Cheapest clear direct connection (forward or with reverse) per pair; inf if neither."""
    radius = s.rrt.radius_m
    best = np.full(len(starts), np.inf)
    for reverse in (False, True):
        p = shortest_paths(starts, goals, radius, s.cost, reverse, 1, True)
        poses, owner, _ = sample_paths(starts, p.kappa, p.lengths_m, s.rrt.check_spacing_m)
        bad = ~m.field.footprint_free(poses[:, 0], poses[:, 1], poses[:, 2], g, s.rrt.margin_m)
        clear = np.ones(len(starts), bool)
        clear[np.unique(owner[bad])] = False
        best = np.where(clear & (p.cost_s < best), p.cost_s, best)
    return best


def _optimistic(s: RouteSettings, a: FloatArray, b: FloatArray) -> FloatArray:
    """A stand-in cost for pairs without a clear direct connection: the obstacle-free
    forward bound plus a cusp (so that they are used only when they pay)."""
    p = shortest_paths(a, b, s.rrt.radius_m, s.cost, True, 1, True)
    return np.asarray(p.cost_s + s.cost.cusp_s, float)


def plan_connection(m: VineyardMap, g: RoverGeometry, s: RouteSettings, start: FloatArray,
                    goal: FloatArray, rng: np.random.Generator, kind: str,
                    iterations: int | None = None) -> tuple[RrtResult, bool]:
    """RRT* forward only and with reverse; the cheaper found (and whether it reverses)."""
    best: tuple[RrtResult, bool] | None = None
    region = _region(start, goal, s.turn_pad_m) if kind == "turn" else None
    for reverse in (False, True):
        settings = RrtSettings(**{**s.rrt.__dict__, "reverse": reverse,
                                  "max_iterations": iterations or s.rrt.max_iterations})
        res = RrtStar(m.field, g, settings, region).plan(start, goal, rng)
        if res.found and (best is None or res.cost_s < best[0].cost_s):
            best = (res, reverse)
    return best if best is not None else (res, True)


# --------------------------------------------------------------------------------------------
# reference pieces


def _lane_samples(line: FloatArray, v_in: float, v_cruise: float, v_out: float, accel: float,
                  period: float, t0: float, offset0_m: float = 0.0, slope0: float = 0.0,
                  blend_m: float = 3.0) -> dict[str, FloatArray]:
    """Samples along a polyline with a trapezoidal speed profile v_in -> v_cruise -> v_out.
    The first `blend_m` are displaced sideways (left normal) by a cubic Hermite offset from
    `offset0_m` with slope `slope0` down to 0 with slope 0, so the reference starts exactly
    where the previous piece ended and joins the line smoothly."""
    seg = np.diff(line, axis=0)
    ds = np.hypot(seg[:, 0], seg[:, 1])
    keep = ds > 1e-9
    line = np.vstack([line[:1], line[1:][keep]])
    seg, ds = seg[keep], ds[keep]
    s_nodes = np.concatenate([[0.0], np.cumsum(ds)])
    total = float(s_nodes[-1])
    head = np.arctan2(seg[:, 1], seg[:, 0])
    head_nodes = np.unwrap(np.concatenate([head, head[-1:]]))
    # curvature per node from the heading change per arc length (0 on straight rows)
    kap_seg = np.zeros(len(s_nodes))
    if len(head) > 1:
        dh = wrap(np.diff(head))
        mid = 0.5 * (ds[1:] + ds[:-1])
        kap_seg[1:-1] = dh / mid
    # time-parametrise: v(s) = min(sqrt(v_in^2 + 2 a s), v_cruise, sqrt(v_out^2 + 2 a (S - s)))
    fine = np.linspace(0.0, total, max(2, math.ceil(total / 0.01) + 1))
    v = np.minimum.reduce([np.sqrt(v_in ** 2 + 2 * accel * fine), np.full(len(fine), v_cruise),
                           np.sqrt(v_out ** 2 + 2 * accel * (total - fine))])
    v = np.maximum(v, 1e-3)
    dt = np.diff(fine) / (0.5 * (v[1:] + v[:-1]))
    tt = np.concatenate([[0.0], np.cumsum(dt)])
    ts = np.arange(0.0, tt[-1], period)
    if len(ts) == 0 or tt[-1] - ts[-1] > 1e-9:
        ts = np.append(ts, tt[-1])
    sq = np.interp(ts, tt, fine)
    x = np.interp(sq, s_nodes, line[:, 0])
    y = np.interp(sq, s_nodes, line[:, 1])
    th = np.interp(sq, s_nodes, head_nodes)
    kap = np.interp(sq, s_nodes, kap_seg)
    if offset0_m != 0.0 or slope0 != 0.0:
        D = min(blend_m, 0.9 * total)
        sg = np.clip(sq / D, 0.0, 1.0)
        h00 = 2 * sg ** 3 - 3 * sg ** 2 + 1
        h10 = sg ** 3 - 2 * sg ** 2 + sg
        off = offset0_m * h00 + slope0 * D * h10
        d1 = (offset0_m * (6 * sg ** 2 - 6 * sg) + slope0 * D * (3 * sg ** 2 - 4 * sg + 1)) / D
        d2 = (offset0_m * (12 * sg - 6) + slope0 * D * (6 * sg - 4)) / (D * D)
        d1 = np.where(sq < D, d1, 0.0)
        d2 = np.where(sq < D, d2, 0.0)
        x = x - off * np.sin(th)
        y = y + off * np.cos(th)
        th = th + np.arctan(d1)
        kap = kap + d2 / (1.0 + d1 * d1) ** 1.5
    return {"t": t0 + ts, "x": x, "y": y, "theta": th, "speed": np.interp(sq, fine, v),
            "curvature": kap}


def _join(line: FloatArray, p: FloatArray) -> FloatArray:
    """The line from the projection of p onto it (the DWA converged on the lane's lead-in)."""
    a, b = line[:-1], line[1:]
    d = b - a
    f = np.einsum("ij,ij->i", p - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    f = np.clip(f, 0.0, 1.0)
    f[0] = min(f[0], 1.0)  # the first stretch carries on backwards, for a point short of it
    if f[0] == 0.0:
        f[0] = float(np.dot(p - a[0], d[0]) / max(float(np.dot(d[0], d[0])), 1e-12))
    q = a + f[:, None] * d
    i = int(np.argmin(np.hypot(*(q - p).T)))
    return np.vstack([q[i:i + 1], line[i + 1:]])


def _split_pieces(poses: FloatArray, attrs: FloatArray) -> list[tuple[FloatArray, int]]:
    """Split a sampled path into direction-consistent pieces."""
    d = attrs[:, 0].astype(int)
    cuts = np.flatnonzero(np.diff(d) != 0) + 1
    bounds = [0, *cuts.tolist(), len(poses)]
    out = []
    for a, b in itertools.pairwise(bounds):
        lo = max(a - 1, 0)
        piece = poses[lo:b]
        if len(piece) >= 2 and float(np.hypot(*np.diff(piece[:, :2], axis=0).T).sum()) > 1e-3:
            out.append((piece, int(d[a])))
    return out


class _Builder:
    def __init__(self, g: RoverGeometry) -> None:
        self.g = g
        self.cols: dict[str, list[FloatArray]] = {k: [] for k in (
            "t", "x", "y", "theta", "speed", "curvature", "sideslip", "delta_front",
            "delta_rear", "segment")}
        self.segments: list[dict[str, Any]] = []
        self.t = 0.0
        self.gaps: list[float] = []

    def add(self, data: dict[str, FloatArray], info: dict[str, Any]) -> None:
        n = len(data["t"])
        skip = 1 if self.cols["t"] else 0  # the first sample repeats the previous end
        if skip and n <= 1:
            return  # nothing beyond where the route already is (a start at a lane's mouth)
        if skip:
            # the new piece's first sample is where the last one ended: any distance is a jump
            last_x, last_y = self.cols["x"][-1][-1], self.cols["y"][-1][-1]
            self.gaps.append(math.hypot(float(data["x"][0]) - last_x,
                                        float(data["y"][0]) - last_y))
        idx = len(self.segments)
        i0 = sum(len(c) for c in self.cols["t"])
        for k in ("t", "x", "y", "theta", "speed", "curvature"):
            self.cols[k].append(np.asarray(data[k], float)[skip:])
        kap = np.asarray(data["curvature"], float)[skip:]
        side = data.get("sideslip")
        dfr = data.get("delta_front")
        drr = data.get("delta_rear")
        steer = counter_phase_steer_rad(kap, self.g)
        self.cols["sideslip"].append(np.zeros(n - skip) if side is None
                                     else np.asarray(side, float)[skip:])
        self.cols["delta_front"].append(steer if dfr is None else np.asarray(dfr, float)[skip:])
        self.cols["delta_rear"].append(-steer if drr is None else np.asarray(drr, float)[skip:])
        self.cols["segment"].append(np.full(n - skip, idx, float))
        self.t = float(data["t"][-1])
        info = dict(info)
        info.update({"t0_s": float(data["t"][0]), "t1_s": self.t, "i0": i0 - skip if skip else i0,
                     "i1": i0 + n - skip - 1})
        self.segments.append(info)

    def reference(self) -> Reference:
        c = {k: np.concatenate(v) for k, v in self.cols.items()}
        return Reference(c["t"], c["x"], c["y"], np.asarray(wrap(c["theta"])), c["speed"],
                         c["curvature"], c["sideslip"], c["delta_front"], c["delta_rear"],
                         c["segment"].astype(np.intp))


def _trajectory_data(tr: Trajectory) -> dict[str, FloatArray]:
    return {"t": tr.t, "x": tr.x, "y": tr.y, "theta": tr.theta, "speed": tr.speed,
            "curvature": tr.curvature, "sideslip": tr.sideslip, "delta_front": tr.delta_front,
            "delta_rear": tr.delta_rear}


def _drive(dwa: Dwa, result: RrtResult, state: DwaState, t0: float, final_stop: bool,
           lead_in_m: float) -> tuple[list[Trajectory], DwaState]:
    poses, attrs = result.sample(0.05)
    pieces = _split_pieces(poses, attrs)
    settle: float | None = None
    if pieces and not final_stop and pieces[-1][1] > 0 and lead_in_m > 0.0:
        piece, direction = pieces[-1]
        end = piece[-1]
        d = np.arange(0.05, lead_in_m + 1e-9, 0.05)
        ext = np.column_stack([end[0] + d * math.cos(end[2]), end[1] + d * math.sin(end[2]),
                               np.full(len(d), end[2])])
        settle = float(np.hypot(*np.diff(piece[:, :2], axis=0).T).sum())
        pieces[-1] = (np.vstack([piece, ext]), direction)
    out = []
    st = state
    t = t0
    for i, (piece, direction) in enumerate(pieces):
        last = i == len(pieces) - 1
        path = GuidePath.from_poses(piece, direction)
        tr, st = dwa.follow(path, st, stop_at_end=(not last) or final_stop, t0=t,
                            settle_from_m=settle if last else None)
        if not tr.reached:
            raise RouteError(f"the local planner (DWA) could not follow the planned path near "
                             f"({st.x:.1f}, {st.y:.1f}) (local frame): every admissible command "
                             "would collide")
        out.append(tr)
        t = float(tr.t[-1])
    return out, st


# --------------------------------------------------------------------------------------------
# the planner


def _check_start(m: VineyardMap, g: RoverGeometry, pose: FloatArray) -> None:
    value = int(m.value_at(np.array([pose[0]]), np.array([pose[1]]))[0])
    if value < 0 or value == m.values["outside"]:
        raise StartPoseError("the start is outside the parcel (off the map's boundary)")
    if value == m.values["row"]:
        raise StartPoseError("the start is inside a vine row")
    clear = float(m.field.footprint_clearance(pose[:1], pose[1:2], pose[2:3], g)[0])
    if clear <= 0.0:
        raise StartPoseError(f"the rover at the start overlaps a row or the parcel boundary "
                             f"({-clear:.2f} m); give a start with room around it")


def plan_route(m: VineyardMap, rng: np.random.Generator, start: FloatArray | None = None,
               geometry: RoverGeometry | None = None, settings: RouteSettings | None = None,
               lane_order: Sequence[tuple[tuple[int, int], str]] | None = None
               ) -> RoutePlan:
    """Plan the route (module docstring). `start`: (x, y, theta) local frame, or None for the
    default (the entry mouth of the first lane, heading into it). `lane_order`: drive these
    lanes ((parcel, lane), entry side) in this order instead of every lane in the order step
    3 chooses (a work order, `companion.coop.work`); RouteError naming a lane the map does
    not have or the rover does not fit."""
    t_begin = time.perf_counter()
    g = geometry if geometry is not None else RoverGeometry()
    s = settings if settings is not None else RouteSettings()
    timings: dict[str, float] = {}
    if start is not None:
        start = np.asarray(start, float)
        _check_start(m, g, start)
    t = time.perf_counter()
    passes = lane_passes(m, g)
    timings["lanes_s"] = time.perf_counter() - t
    # ---- order, per parcel (parcels in map order, the next one from where the last ended)
    t = time.perf_counter()
    by_parcel: dict[int, list[LanePass]] = {}
    for p in passes:
        by_parcel.setdefault(p.parcel, []).append(p)
    plan_order: list[tuple[LanePass, str]] = []
    orders: list[dict[str, Any]] = []
    here = start
    if lane_order is not None:
        plan_order = _given_order(passes, lane_order)
        orders.append({"parcel": plan_order[0][0].parcel, "chosen": "given",
                       "turns_s": None, "candidates_turns_s": {},
                       "lanes": [p.lane for p, _ in plan_order],
                       "first_side": plan_order[0][1]})
        by_parcel = {}
    for parcel in sorted(by_parcel):
        lanes = sorted(by_parcel[parcel], key=lambda p: p.lane)
        n = len(lanes)
        cost: dict[str, FloatArray] = {}
        direct: dict[str, FloatArray] = {}
        for side in ("start", "end"):
            a = np.array([ln.exit_pose(side) for ln in lanes])
            b = np.array([ln.entry_pose(side) for ln in lanes])
            A = np.repeat(a, n, axis=0)
            B = np.tile(b, (n, 1))
            d = _direct_costs(m, g, s, A, B).reshape(n, n)
            direct[side] = d
            est = _optimistic(s, A, B).reshape(n, n)
            c = np.where(np.isfinite(d), d, est)
            np.fill_diagonal(c, np.inf)
            cost[side] = c
        start_cost = None
        if here is not None:
            start_cost = {}
            for side in ("start", "end"):
                b = np.array([ln.entry_pose(side) for ln in lanes])
                start_cost[side] = _optimistic(s, np.repeat(here[None], n, 0), b)
        order, scores = choose_order(n, cost, start_cost)
        sides = order.entry_sides()
        plan_order += [(lanes[i], sd) for i, sd in zip(order.lanes, sides, strict=True)]
        orders.append(_order_info(parcel, lanes, order, scores, direct))
        final_lane, final_side = plan_order[-1]
        here = final_lane.exit_pose(OTHER[final_side])
    timings["order_s"] = time.perf_counter() - t
    start_source = "given"
    if start is None:
        first, side = plan_order[0]
        start = first.entry_pose(side)
        start_source = (f"default: the mouth of lane {first.lane} (rows {first.rows[0]}-"
                        f"{first.rows[1]}, parcel {first.parcel}) in the {side} headland, "
                        "heading into the lane")
    # ---- connections (RRT*) and the reference (lanes + DWA)
    t = time.perf_counter()
    connections: list[Connection] = []
    first_lane, first_side = plan_order[0]
    entry0 = first_lane.entry_pose(first_side)
    if start_source == "given" and (math.hypot(*(start[:2] - entry0[:2])) > 0.05
                                    or abs(float(wrap(start[2] - entry0[2]))) > 0.02):
        res, rev = plan_connection(m, g, s, start, entry0, rng, "transit",
                                   s.transit_iterations)
        if not res.found:
            raise RouteError(f"no way from the start to lane {first_lane.lane} "
                             f"({res.status} after {res.iterations} RRT* iterations)")
        connections.append(Connection("transit", start, entry0, res, rev, None,
                                      (None, first_lane.key)))
    for (la, sa), (lb, sb) in itertools.pairwise(plan_order):
        side = OTHER[sa]
        p0, p1 = la.exit_pose(side), lb.entry_pose(sb)
        res, rev = plan_connection(m, g, s, p0, p1, rng, "turn" if side == sb else "transit",
                                   None if side == sb else s.transit_iterations)
        if not res.found:
            raise RouteError(f"no headland turn from lane {la.lane} to lane {lb.lane} of "
                             f"parcel {la.parcel} on the {side} side ({res.status} after "
                             f"{res.iterations} RRT* iterations)")
        connections.append(Connection("turn" if side == sb else "transit", p0, p1, res, rev,
                                      side, (la.key, lb.key)))
    timings["rrt_s"] = time.perf_counter() - t
    t = time.perf_counter()
    dwa = Dwa(m.field, g, s.dwa)
    builder = _Builder(g)
    v_turn = s.dwa.speed_m_s
    ci = 0
    st = DwaState(float(start[0]), float(start[1]), float(start[2]))
    if connections and connections[0].kind == "transit" and connections[0].lanes \
            and connections[0].lanes[0] is None:
        trs, st = _drive(dwa, connections[0].result, st, builder.t, False, s.lead_in_m)
        for tr in trs:
            builder.add(_trajectory_data(tr), {"kind": "transit", "to_lane": first_lane.lane})
        ci = 1
    v_in = abs(st.u)
    for k, (ln, side) in enumerate(plan_order):
        line = ln.driven(side).copy()
        off0 = slope0 = 0.0
        if k > 0 or ci == 1:
            line = _join(line, np.array([st.x, st.y]))
            d = line[1] - line[0]
            hd = math.atan2(d[1], d[0])
            off0 = -(st.x - line[0][0]) * math.sin(hd) + (st.y - line[0][1]) * math.cos(hd)
            slope0 = math.tan(float(wrap(np.array(st.theta - hd))))
        last = k == len(plan_order) - 1
        data = _lane_samples(line, v_in if builder.cols["t"] else 0.0, s.lane_speed_m_s,
                             0.0 if last else v_turn, s.accel_m_s2, s.period_s, builder.t,
                             off0, slope0, s.blend_m)
        builder.add(data, {"kind": "lane", "parcel": ln.parcel, "lane": ln.lane,
                           "rows": list(ln.rows), "from_side": side,
                           "length_m": float(np.hypot(*np.diff(line, axis=0).T).sum())})
        if last:
            break
        conn = connections[ci]
        ci += 1
        st = DwaState(float(line[-1][0]), float(line[-1][1]), float(conn.start[2]), v_turn)
        trs, st = _drive(dwa, conn.result, st, builder.t, False, s.lead_in_m)
        for tr in trs:
            builder.add(_trajectory_data(tr), {"kind": conn.kind, "side": conn.side,
                                               "from_lane": ln.lane,
                                               "to_lane": plan_order[k + 1][0].lane})
        v_in = abs(st.u)
    ref = builder.reference()
    timings["reference_s"] = time.perf_counter() - t
    t = time.perf_counter()
    clear = m.field.footprint_clearance(ref.x, ref.y, ref.theta, g)
    worst = float(clear.min())
    timings["check_s"] = time.perf_counter() - t
    if worst <= 0.0:
        i = int(np.argmin(clear))
        raise RouteError(f"the reference's footprint touches an obstacle at t = {ref.t[i]:.1f} s "
                         f"({-worst:.2f} m)")
    return RoutePlan(m, g, tuple(p for p, _ in plan_order), tuple(sd for _, sd in plan_order),
                     tuple(connections), ref, tuple(builder.segments), tuple(orders), start,
                     start_source, worst, max(builder.gaps, default=0.0),
                     time.perf_counter() - t_begin, timings)


def _given_order(passes: list[LanePass], lane_order: Sequence[tuple[tuple[int, int], str]]
                 ) -> list[tuple[LanePass, str]]:
    by_key = {p.key: p for p in passes}
    out = []
    for key, side in lane_order:
        if side not in OTHER:
            raise RouteError(f"lane {key[1]} of parcel {key[0]}: entry side {side!r} is not "
                             "start or end")
        if key not in by_key:
            raise RouteError(f"lane {key[1]} of parcel {key[0]}: not a lane of the map the "
                             "rover fits")
        out.append((by_key[key], side))
    if not out or len({p.key for p, _ in out}) != len(out):
        raise RouteError("a lane order needs one or more lanes, each once")
    return out


def _order_info(parcel: int, lanes: list[LanePass], order: Order, scores: dict[str, float],
                direct: dict[str, FloatArray]) -> dict[str, Any]:
    return {"parcel": parcel, "chosen": order.name, "turns_s": order.turns_s,
            "candidates_turns_s": scores, "lanes": [lanes[i].lane for i in order.lanes],
            "first_side": order.first_side}
