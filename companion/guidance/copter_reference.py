"""The quadrotor's reference: a 2D in-row route and the map's DEM -> a timed 3D trajectory
(Mammarella et al. 2022, §4.2.1).

* Take-off at home (the route's first point): straight up from the ground to the in-row
  height, a hover, a turn on the spot to the first leg.
* The route at `height_agl_m` (1.5 m) above the terrain: the terrain-following ramp of the
  plane's guidance (`ramp_height_m`, Eq. 6-7) between waypoints, densified where the terrain
  departs from the ramp by more than `terrain_tolerance_m` (the paper densified its survey
  waypoints likewise, §2.1). Corners are rounded with arcs of up to `turn_radius_m` at a
  speed that keeps the lateral acceleration within `max_lateral_acceleration_m_s2`; corners
  sharper than `pivot_angle_rad` (a reversal) are flown stop, turn on the spot, go: the
  quadrotor needs no multi-point turn. Yaw along the path.
* At the end: a climb to `return_height_agl_m` (3 m) above the terrain, a turn to face home,
  a straight diagonal leg home — the ramp between the two waypoints, i.e. the paper's two
  waypoints — a hover, and the descent to the ground at home, slow for the last
  `landing_slow_height_m`. Given the rows' canopy (`CanopyRow`), the leg's clearance is
  checked (`leg_clearance`) and, below `min_return_clearance_m`, the return height raised
  until it clears.

Timing: each continuous motion is parametrised by arc length with its speed limits and an
acceleration limit (forward and backward passes: a trapezoidal speed profile), then sampled
at the control step; the position and yaw series are smoothed twice with a moving average of
`smoothing_s` (so the acceleration is continuous and the jerk bounded: what a quadrotor's
attitude can follow) and differentiated (`FlatTrajectory.from_samples`).

Heights are in the ground callable's datum (AMSL for a DEM); the trajectory's `down` is
`origin_alt_m − height` (`mission_io.geo.LocalFrame`'s flat down).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.trajectory import FlatTrajectory
from companion.guidance.clearance import CanopyRow, Ground, LegClearance, leg_clearance
from companion.guidance.errors import GuidanceError
from companion.guidance.waypoints import Waypoint, ramp_height_m
from mission_io.geo import LocalFrame
from mission_io.terrain import Terrain


class CopterPhase(enum.IntEnum):
    HOLD = 0  # on the spot: hover, turn on the spot
    TAKEOFF = 1
    LANE = 2  # a straight leg of the route at least `lane_min_length_m` long
    TURN = 3  # arcs and short legs between lanes (the headlands)
    CLIMB = 4
    RETURN = 5
    LAND = 6


@dataclass(frozen=True)
class CopterReferenceSettings:
    """The paper's figures (1.5 m above the terrain, 3 m/s, a climb to 3 m for the return)
    and our limits for what a Q4T-class quadrotor flies smoothly in a 2.5 m lane."""

    height_agl_m: float = 1.5
    speed_m_s: float = 3.0
    return_height_agl_m: float = 3.0
    climb_speed_m_s: float = 1.0
    descent_speed_m_s: float = 0.8
    landing_slow_height_m: float = 1.0
    landing_speed_m_s: float = 0.3
    max_acceleration_m_s2: float = 1.5
    max_lateral_acceleration_m_s2: float = 1.5
    turn_radius_m: float = 1.0
    pivot_angle_rad: float = math.radians(120.0)
    yaw_rate_rad_s: float = 0.8
    yaw_acceleration_rad_s2: float = 1.6
    lane_min_length_m: float = 8.0
    terrain_tolerance_m: float = 0.02
    min_return_clearance_m: float = 1.0
    hover_s: float = 1.0
    smoothing_s: float = 0.3
    dt_s: float = 0.02
    path_step_m: float = 0.05

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise GuidanceError(f"CopterReferenceSettings.{name} must be > 0, got "
                                    f"{value!r}")
        if self.pivot_angle_rad > math.pi:
            raise GuidanceError("CopterReferenceSettings.pivot_angle_rad must be <= π")


@dataclass(frozen=True, eq=False)
class CopterReference:
    """The timed reference and what it was built from; arrays are per sample."""

    trajectory: FlatTrajectory
    phase: np.ndarray  # CopterPhase per sample
    ground_m: np.ndarray  # the terrain under the reference (the ground callable's datum)
    height_m: np.ndarray  # the reference height (same datum)
    origin_alt_m: float
    home_ne_m: tuple[float, float]
    waypoints: tuple[Waypoint, ...]  # the in-row path's ramp waypoints (densified)
    return_leg: tuple[Waypoint, Waypoint]
    return_clearance: LegClearance | None  # when rows were given
    return_height_agl_m: float  # as flown (raised above the setting if the rows needed it)

    @property
    def times_s(self) -> np.ndarray:
        return np.arange(self.trajectory.samples) * self.trajectory.dt_s

    def phase_mask(self, *phases: CopterPhase) -> np.ndarray:
        return np.isin(self.phase, [int(p) for p in phases])


def terrain_ground(terrain: Terrain, frame: LocalFrame) -> Ground:
    """A `Ground` from a `mission_io.terrain.Terrain` (AMSL) in the local frame `frame`."""

    def ground(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        n, e = np.broadcast_arrays(np.asarray(north_m, float), np.asarray(east_m, float))
        latlon = np.array([frame.to_geodetic(float(a), float(b)) for a, b in
                           zip(n.ravel(), e.ravel(), strict=True)]).reshape(*n.shape, 2)
        return np.asarray(terrain.heights_m(latlon[..., 0], latlon[..., 1]), dtype=float)

    return ground


# ---- the 2D in-row path: legs, arcs, turns on the spot -------------------------------------

@dataclass(frozen=True, slots=True)
class _Line:
    start: np.ndarray
    end: np.ndarray
    lane: bool


@dataclass(frozen=True, slots=True)
class _Arc:
    center: np.ndarray
    radius_m: float
    start_angle_rad: float  # of the radius vector, from north towards east
    sweep_rad: float  # signed: + clockwise seen from above (towards east from north)


@dataclass(frozen=True, slots=True)
class _Pivot:
    point: np.ndarray


_Piece = _Line | _Arc | _Pivot


def _clean_route(route_ne_m: np.ndarray) -> np.ndarray:
    pts = np.asarray(route_ne_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise GuidanceError(f"route: expected K × 2 north/east points, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise GuidanceError(f"route point {bad}: non-finite coordinate {pts[bad].tolist()}")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts = pts[keep]
    if pts.shape[0] < 2:
        raise GuidanceError("route: needs at least two distinct points")
    return pts


def _pieces(pts: np.ndarray, s: CopterReferenceSettings) -> list[_Piece]:
    """Legs between the route's points, corners rounded or turned on the spot."""
    legs = np.diff(pts, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    dirs = legs / lengths[:, None]
    # per corner: turn angle and the tangent length its arc takes from each adjacent leg
    corner = {}
    for i in range(1, pts.shape[0] - 1):
        d0, d1 = dirs[i - 1], dirs[i]
        cross = d0[0] * d1[1] - d0[1] * d1[0]  # + : a turn to the right (north -> east)
        angle = math.atan2(cross, float(d0 @ d1))
        if abs(angle) < 1e-3:
            continue
        if abs(angle) > s.pivot_angle_rad:
            corner[i] = ("pivot", 0.0, 0.0, angle)
            continue
        half = math.tan(abs(angle) / 2)
        radius = min(s.turn_radius_m, 0.5 * min(lengths[i - 1], lengths[i]) / half)
        corner[i] = ("arc", radius, radius * half, angle)
    pieces: list[_Piece] = []
    for leg in range(legs.shape[0]):
        start = pts[leg] + dirs[leg] * (corner[leg][2] if leg in corner else 0.0)
        end = pts[leg + 1] - dirs[leg] * (corner[leg + 1][2] if leg + 1 in corner else 0.0)
        if np.linalg.norm(end - start) > 1e-9:
            pieces.append(_Line(start, end, bool(lengths[leg] >= s.lane_min_length_m)))
        c = corner.get(leg + 1)
        if c is None:
            continue
        kind, radius, _tangent, angle = c
        if kind == "pivot":
            pieces.append(_Pivot(pts[leg + 1].copy()))
            continue
        d0 = dirs[leg]
        right = np.array([-d0[1], d0[0]])  # 90° clockwise of the heading (north -> east)
        side = 1.0 if angle > 0 else -1.0
        center = end + side * radius * right
        rel = end - center
        pieces.append(_Arc(center, radius, math.atan2(rel[1], rel[0]), angle))
    return pieces


@dataclass(frozen=True, slots=True)
class _Hold:
    """At rest on the spot for `seconds`."""

    north: float
    east: float
    height: float
    yaw: float
    seconds: float


@dataclass(frozen=True, slots=True)
class _YawTurn:
    """A turn on the spot."""

    north: float
    east: float
    height: float
    yaw_from: float
    yaw_to: float


@dataclass
class _Run:
    """One continuous motion at rest at both ends: samples along it."""

    north: np.ndarray
    east: np.ndarray
    height: np.ndarray
    yaw: np.ndarray
    speed_limit: np.ndarray
    phase: np.ndarray


def _sample_2d(pieces: list[_Piece], s: CopterReferenceSettings
               ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per run (split at turns on the spot): north, east, yaw, speed limit, phase."""
    runs: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    cur: list[tuple[np.ndarray, ...]] = []

    def flush() -> None:
        if cur:
            parts = [np.concatenate([c[i] for c in cur]) for i in range(5)]
            runs.append((parts[0], parts[1], parts[2], parts[3], parts[4]))
            cur.clear()

    for piece in pieces:
        if isinstance(piece, _Pivot):
            flush()
            continue
        if isinstance(piece, _Line):
            length = float(np.linalg.norm(piece.end - piece.start))
            count = max(2, math.ceil(length / s.path_step_m) + 1)
            f = np.linspace(0.0, 1.0, count)
            n = piece.start[0] + f * (piece.end[0] - piece.start[0])
            e = piece.start[1] + f * (piece.end[1] - piece.start[1])
            heading = math.atan2(piece.end[1] - piece.start[1], piece.end[0] - piece.start[0])
            yaw = np.full(count, heading)
            limit = np.full(count, s.speed_m_s)
            phase = np.full(count, int(CopterPhase.LANE if piece.lane else CopterPhase.TURN))
        else:
            arc_len = abs(piece.sweep_rad) * piece.radius_m
            count = max(3, math.ceil(arc_len / s.path_step_m) + 1)
            ang = piece.start_angle_rad + np.linspace(0.0, piece.sweep_rad, count)
            n = piece.center[0] + piece.radius_m * np.cos(ang)
            e = piece.center[1] + piece.radius_m * np.sin(ang)
            side = 1.0 if piece.sweep_rad > 0 else -1.0
            yaw = ang + side * math.pi / 2  # the tangent
            limit = np.full(count, min(s.speed_m_s, math.sqrt(
                s.max_lateral_acceleration_m_s2 * piece.radius_m)))
            phase = np.full(count, int(CopterPhase.TURN))
        if cur:  # drop the duplicated joint sample
            n, e, yaw, limit, phase = n[1:], e[1:], yaw[1:], limit[1:], phase[1:]
        cur.append((n, e, np.unwrap(yaw), limit, phase))
    flush()
    return runs


def _ramp_heights(north: np.ndarray, east: np.ndarray, ground: np.ndarray, offset_m: float,
                  tolerance_m: float, fixed: Sequence[int]) -> tuple[np.ndarray, list[int]]:
    """Heights by the terrain ramp between waypoints at samples `fixed` (always) and wherever
    else the ramp departs from ground + offset by more than the tolerance (bisection)."""
    target = ground + offset_m
    breaks = sorted(set(fixed) | {0, north.size - 1})
    heights = np.empty(north.size)
    stack = [(breaks[i], breaks[i + 1]) for i in range(len(breaks) - 1)]
    done: list[int] = []
    while stack:
        i, j = stack.pop()
        a = Waypoint(float(north[i]), float(east[i]), float(target[i]))
        b = Waypoint(float(north[j]), float(east[j]), float(target[j]))
        seg = np.array([ramp_height_m(a, b, float(north[k]), float(east[k]))
                        for k in range(i, j + 1)])
        err = np.abs(seg - target[i:j + 1])
        worst = int(np.argmax(err))
        if err[worst] > tolerance_m and 0 < worst < j - i:
            stack.extend([(i, i + worst), (i + worst, j)])
            continue
        heights[i:j + 1] = seg
        done.extend([i, j])
    return heights, sorted(set(done))


def _time_run(run: _Run, s: CopterReferenceSettings) -> np.ndarray:
    """Times of the run's samples: the speed limits and the acceleration limit, at rest at
    both ends (forward and backward passes)."""
    step = np.sqrt(np.diff(run.north)**2 + np.diff(run.east)**2 + np.diff(run.height)**2)
    count = run.north.size
    v = run.speed_limit.copy()
    v[0] = v[-1] = 0.0
    a2 = 2.0 * s.max_acceleration_m_s2
    for i in range(1, count):
        v[i] = min(v[i], math.sqrt(v[i - 1]**2 + a2 * step[i - 1]))
    for i in range(count - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1]**2 + a2 * step[i]))
    mean = v[:-1] + v[1:]
    dt = np.where(step > 0.0, 2.0 * step / np.maximum(mean, 1e-9), 0.0)
    return np.concatenate([[0.0], np.cumsum(dt)])


def _yaw_turn(yaw_from: float, yaw_to: float, s: CopterReferenceSettings) -> np.ndarray:
    """A turn on the spot: yaw samples at the step, trapezoidal in rate (the shorter way)."""
    delta = (yaw_to - yaw_from + math.pi) % (2 * math.pi) - math.pi
    total = abs(delta)
    if total < 1e-6:
        return np.array([yaw_from])
    w, a = s.yaw_rate_rad_s, s.yaw_acceleration_rad_s2
    t_acc = min(w / a, math.sqrt(total / a))
    w_peak = a * t_acc
    t_cruise = max(0.0, (total - a * t_acc**2) / w_peak)
    duration = 2 * t_acc + t_cruise
    t = np.arange(0.0, duration + s.dt_s, s.dt_s).clip(max=duration)
    angle = np.where(t < t_acc, 0.5 * a * t**2,
                     np.where(t < t_acc + t_cruise, 0.5 * a * t_acc**2 + w_peak * (t - t_acc),
                              total - 0.5 * a * (duration - t)**2))
    return yaw_from + math.copysign(1.0, delta) * angle


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    """A moving average over `width` samples, the ends held (the series starts and ends at
    rest)."""
    if width <= 1:
        return x
    pad = width
    xp = np.concatenate([np.full(pad, x[0]), x, np.full(pad, x[-1])])
    kernel = np.ones(width) / width
    return np.convolve(xp, kernel, mode="same")[pad:-pad]


def _vertical_run(north: float, east: float, h_from: float, h_to: float, yaw: float,
                  speed: float, phase: CopterPhase, s: CopterReferenceSettings,
                  slow_below_m: float | None = None, slow_speed: float = 0.0) -> _Run:
    count = max(2, math.ceil(abs(h_to - h_from) / s.path_step_m) + 1)
    h = np.linspace(h_from, h_to, count)
    limit = np.full(count, speed)
    if slow_below_m is not None:
        limit[h - min(h_from, h_to) <= slow_below_m] = slow_speed
    return _Run(np.full(count, north), np.full(count, east), h, np.full(count, yaw), limit,
                np.full(count, int(phase)))


def build_copter_reference(route_ne_m: np.ndarray, ground: Ground, *,
                           settings: CopterReferenceSettings | None = None,
                           origin_alt_m: float | None = None,
                           initial_yaw_rad: float | None = None,
                           rows: Sequence[CanopyRow] | None = None) -> CopterReference:
    """The reference for `route_ne_m` (K × 2 local north/east points, the first is home) over
    the terrain `ground` (module docstring). `origin_alt_m`: the local frame's origin altitude
    in the ground's datum (default: the ground at home, so home is down 0). `initial_yaw_rad`:
    the vehicle's yaw on the ground (default: the first leg's heading). `rows`: the canopy the
    return leg must clear by `min_return_clearance_m`."""
    s = settings or CopterReferenceSettings()
    pts = _clean_route(route_ne_m)
    home = pts[0]
    ground_home = float(np.asarray(ground(home[:1], home[1:])).ravel()[0])
    origin = ground_home if origin_alt_m is None else float(origin_alt_m)
    if not math.isfinite(origin):
        raise GuidanceError(f"origin_alt_m {origin!r} is not finite")
    pieces = _pieces(pts, s)
    runs_2d = _sample_2d(pieces, s)
    # the in-row path's heights: one ramp over all its runs, waypoints at the run ends
    n_all = np.concatenate([r[0] for r in runs_2d])
    e_all = np.concatenate([r[1] for r in runs_2d])
    g_all = np.asarray(ground(n_all, e_all), dtype=float)
    if g_all.shape != n_all.shape or not np.all(np.isfinite(g_all)):
        raise GuidanceError("ground: no finite height along the route")
    ends = np.cumsum([r[0].size for r in runs_2d])
    fixed = sorted({0, *(ends - 1).tolist(), *ends[:-1].tolist()})
    h_all, wp_index = _ramp_heights(n_all, e_all, g_all, s.height_agl_m,
                                    s.terrain_tolerance_m, fixed)
    waypoints = tuple(Waypoint(float(n_all[i]), float(e_all[i]), float(h_all[i]))
                      for i in wp_index)
    in_row: list[_Run] = []
    at = 0
    for n, e, yaw, limit, phase in runs_2d:
        size = n.size
        in_row.append(_Run(n, e, h_all[at:at + size], yaw, limit, phase))
        at += size
    first_yaw = float(in_row[0].yaw[0])
    yaw0 = first_yaw if initial_yaw_rad is None else float(initial_yaw_rad)
    end_n, end_e = float(pts[-1][0]), float(pts[-1][1])
    ground_end = float(g_all[-1])
    home_heading = math.atan2(home[1] - end_e, home[0] - end_n)
    ret_h = s.return_height_agl_m
    clearance: LegClearance | None = None
    leg = (Waypoint(end_n, end_e, ground_end + ret_h),
           Waypoint(float(home[0]), float(home[1]), ground_home + ret_h))
    if rows:
        for _ in range(8):
            clearance = leg_clearance(leg[0], leg[1], rows, ground)
            deficit = s.min_return_clearance_m - clearance.min_clearance_m
            if deficit <= 0.0:
                break
            ret_h += deficit + 0.01
            leg = (Waypoint(end_n, end_e, ground_end + ret_h),
                   Waypoint(float(home[0]), float(home[1]), ground_home + ret_h))
        else:
            raise GuidanceError("the return leg does not clear the rows by "
                                f"{s.min_return_clearance_m} m even {ret_h:.1f} m up")
    # the return leg: the ramp between its two waypoints
    length = math.hypot(leg[1].north_m - leg[0].north_m, leg[1].east_m - leg[0].east_m)
    count = max(2, math.ceil(length / s.path_step_m) + 1)
    f = np.linspace(0.0, 1.0, count)
    rn = leg[0].north_m + f * (leg[1].north_m - leg[0].north_m)
    re = leg[0].east_m + f * (leg[1].east_m - leg[0].east_m)
    rh = np.array([ramp_height_m(leg[0], leg[1], a, b) for a, b in zip(rn, re, strict=True)])
    ret = _Run(rn, re, rh, np.full(count, home_heading), np.full(count, s.speed_m_s),
               np.full(count, int(CopterPhase.RETURN)))
    h_in_home = float(in_row[0].height[0])
    hn, he = float(home[0]), float(home[1])
    segments: list[_Hold | _YawTurn | _Run] = [
        _Hold(hn, he, ground_home, yaw0, s.hover_s),
        _vertical_run(hn, he, ground_home, h_in_home, yaw0, s.climb_speed_m_s,
                      CopterPhase.TAKEOFF, s),
        _Hold(hn, he, h_in_home, yaw0, s.hover_s),
        _YawTurn(hn, he, h_in_home, yaw0, first_yaw),
    ]
    for i, run in enumerate(in_row):
        segments.append(run)
        if i + 1 < len(in_row):
            segments.append(_YawTurn(float(run.north[-1]), float(run.east[-1]),
                                     float(run.height[-1]), float(run.yaw[-1]),
                                     float(in_row[i + 1].yaw[0])))
    last = in_row[-1]
    segments += [
        _vertical_run(end_n, end_e, float(last.height[-1]), leg[0].height_m,
                      float(last.yaw[-1]), s.climb_speed_m_s, CopterPhase.CLIMB, s),
        _YawTurn(end_n, end_e, leg[0].height_m, float(last.yaw[-1]), home_heading),
        ret,
        _Hold(hn, he, leg[1].height_m, home_heading, s.hover_s),
        _vertical_run(hn, he, leg[1].height_m, ground_home, home_heading,
                      s.descent_speed_m_s, CopterPhase.LAND, s, s.landing_slow_height_m,
                      s.landing_speed_m_s),
        _Hold(hn, he, ground_home, home_heading, s.hover_s),
    ]
    series = _assemble(segments, s)
    n, e, h, yaw, phase = series
    width = max(1, round(s.smoothing_s / s.dt_s))
    n, e, h = (_smooth(_smooth(v, width), width) for v in (n, e, h))
    yaw = _smooth(_smooth(np.unwrap(yaw), width), width)
    g = np.asarray(ground(n, e), dtype=float)
    if not np.all(np.isfinite(g)):
        raise GuidanceError("ground: no finite height under the reference")
    position = np.column_stack([n, e, origin - h])
    trajectory = FlatTrajectory.from_samples(s.dt_s, position, yaw, h - g)
    return CopterReference(trajectory, phase, g, h, origin, (float(home[0]), float(home[1])),
                           waypoints, leg, clearance, ret_h)


def _assemble(segments: list[_Hold | _YawTurn | _Run], s: CopterReferenceSettings
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The segments sampled at the control step, one after the other."""
    out: list[tuple[np.ndarray, ...]] = []
    for seg in segments:
        if isinstance(seg, _Run):
            t = _time_run(seg, s)
            ts = np.arange(0.0, t[-1], s.dt_s)
            step = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, t.size - 1)
            samples = (np.interp(ts, t, seg.north), np.interp(ts, t, seg.east),
                       np.interp(ts, t, seg.height), np.interp(ts, t, np.unwrap(seg.yaw)),
                       seg.phase[step])
        elif isinstance(seg, _Hold):
            count = max(1, round(seg.seconds / s.dt_s))
            samples = (np.full(count, seg.north), np.full(count, seg.east),
                       np.full(count, seg.height), np.full(count, seg.yaw),
                       np.full(count, int(CopterPhase.HOLD)))
        else:
            yaw = _yaw_turn(seg.yaw_from, seg.yaw_to, s)
            count = yaw.size
            samples = (np.full(count, seg.north), np.full(count, seg.east),
                       np.full(count, seg.height), yaw, np.full(count, int(CopterPhase.HOLD)))
        out.append(tuple(np.asarray(v, dtype=float) for v in samples))
    n, e, h, yaw, phase = (np.concatenate([o[i] for o in out]) for i in range(5))
    # yaw continuous across segments (each segment's yaw is in its own 2π branch)
    return n, e, h, np.unwrap(yaw), phase.astype(int)
