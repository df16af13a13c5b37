"""How high a straight leg passes over the vine rows: the check of the quadrotor's diagonal
return home (Mammarella et al. 2022, §4.2.1: "diagonally overfly the entire vineyard and
return home without colliding with any vine row") against the terrain and the canopy, not
assumed.

A row is its axis (a polyline, local north/east metres) with the canopy's top height above
the ground along it and the canopy's half width. A point of the leg within the half width
of a row's axis is over that row's canopy, whose top there is the ground (the DEM) plus the
top height interpolated along the axis at the point's projection. The leg's height is the
terrain ramp between its two waypoints (`ramp_height_m`, the heights the reference flies).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from companion.guidance.errors import GuidanceError
from companion.guidance.waypoints import Waypoint, ramp_height_m

#: (north_m, east_m) arrays -> ground height (m, the heights' datum, e.g. AMSL) arrays
Ground = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class CanopyRow:
    """One vine row: its axis (K × 2, north/east m, K >= 2), the canopy top above the ground
    at each axis vertex (K values, or one for the whole row) and the canopy half width."""

    axis_ne_m: np.ndarray
    top_agl_m: np.ndarray | float
    half_width_m: float = 0.3

    def __post_init__(self) -> None:
        axis = np.asarray(self.axis_ne_m, dtype=float)
        if axis.ndim != 2 or axis.shape[1] != 2 or axis.shape[0] < 2:
            raise GuidanceError(f"CanopyRow: axis must be K × 2 with K >= 2, got shape "
                                f"{axis.shape}")
        top = np.broadcast_to(np.asarray(self.top_agl_m, dtype=float), (axis.shape[0],))
        if not (np.all(np.isfinite(axis)) and np.all(np.isfinite(top))):
            raise GuidanceError("CanopyRow: non-finite axis or top height")
        if not (math.isfinite(self.half_width_m) and self.half_width_m >= 0.0):
            raise GuidanceError("CanopyRow: half_width_m must be >= 0")
        object.__setattr__(self, "axis_ne_m", axis)
        object.__setattr__(self, "top_agl_m", top.copy())

    def project(self, north_m: np.ndarray, east_m: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance to the axis, canopy top above the ground at the nearest axis point,
        beside: whether that point is inside the axis rather than at one of its ends) per
        point."""
        pts = np.column_stack([np.ravel(north_m), np.ravel(east_m)])
        a, b = self.axis_ne_m[:-1], self.axis_ne_m[1:]
        seg = b - a
        length2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12)
        # projection parameter of every point on every segment, clamped to the segment
        raw = np.einsum("pij,ij->pi", pts[:, None, :] - a[None], seg) / length2
        t = np.clip(raw, 0.0, 1.0)
        foot = a[None] + t[..., None] * seg[None]
        dist = np.linalg.norm(pts[:, None, :] - foot, axis=2)
        best = np.argmin(dist, axis=1)
        rows = np.arange(pts.shape[0])
        top = np.asarray(self.top_agl_m)
        top_at = top[best] + t[rows, best] * (top[best + 1] - top[best])
        last = seg.shape[0] - 1
        tb = raw[rows, best]
        beside = ~(((best == 0) & (tb < 0.0)) | ((best == last) & (tb > 1.0)))
        return dist[rows, best], top_at, beside

    def canopy_cover(self, north_m: np.ndarray, east_m: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """(covered, top_agl) per point: whether it is within the half width of the axis,
        and the canopy top above the ground at its projection on the axis."""
        dist, top_at, _beside = self.project(north_m, east_m)
        return dist <= self.half_width_m, top_at


@dataclass(frozen=True, slots=True)
class LegClearance:
    """The leg's least height above what is under it."""

    min_clearance_m: float  # over the canopy where the leg overflies a row, else the ground
    terrain_clearance_m: float  # above the ground, anywhere on the leg
    row_clearance_m: float | None  # above the canopy tops; None if no row is overflown
    at_ne_m: tuple[float, float]  # where the least clearance is
    row_index: int | None  # the row there (None: over the ground between rows)
    rows_overflown: int


def leg_clearance(start: Waypoint, end: Waypoint, rows: Sequence[CanopyRow], ground: Ground,
                  step_m: float = 0.05) -> LegClearance:
    """The clearance of the leg start -> end (heights by the terrain ramp) over the rows'
    canopy and the ground, sampled every `step_m` along the leg."""
    if not (math.isfinite(step_m) and step_m > 0.0):
        raise GuidanceError("leg_clearance: step_m must be > 0")
    length = math.hypot(end.north_m - start.north_m, end.east_m - start.east_m)
    count = max(2, math.ceil(length / step_m) + 1)
    frac = np.linspace(0.0, 1.0, count)
    north = start.north_m + frac * (end.north_m - start.north_m)
    east = start.east_m + frac * (end.east_m - start.east_m)
    height = np.array([ramp_height_m(start, end, n, e) for n, e in zip(north, east,
                                                                         strict=True)])
    ground_h = np.asarray(ground(north, east), dtype=float)
    if ground_h.shape != north.shape or not np.all(np.isfinite(ground_h)):
        raise GuidanceError("leg_clearance: the ground gave no finite height along the leg")
    above_ground = height - ground_h
    clearance = above_ground.copy()  # over the canopy where covered, else over the ground
    which = np.full(count, -1)
    over_rows = math.inf
    overflown = 0
    for index, row in enumerate(rows):
        covered, top = row.canopy_cover(north, east)
        if not np.any(covered):
            continue
        overflown += 1
        over = np.where(covered, above_ground - top, np.inf)
        over_rows = min(over_rows, float(np.min(over)))
        lower = over < clearance
        clearance[lower] = over[lower]
        which[lower] = index
    worst = int(np.argmin(clearance))
    return LegClearance(float(clearance[worst]), float(np.min(above_ground)),
                        over_rows if overflown else None,
                        (float(north[worst]), float(east[worst])),
                        int(which[worst]) if which[worst] >= 0 else None, overflown)
