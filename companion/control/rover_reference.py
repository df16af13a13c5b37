"""The rover's reference as the controller reads it, and the closest-point search on it.

A reference is plain arrays of one length (what `companion.planning` produces, or anything
else): t (s, non-decreasing), x, y (m), theta (rad, heading, counter-clockwise from +x), v
(m/s; its sign is not used), curvature (1/m: yaw rate per signed CoG speed, the curvature the
steering makes, the same forwards and backwards) and, optionally, sideslip (rad: the CoG's
velocity angle from the body axis, a crab; 0 when not given). One planar frame for the
reference and the state (`companion.control.rover_geometry`).

The direction of travel of each segment is its displacement against the heading (+1 forwards,
-1 reversing); a change of direction (a cusp of a multi-point turn) splits the reference into
pieces, driven one after the other. Consecutive samples closer than 1 mm are merged (the last
one kept).

The search (`ReferenceTracker.project`) is monotone: the segment index never decreases, only
segments that start within `window_m` of arc length ahead of the last projection are looked at,
and never past the end of the current piece, so the projection cannot jump to the next lane of
a headland turn (2.5 m away across, but metres ahead along the path) nor across a cusp, where
the path comes back over itself. The first segment of each piece extends backwards (a rover
that starts behind the reference, or past a cusp it has just reversed at), the last of each
piece forwards (overshoot at a cusp or at the end).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.control.errors import ControlSettingsError

FloatArray = NDArray[np.float64]
_MERGE_M = 1e-3


def wrap_pi(angle_rad: float) -> float:
    """Into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _column(name: str, values: ArrayLike, size: int | None) -> FloatArray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise ControlSettingsError(f"reference: {name} must be one-dimensional, got shape "
                                   f"{arr.shape}")
    if size is not None and arr.size != size:
        raise ControlSettingsError(f"reference: {name} has {arr.size} samples, t has {size}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ControlSettingsError(f"reference: {name}[{bad[0]}] is not finite "
                                   f"({arr[bad[0]]!r})")
    return arr


@dataclass(frozen=True, eq=False)
class RoverReference:
    """The validated reference (module docstring); build with `from_arrays`."""

    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    theta_rad: FloatArray  # unwrapped
    speed_m_s: FloatArray  # |v|
    curvature_1_m: FloatArray
    sideslip_rad: FloatArray
    s_m: FloatArray  # arc length at each sample
    direction: NDArray[np.int8]  # per segment (+1 / -1)
    pieces: tuple[tuple[int, int], ...]  # (first, last) segment of each piece

    @classmethod
    def from_arrays(cls, t: ArrayLike, x: ArrayLike, y: ArrayLike, theta: ArrayLike,
                    v: ArrayLike, curvature: ArrayLike,
                    sideslip: ArrayLike | None = None) -> RoverReference:
        t_s = _column("t", t, None)
        n = t_s.size
        cols = [_column(name, values, n) for name, values in
                (("x", x), ("y", y), ("theta", theta), ("v", v), ("curvature", curvature))]
        cols.append(np.zeros(n) if sideslip is None else _column("sideslip", sideslip, n))
        back = np.flatnonzero(np.diff(t_s) < 0.0)
        if back.size:
            k = int(back[0]) + 1
            raise ControlSettingsError(f"reference: t must be non-decreasing (t[{k}] = "
                                       f"{t_s[k]!r} < t[{k - 1}] = {t_s[k - 1]!r})")
        xs, ys, th, vs, ks, gs = cols
        # merge samples closer than 1 mm to the previous kept one (the later sample wins)
        keep = [0]
        for k in range(1, n):
            if math.hypot(xs[k] - xs[keep[-1]], ys[k] - ys[keep[-1]]) < _MERGE_M:
                keep[-1] = k
            else:
                keep.append(k)
        if len(keep) < 2:
            raise ControlSettingsError("reference: needs two samples at least 1 mm apart, "
                                       f"got {n} sample(s) spanning less")
        idx = np.array(keep)
        xs, ys, vs, ks, gs, t_s = xs[idx], ys[idx], vs[idx], ks[idx], gs[idx], t_s[idx]
        th = np.unwrap(th[idx])
        dx, dy = np.diff(xs), np.diff(ys)
        along = dx * np.cos(th[:-1]) + dy * np.sin(th[:-1])
        direction = np.where(along >= 0.0, 1, -1).astype(np.int8)
        cuts = np.flatnonzero(np.diff(direction) != 0) + 1
        bounds = [0, *cuts.tolist(), direction.size]
        pieces = tuple((bounds[i], bounds[i + 1] - 1) for i in range(len(bounds) - 1))
        s_m = np.concatenate([[0.0], np.cumsum(np.hypot(dx, dy))])
        return cls(t_s, xs, ys, th, np.abs(vs), ks, gs, s_m, direction, pieces)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def piece_end_s_m(self, piece: int) -> float:
        return float(self.s_m[self.pieces[piece][1] + 1])


class Projection(NamedTuple):
    """The closest point of the current piece and the errors there."""

    piece: int
    segment: int
    s_m: float  # arc length of the closest point (may be < 0 or past a piece end: extended)
    lateral_error_m: float  # + left of the direction of travel
    heading_error_rad: float  # theta - theta_ref, wrapped
    direction: int  # +1 forwards, -1 reversing
    speed_m_s: float  # |v| of the reference there
    remaining_m: float  # arc length to the end of the piece (< 0: past it)
    last_piece: bool


class ReferenceTracker:
    """The monotone closest-point search (module docstring)."""

    def __init__(self, reference: RoverReference, window_m: float = 2.0) -> None:
        if not (math.isfinite(window_m) and window_m > 0.0):
            raise ControlSettingsError(f"ReferenceTracker.window_m must be > 0, got {window_m!r}")
        self.reference = reference
        self.window_m = window_m
        r = reference
        seg_len = np.diff(r.s_m)
        self._ax, self._ay, self._len = r.x_m[:-1], r.y_m[:-1], seg_len
        self._tx, self._ty = np.diff(r.x_m) / seg_len, np.diff(r.y_m) / seg_len
        # the projection's parameter is clamped to [0, 1] on a segment, except backwards on
        # the first segment of a piece and forwards on its last (module docstring)
        self._f_lo, self._f_hi = np.zeros(seg_len.size), np.ones(seg_len.size)
        for first, last in r.pieces:
            self._f_lo[first], self._f_hi[last] = -np.inf, np.inf
        self._s = r.s_m.tolist()
        self._cols = [(float(a), float(b), float(c)) for a, b, c in
                      zip(r.sideslip_rad, r.curvature_1_m, r.speed_m_s, strict=True)]
        self.reset()

    def reset(self) -> None:
        self._piece = 0
        self._segment = 0
        self._s_last = 0.0

    @property
    def piece(self) -> int:
        return self._piece

    def next_piece(self) -> bool:
        """Move on to the next piece (after a cusp); False at the last one."""
        if self._piece + 1 >= len(self.reference.pieces):
            return False
        self._piece += 1
        self._segment = self.reference.pieces[self._piece][0]
        self._s_last = self._s[self._segment]
        return True

    def project(self, x_m: float, y_m: float, theta_rad: float) -> Projection:
        r = self.reference
        _first, last = r.pieces[self._piece]
        j0 = self._segment
        # the current segment and those that start within the window, in this piece
        j1 = max(bisect.bisect_right(self._s, self._s_last + self.window_m, j0 + 1, last + 1),
                 j0 + 1)
        ax, ay = self._ax[j0:j1], self._ay[j0:j1]
        tx, ty, ln = self._tx[j0:j1], self._ty[j0:j1], self._len[j0:j1]
        f = np.clip(((x_m - ax) * tx + (y_m - ay) * ty) / ln, self._f_lo[j0:j1],
                    self._f_hi[j0:j1])
        d2 = (x_m - ax - f * ln * tx) ** 2 + (y_m - ay - f * ln * ty) ** 2
        k = int(np.argmin(d2))  # the first of equals: the nearer along the path
        j, fj = j0 + k, float(f[k])
        self._segment = j
        s = self._s[j] + fj * float(ln[k])
        self._s_last = max(self._s_last, s)
        lateral = float(tx[k]) * (y_m - float(ay[k])) - float(ty[k]) * (x_m - float(ax[k]))
        fc = min(max(fj, 0.0), 1.0)
        theta_ref = float(r.theta_rad[j] + fc * (r.theta_rad[j + 1] - r.theta_rad[j]))
        speed = self._cols[j][2] + fc * (self._cols[j + 1][2] - self._cols[j][2])
        end = self._s[last + 1]
        return Projection(self._piece, j, s, lateral, wrap_pi(theta_rad - theta_ref),
                          int(r.direction[j]), speed, end - s,
                          self._piece == len(r.pieces) - 1)

    def feed_forward(self, s_m: float) -> tuple[float, float, float]:
        """(sideslip, curvature, |v|) of the reference at arc length s, within the current
        piece (held at its ends), linearly interpolated."""
        first, last = self.reference.pieces[self._piece]
        # samples first..last+1 belong to this piece
        k = min(max(bisect.bisect_right(self._s, s_m, first, last + 2) - 1, first), last)
        s0, s1 = self._s[k], self._s[k + 1]
        w = min(max((s_m - s0) / (s1 - s0), 0.0), 1.0)
        (g0, k0, v0), (g1, k1, v1) = self._cols[k], self._cols[k + 1]
        return g0 + w * (g1 - g0), k0 + w * (k1 - k0), v0 + w * (v1 - v0)
