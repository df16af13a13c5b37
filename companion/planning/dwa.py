"""Dynamic-window local planner (Fox, Burgard & Thrun 1997, IEEE RAM 4(1); in the receding-
horizon form of Ögren & Leonard 2005, IEEE T-RO 21(2)) for the 4WS rover: it turns the global
planner's path into a smooth, feasible, time-stamped trajectory (the paper's §4.1.1 and Fig. 18)
and avoids obstacles the path does not know about.

Each step (period `period_s`):

1. The dynamic window: the commands reachable within one period from the current ones, inside
   the limits: axle angles delta_F, delta_R within +-23 deg and +-(2 rad/s x period) of their
   present values, forward body speed u within +-(accel x period) and the direction of the path
   piece being followed. Of the paper's four (v_F, v_R, delta_F, delta_R), the rear axle speed
   follows from the no-slip condition v_F cos(delta_F) = v_R cos(delta_R) (both axle centres
   move with the body's forward speed u; the paper's Eq. 27, first row), so the grid is
   n_speed x n_front x n_rear over (u, delta_F, delta_R); combinations that would drive a wheel
   above 8 rad/s are dropped.
2. Each command held for `horizon_steps` x `rollout_dt_s` is a circular arc (constant body
   twist, integrated exactly); its footprint discs (the circular safe zones) must stay clear of
   every obstacle by `margin_m` over the horizon, else the command is not admissible (if no
   command is, the margin is dropped for that step, so that a vehicle already inside it can
   still move away).
3. Among the admissible ones, minimise Eq. 23 with what smoothness needs:
   J = beta d_goal - alpha min(d_O, d_cap) + w_track e_track + w_heading |e_theta|
       + w_smooth (d delta / (rate period))^2 + w_crab |beta_slip| + w_speed (V - V_ref)^2,
   with d_goal the distance from the arc's last pose to the local goal (the path point one
   look-ahead ahead: the global planner's waypoints as local goals), d_O the arc's smallest
   clearance (its centre's, less a disc radius; rewarded, so alpha enters with a minus sign:
   the paper maximises clearance and minimises distance to go), e_track the mean squared
   distance (capped at `track_cap_m`, so that a detour round an obstacle stays affordable) to
   the path points the vehicle would be at, at its speed, e_theta the heading error at the
   arc's end.
4. Apply the best command for one period; repeat (receding horizon).

When the path ahead is blocked by an obstacle it does not know about (the footprint on it would
collide within `blocked_ahead_m`), tracking it cannot help and the straight-line d_goal has a
local minimum in front of the obstacle. Then, as in the global dynamic window of Brock & Khatib
(1999, ICRA, "High-speed navigation using the global dynamic window approach"), d_goal becomes
a navigation function: the grid distance (Dijkstra over 8-connected cells where the vehicle's
centre fits) to the first clear path point beyond the blockage, and the blocked path points
drop out of e_track and the heading term, until the vehicle is past it.

At rest, the clearance reward can outweigh the progress a first, slow step buys: a rover put
down facing a row end or the boundary (its path turning away from it only after a metre) then
chooses to stay where it is, which is a fixed point of the step (the same state, the same
choice), and the piece would fail. Where that happens short of the piece's end (or the vehicle
has stood still `stall_steps` there), the rest of the piece is driven without the clearance
reward (alpha = 0): the global planner's path is clear by its own margin, and every command is
still checked against the obstacles with `margin_m`. Nothing changes where the piece was
driven before.

The step evaluates the window's commands in numpy all at once (per steering pair what depends
on the pair only; rollouts, collision checks and costs only for the commands still in the
running; the map's distance field and "free" tables computed once per map), `step`'s docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from companion.planning.clearance import ClearanceField
from companion.planning.curves import wrap
from companion.planning.vehicle import RoverGeometry, steer_kinematics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DwaSettings:
    period_s: float = 0.1
    horizon_steps: int = 20
    rollout_dt_s: float = 0.1
    #: collision-check (and score) every n-th rollout step: poses 0.32 m apart at most at
    #: 0.8 m/s, well inside the 1.5 m body, so a one-cell line cannot pass between them
    check_every: int = 4
    n_speed: int = 5
    n_front: int = 9
    n_rear: int = 9
    accel_m_s2: float = 0.5
    speed_m_s: float = 0.8
    reverse_speed_m_s: float = 0.5
    margin_m: float = 0.05
    alpha: float = 2.0
    clearance_cap_m: float = 1.0
    beta: float = 1.0
    lookahead_m: float = 1.5
    w_track: float = 4.0
    track_cap_m: float = 0.3
    w_heading: float = 1.0
    w_smooth: float = 0.05
    w_crab: float = 0.5
    w_speed: float = 0.5
    goal_tolerance_m: float = 0.05
    max_steps: int = 20000
    #: look this far along the path for an obstacle on it (then: the navigation function)
    blocked_ahead_m: float = 4.0
    #: boxed in (no admissible command, or standing still for `stall_steps`) this close to
    #: the end of the path: call it reached
    give_up_m: float = 0.5
    stall_steps: int = 30
    nav_cell_m: float = 0.2
    #: d_goal's weight on the navigation function (the heading term is off meanwhile)
    nav_beta: float = 3.0
    nav_pad_m: float = 5.0

    def __post_init__(self) -> None:
        for name in ("period_s", "rollout_dt_s", "accel_m_s2", "speed_m_s",
                     "reverse_speed_m_s", "lookahead_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0.0):
                raise ValueError(f"DwaSettings.{name} must be > 0")
        for name in ("horizon_steps", "n_speed", "n_front", "n_rear", "check_every",
                     "max_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"DwaSettings.{name} must be >= 1")


@dataclass
class DwaState:
    """x, y, theta (local frame), forward body speed u (signed), axle angles (+ left)."""

    x: float
    y: float
    theta: float
    u: float = 0.0
    delta_front: float = 0.0
    delta_rear: float = 0.0


@dataclass(frozen=True, eq=False)
class GuidePath:
    """A path piece driven in one direction: poses every few cm and their arc length."""

    poses: FloatArray
    s: FloatArray
    direction: int  # +1 forward, -1 reverse
    theta_unwrapped: FloatArray

    @classmethod
    def from_poses(cls, poses: FloatArray, direction: int) -> GuidePath:
        d = np.hypot(*np.diff(poses[:, :2], axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(d)])
        return cls(poses, s, direction, np.unwrap(poses[:, 2]))

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    @cached_property
    def _tables(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                               FloatArray, FloatArray]:
        """For `interp_at`: s, x, y, theta and their slopes per interval, each slope array
        one longer (a last 0: at or beyond the end, the end's value)."""
        ds = np.diff(self.s)
        with np.errstate(divide="ignore", invalid="ignore"):  # 0-length intervals: unused
            slopes = [np.append(np.diff(v) / ds, 0.0)
                      for v in (self.poses[:, 0], self.poses[:, 1], self.theta_unwrapped)]
        return (self.s, np.ascontiguousarray(self.poses[:, 0], float),
                np.ascontiguousarray(self.poses[:, 1], float), self.theta_unwrapped,
                np.asarray(slopes[0], float), np.asarray(slopes[1], float),
                np.asarray(slopes[2], float))

    def interp_at(self, s: FloatArray, s_min: float, s_max: float, extend: bool = False
                  ) -> tuple[FloatArray, FloatArray, NDArray[np.intp], FloatArray]:
        """x, y at arc lengths s (any shape, all within [s_min, s_max], s_min >= 0) as `xy_at`
        gives them, and each one's interval index and offset (for `theta_at`): numpy.interp's
        arithmetic (the slope of the interval [s_j, s_j+1) that holds s, times s - s_j, plus
        the value at s_j; at or past the end, the end's value), with one search for both
        coordinates, among the samples between s_min and s_max only."""
        sp, xp, yp, _, kx, ky, _ = self._tables
        i0 = max(int(np.searchsorted(sp, s_min, side="right")) - 1, 0)
        i1 = int(np.searchsorted(sp, s_max, side="right"))
        j = np.searchsorted(sp[i0:i1], s, side="right")
        j += i0 - 1
        ds = s - sp[j]
        x = kx[j]
        x *= ds
        x += xp[j]
        y = ky[j]
        y *= ds
        y += yp[j]
        if extend:
            over = np.maximum(s - sp[-1], 0.0)
            x += over * self.end_cos
            y += over * self.end_sin
        return x, y, j, ds

    def theta_at(self, j: NDArray[np.intp], ds: FloatArray) -> FloatArray:
        """theta (unwrapped, clipped at the end) from `interp_at`'s interval and offset."""
        _, _, _, tp, _, _, kt = self._tables
        out = kt[j]
        out *= ds
        out += tp[j]
        return np.asarray(out)

    def xy_at(self, s: FloatArray, extend: bool = False) -> tuple[FloatArray, FloatArray]:
        """x, y at arc lengths s (as `at`, without theta)."""
        x = np.interp(s, self.s, self.poses[:, 0])
        y = np.interp(s, self.s, self.poses[:, 1])
        if extend:
            over = np.maximum(np.asarray(s) - self.s[-1], 0.0)
            x = x + over * self.end_cos
            y = y + over * self.end_sin
        return x, y

    @property
    def end_cos(self) -> float:
        return math.cos(float(self.poses[-1, 2]))

    @property
    def end_sin(self) -> float:
        return math.sin(float(self.poses[-1, 2]))

    def at(self, s: FloatArray, extend: bool = False
           ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """x, y, theta at arc lengths s (theta unwrapped); beyond the end clipped to it, or
        with `extend` carried straight on along the last heading."""
        x = np.interp(s, self.s, self.poses[:, 0])
        y = np.interp(s, self.s, self.poses[:, 1])
        th = np.interp(s, self.s, self.theta_unwrapped)
        if extend:
            over = np.maximum(np.asarray(s) - self.s[-1], 0.0)
            x = x + over * math.cos(self.poses[-1, 2])
            y = y + over * math.sin(self.poses[-1, 2])
        return x, y, th


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples every period: t, x, y, theta, u (signed forward body speed), speed (signed path
    speed of the CoG), curvature of the CoG path, sideslip, axle angles (+ left)."""

    t: FloatArray
    x: FloatArray
    y: FloatArray
    theta: FloatArray
    u: FloatArray
    speed: FloatArray
    curvature: FloatArray
    sideslip: FloatArray
    delta_front: FloatArray
    delta_rear: FloatArray
    reached: bool
    steps: int


class NavigationFunction:
    """Grid distance (metres) to a target point over the cells where the vehicle's centre has
    clearance >= half its width + margin, in a box round `points` (Dijkstra, 8-connected)."""

    def __init__(self, field_: ClearanceField, points: FloatArray, target: FloatArray,
                 need_m: float, cell_m: float, pad_m: float) -> None:
        lo = points.min(axis=0) - pad_m
        hi = points.max(axis=0) + pad_m
        self.x0, self.y0, self.cell = float(lo[0]), float(lo[1]), cell_m
        nx = max(2, math.ceil((hi[0] - lo[0]) / cell_m))
        ny = max(2, math.ceil((hi[1] - lo[1]) / cell_m))
        cx = self.x0 + (np.arange(nx) + 0.5) * cell_m
        cy = self.y0 + (np.arange(ny) + 0.5) * cell_m
        X, Y = np.meshgrid(cx, cy)
        free = field_.at(X, Y) >= need_m
        self.shape = (ny, nx)
        idx = np.arange(nx * ny).reshape(ny, nx)
        rows, cols, w = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            b = idx[max(0, dy):ny + min(0, dy) or None, max(0, dx):nx + min(0, dx) or None]
            a = idx[max(0, -dy):ny - max(0, dy) or None, max(0, -dx):nx - max(0, dx) or None]
            ok = free.reshape(-1)[a.reshape(-1)] & free.reshape(-1)[b.reshape(-1)]
            rows.append(a.reshape(-1)[ok])
            cols.append(b.reshape(-1)[ok])
            w.append(np.full(int(ok.sum()), math.hypot(dx, dy) * cell_m))
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        graph = coo_matrix((ww, (r, c)), shape=(nx * ny, nx * ny)).tocsr()
        t = self._index(np.array([target[0]]), np.array([target[1]]))[0]
        dist = dijkstra(graph, directed=False, indices=int(t))
        self.dist = np.where(np.isfinite(dist), dist, 1e6).reshape(ny, nx)

    def _index(self, x: FloatArray, y: FloatArray) -> NDArray[np.intp]:
        c = np.clip(((x - self.x0) / self.cell).astype(np.intp), 0, self.shape[1] - 1)
        r = np.clip(((y - self.y0) / self.cell).astype(np.intp), 0, self.shape[0] - 1)
        return np.asarray(r * self.shape[1] + c)

    def __call__(self, x: FloatArray, y: FloatArray) -> FloatArray:
        return np.asarray(self.dist.reshape(-1)[self._index(x, y)], float)


def _dense_middle(n: int) -> FloatArray:
    """n offsets in [-1, 1], 0 included, spaced quadratically (fine near 0)."""
    if n == 1:
        return np.zeros(1)
    f = np.linspace(-1.0, 1.0, n)
    return np.asarray(np.sign(f) * f * f, float)


def _all_rows(a: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """a.all(axis=0), row by row: short reductions over the outer axis cost numpy a buffered
    iterator; elementwise ops on whole rows do not."""
    out = a[0] & a[1] if len(a) > 1 else a[0].copy()
    for row in a[2:]:
        out &= row
    return out


def _min_rows(a: FloatArray) -> FloatArray:
    """a.min(axis=0), row by row (as `_all_rows`)."""
    out = np.minimum(a[0], a[1]) if len(a) > 1 else a[0].copy()
    for row in a[2:]:
        np.minimum(out, row, out=out)
    return out


def _sum_rows(a: FloatArray) -> FloatArray:
    """a.sum(axis=0), row by row in row order: numpy's own order for a sum over an axis
    shorter than 8 (pairwise summation starts at 8), so the same floating-point result."""
    out = a[0] + a[1] if len(a) > 1 else a[0].copy()
    for row in a[2:]:
        out += row
    return out


class Dwa:
    def __init__(self, field_: ClearanceField, geometry: RoverGeometry,
                 settings: DwaSettings | None = None) -> None:
        self.field = field_
        self.g = geometry
        self.s = settings if settings is not None else DwaSettings()
        s = self.s
        self._tk = s.rollout_dt_s * np.arange(1, s.horizon_steps + 1)
        self._check = np.arange(s.check_every - 1, s.horizon_steps, s.check_every)
        if self._check[-1] != s.horizon_steps - 1:
            self._check = np.append(self._check, s.horizon_steps - 1)
        # (K, 1): the rollouts are laid out step-major (`step`)
        self._tk_check = self._tk[self._check][:, None]
        self._tk_check32 = self._tk_check.astype(np.float32)
        self._t_end = float(self._tk_check[-1, 0])
        # The lookups, once per map: the distance field (`clearance.ClearanceField`) and, per
        # disc, "free" = clearance of the cell >= disc radius + margin + slack (and without
        # the margin: the fallback when the vehicle is already inside it). Padded by `_pad`
        # cells of the edge's own values, which is what clamping a cell to the grid reads:
        # while every disc of every rollout lies within the pad, no clamping is needed.
        res = field_.resolution_m
        self._pad = math.ceil(3.0 / res) + 2
        padded = np.pad(field_.field, self._pad, mode="edge")
        self._wp = padded.shape[1]
        need = geometry.disc_radius_m + s.margin_m + field_.slack_m
        self._field_flat = padded.reshape(-1)
        self._free_flat = self._field_flat >= need
        self._free_flat0 = self._field_flat >= need - s.margin_m
        self._offsets = geometry.disc_offsets_m()
        self._reach = float(np.abs(self._offsets).max())
        self._centre_disc = int(np.argmin(np.abs(self._offsets)))
        # the grid's (col, row) extents within which no clamping is needed: the pad less a
        # cell of slack, in metres
        self._x_ok = ((-self._pad + 1) * res, (field_.width + self._pad - 1) * res)
        self._y_ok = (-(field_.height + self._pad - 1) * res, (self._pad - 1) * res)
        self._P = s.n_front * s.n_rear  # steering pairs per speed
        self._fu = np.linspace(0.0, 1.0, s.n_speed)
        self._a, self._b = geometry.front_axle_m, geometry.rear_axle_m
        self._L = self._a + self._b
        pos = np.asarray(geometry.wheel_positions_m())
        self._wheel_x, self._wheel_y = pos[:, 0].copy(), pos[:, 1].copy()
        # steering samples: denser near the present angle, so that fine corrections exist
        self._ff = _dense_middle(s.n_front)
        self._fr = _dense_middle(s.n_rear)

    def step(self, st: DwaState, path: GuidePath, s_proj: float, stop_at_end: bool,
             unchecked_from_m: float | None = None, nav: NavigationFunction | None = None,
             blocked: FloatArray | None = None, alpha: float | None = None
             ) -> tuple[float, float, float] | None:
        """One DWA step: the chosen (u, delta_F, delta_R), or None when nothing is admissible.
        `nav` and `blocked` (per path sample, 1 where the path is blocked): the avoidance mode
        (module docstring). `alpha`: the clearance reward's weight (None: the settings').

        The window's n_speed x n_front x n_rear commands are numbered u-major (command
        k = i_u P + i_f n_rear + i_r, P = n_front n_rear). What depends on the steering pair
        alone (kinematics, wheel-speed ratio, smoothness, crab) is computed for the P pairs;
        the rollouts, collision checks and costs only for the commands still in the running
        (early rejection): those within the wheel limit, then of those the collision-free
        ones. Each surviving command's numbers are the same floating-point operations as when
        the whole window was evaluated at once, so the choice is the same too
        (tests/test_planning_dwa.py keeps the whole-window step as the oracle)."""
        s, g = self.s, self.g
        T = s.period_s
        dmax, rate = g.max_steer_rad, g.max_steer_rate_rad_s * T
        direction = path.direction
        vmax = s.speed_m_s if direction > 0 else s.reverse_speed_m_s
        length = path.length_m
        v_ref = vmax
        if stop_at_end:
            v_ref = min(vmax, math.sqrt(2.0 * s.accel_m_s2 * max(length - s_proj, 0.0)))
        lo, hi = (0.0, vmax) if direction > 0 else (-vmax, 0.0)
        u0, u1 = max(st.u - s.accel_m_s2 * T, lo), min(st.u + s.accel_m_s2 * T, hi)
        if u1 < u0:  # moving against the piece's direction: brake
            u0 = u1 = st.u - math.copysign(min(abs(st.u), s.accel_m_s2 * T), st.u)
        # the window's axes: speeds, front and rear axle angles (clipped to +-dmax)
        U5 = u0 + (u1 - u0) * self._fu
        df9 = np.minimum(np.maximum(st.delta_front + rate * self._ff, -dmax), dmax)
        dr9 = np.minimum(np.maximum(st.delta_rear + rate * self._fr, -dmax), dmax)
        # per steering pair: `vehicle.steer_kinematics` (w, beta per unit u) and
        # `vehicle.wheel_speed_ratio`, inlined on the P pairs
        tf = np.tan(df9)[:, None]
        tr = np.tan(dr9)[None, :]
        w1 = ((self._b * tf + self._a * tr) / self._L).reshape(-1)
        r1 = ((tf - tr) / g.wheelbase_m).reshape(-1)
        r1c = r1[:, None]
        vx = 1.0 - r1c * self._wheel_y
        vy = w1[:, None] + r1c * self._wheel_x
        vx *= vx
        vy *= vy
        vx += vy
        ratio = np.maximum.reduce(np.sqrt(vx, out=vx), axis=1)
        # early rejection 1: the wheel limit
        aU5 = np.abs(U5)
        cand = np.flatnonzero(np.multiply.outer(aU5, ratio).reshape(-1)
                              <= g.max_speed_m_s + 1e-9)
        if len(cand) == 0:
            return None
        iu, ip = np.divmod(cand, self._P)
        U = U5[iu]
        beta = np.arctan(w1)
        # exact constant-twist rollouts at the checked steps, laid out (K, n): step-major, so
        # that every broadcast runs along the n commands; float32 (4x faster trigonometry),
        # relative to the vehicle
        r = U * r1[ip]
        r += np.where(r < 0, -1e-6, 1e-6)  # never 0: the closed form divides
        r32 = r.astype(np.float32)
        u = U.astype(np.float32)
        w = (U * w1[ip]).astype(np.float32)
        h = r32 * self._tk_check32
        h += np.float32(st.theta)
        c0, s0 = np.float32(math.cos(st.theta)), np.float32(math.sin(st.theta))
        ch, sh = np.cos(h), np.sin(h)
        dc, ds = ch - c0, sh - s0
        x = np.divide(u * ds + w * dc, r32).astype(np.float64)
        x += st.x
        y = np.divide(w * ds - u * dc, r32).astype(np.float64)
        y += st.y
        V = aU5[iu] / np.cos(beta)[ip]
        prog = V * self._tk_check  # along-path progress at each checked step
        prog += s_proj
        # the discs' cells (D, K, n), all at once, in the padded lookups; off the grid a cell
        # is clamped to its edge, whose cells are never free (the distance transform counts
        # beyond the edge as blocked): the pad reads the same, so clamping is needed only for
        # rollouts that may leave it (every position is within V t_end of the vehicle)
        inv = 1.0 / self.field.resolution_m
        offs = self._offsets[:, None, None]
        col = offs * ch.astype(np.float64)
        col += x
        col *= inv
        row = offs * sh.astype(np.float64)
        row += y
        row *= -inv
        reach = float(V.max()) * self._t_end + self._reach
        if not (self._x_ok[0] < st.x - reach and st.x + reach < self._x_ok[1]
                and self._y_ok[0] < st.y - reach and st.y + reach < self._y_ok[1]):
            f = self.field
            np.minimum(np.maximum(col, 0.0, out=col), f.width - 1.0, out=col)
            np.minimum(np.maximum(row, 0.0, out=row), f.height - 1.0, out=row)
        np.trunc(col, out=col)
        np.trunc(row, out=row)
        row += self._pad
        row *= self._wp
        row += col
        row += self._pad
        cells = row.astype(np.intp)
        # admissible: every checked pose's discs free (beyond a non-stopping end: not checked)
        beyond = None
        if not stop_at_end:
            limit = length if unchecked_from_m is None else unchecked_from_m
            beyond = prog > limit + 0.2
        for table in (self._free_flat, self._free_flat0):
            free = _all_rows(table[cells])  # every disc
            if beyond is not None:
                free |= beyond
            keep = np.flatnonzero(_all_rows(free))  # every checked step
            if len(keep):
                break
        else:
            return None
        # early rejection 2: costs of the admissible commands only
        centre = cells[self._centre_disc]
        if len(keep) < len(cand):
            x, y, prog, centre = x[:, keep], y[:, keep], prog[:, keep], centre[:, keep]
            ip, U, V, h_end = ip[keep], U[keep], V[keep], h[-1][keep]
        else:
            h_end = h[-1]
        # the objective: Eq. 23 of the paper, J = alpha d_O + beta d_goal, the dynamic
        # window's clearance and goal terms (Fox, Burgard & Thrun 1997, "The dynamic window
        # approach to collision avoidance", IEEE RAM 4(1), Eq. 11, whose velocity term is
        # w_speed here), with the tracking and smoothness terms of the module docstring
        # progress runs from s_proj (V >= 0) to at most s_proj + max(V) t_end
        px, py, j, dsj = path.interp_at(prog, s_proj, s_proj + float(V.max()) * self._t_end
                                        + 1e-9, extend=not stop_at_end)
        pth_end = path.theta_at(j[-1], dsj[-1])
        # squared tracking error, capped: a detour round an obstacle must stay affordable
        px -= x
        py -= y
        px *= px
        py *= py
        px += py
        err = np.minimum(px, s.track_cap_m ** 2, out=px)
        w_head, beta_goal = s.w_heading, s.beta
        if nav is not None and blocked is not None:
            err = err * (np.interp(prog, path.s, blocked) < 0.5)
            d_goal = nav(x[-1], y[-1])
            w_head, beta_goal = 0.0, s.nav_beta
        else:
            gx, gy = path.xy_at(np.array([s_proj + s.lookahead_m]), extend=not stop_at_end)
            d_goal = np.hypot(x[-1] - gx[0], y[-1] - gy[0])
        # the mean over the checked steps (summed in step order, as numpy's mean does)
        e_track = _sum_rows(err) / err.shape[0]
        e_head = np.abs(wrap(h_end - pth_end))
        clear = _min_rows(self._field_flat[centre]) - g.disc_radius_m
        pair = ((((df9 - st.delta_front) ** 2)[:, None] + ((dr9 - st.delta_rear) ** 2)[None, :])
                .reshape(-1) / (rate * rate)) * s.w_smooth
        crab = s.w_crab * np.abs(beta)
        J = beta_goal * d_goal
        J -= (s.alpha if alpha is None else alpha) * np.minimum(clear, s.clearance_cap_m)
        J += s.w_track * e_track
        J += w_head * e_head
        J += pair[ip]
        J += crab[ip]
        J += s.w_speed * ((V - v_ref) / vmax) ** 2
        b = int(np.argmin(J))
        k = int(ip[b])
        return float(U[b]), float(df9[k // s.n_rear]), float(dr9[k % s.n_rear])

    def follow(self, path: GuidePath, start: DwaState, stop_at_end: bool, t0: float = 0.0,
               settle_from_m: float | None = None) -> tuple[Trajectory, DwaState]:
        """Drive along `path` from `start` until its end (stopped there if `stop_at_end`).
        With `settle_from_m`, a non-stopping drive ends as soon as it is past that arc length
        (the rest of the path is a lead-in for the look-ahead: the next lane's own line,
        checked by the route, so rollouts are not checked beyond it)."""
        s, g = self.s, self.g
        st = DwaState(start.x, start.y, start.theta, start.u, start.delta_front,
                      start.delta_rear)
        rec: list[tuple[float, ...]] = []
        idx = 0
        reached = False
        steps = 0
        tcur = t0
        end = path.poses[-1]

        def record() -> None:
            tf, tr = math.tan(st.delta_front), math.tan(st.delta_rear)
            _, kap, bet = steer_kinematics(np.array([tf]), np.array([tr]), g)
            speed = st.u / math.cos(float(bet[0]))
            rec.append((tcur, st.x, st.y, st.theta, st.u, speed, float(kap[0]),
                        float(bet[0]), st.delta_front, st.delta_rear))

        record()
        # where the path itself is blocked for the footprint (an obstacle it does not know)
        blocked = (~self.field.footprint_free(path.poses[:, 0], path.poses[:, 1],
                                              path.poses[:, 2], g, s.margin_m)).astype(float)
        if settle_from_m is not None:
            blocked[path.s > settle_from_m + 0.2] = 0.0
        nav: NavigationFunction | None = None
        nav_until = -1.0
        need = 0.5 * g.width_m + s.margin_m + self.field.slack_m
        stalled = 0
        alpha = s.alpha
        while steps < s.max_steps:
            lo, hi = max(0, idx - 20), min(len(path.s), idx + 200)
            d2 = (path.poses[lo:hi, 0] - st.x) ** 2 + (path.poses[lo:hi, 1] - st.y) ** 2
            idx = lo + int(np.argmin(d2))
            s_proj = float(path.s[idx])
            dist_end = math.hypot(end[0] - st.x, end[1] - st.y)
            if stop_at_end:
                if (dist_end < s.goal_tolerance_m or s_proj >= path.length_m - 1e-6) \
                        and abs(st.u) < 0.05:
                    reached = True
                    break
            elif (s_proj >= path.length_m - 1e-6 or dist_end < s.goal_tolerance_m
                  or (settle_from_m is not None and s_proj >= settle_from_m)):
                reached = True
                break
            ahead = (path.s >= s_proj) & (path.s <= s_proj + s.blocked_ahead_m)
            if nav is None and blocked[ahead].any():
                after = np.flatnonzero((blocked < 0.5) & (path.s > s_proj)
                                       & (np.arange(len(path.s)) > np.flatnonzero(
                                           ahead & (blocked > 0.5)).max()))
                j = int(after[0]) if len(after) else len(path.s) - 1
                pts = np.vstack([[st.x, st.y], path.poses[idx:j + 1, :2]])
                nav = NavigationFunction(self.field, pts, path.poses[j, :2], need,
                                         s.nav_cell_m, s.nav_pad_m)
                nav_until = float(path.s[j])
            if nav is not None and s_proj >= nav_until - 0.05:
                nav = None
            cmd = self.step(st, path, s_proj, stop_at_end, settle_from_m, nav,
                            blocked if nav is not None else None, alpha)
            end_s = settle_from_m if settle_from_m is not None else path.length_m
            far = end_s - s_proj >= s.give_up_m
            fixed = st.u == 0.0 and cmd == (0.0, st.delta_front, st.delta_rear)
            stalled = stalled + 1 if cmd is not None and abs(cmd[0]) < 0.01 \
                and abs(st.u) < 0.01 else 0
            if alpha != 0.0 and cmd is not None and far and (fixed
                                                              or stalled > s.stall_steps):
                # stuck at rest short of the end, where this would fail (module docstring):
                # on without the clearance reward for the rest of this piece
                alpha = 0.0
                cmd = self.step(st, path, s_proj, stop_at_end, settle_from_m, nav,
                                blocked if nav is not None else None, alpha)
                stalled = 1 if cmd is not None and abs(cmd[0]) < 0.01 \
                    and abs(st.u) < 0.01 else 0
            if cmd is None or stalled > s.stall_steps:
                # boxed in: done if it is (nearly) there, else a failure for the caller
                reached = not far and abs(st.u) < 0.05
                break
            u, df, dr = cmd
            tf, tr = math.tan(df), math.tan(dr)
            w1, _, _ = steer_kinematics(np.array([tf]), np.array([tr]), g)
            w = u * float(w1[0])
            r = u * (tf - tr) / g.wheelbase_m
            T = s.period_s
            th1 = st.theta + r * T
            if abs(r * T) < 1e-9:
                dx = (u * math.cos(st.theta) - w * math.sin(st.theta)) * T
                dy = (u * math.sin(st.theta) + w * math.cos(st.theta)) * T
            else:
                dx = (u * (math.sin(th1) - math.sin(st.theta))
                      + w * (math.cos(th1) - math.cos(st.theta))) / r
                dy = (u * (math.cos(st.theta) - math.cos(th1))
                      + w * (math.sin(th1) - math.sin(st.theta))) / r
            st = DwaState(st.x + dx, st.y + dy, th1, u, df, dr)
            tcur += T
            steps += 1
            record()
        a = np.array(rec)
        return Trajectory(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], a[:, 6],
                          a[:, 7], a[:, 8], a[:, 9], reached=reached, steps=steps), st
