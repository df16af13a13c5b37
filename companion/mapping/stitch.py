"""Rows found tile by tile, stitched into the estate's rows and parcels (the tiled build).

Each tile detects rows in its extended region (core + overlap), so a row that crosses a
border is found, in part, by every tile it passes through: "pieces". Stitching:

1. Matching: two pieces of neighbouring tiles are one row when their directions agree
   (within `angle_tol_deg`, modulo 180 deg) and, over the stretch where both exist (at least
   `min_common_m` long, sampled every 0.5 m along the first), their axes are on average within
   `lateral_fraction` x spacing of each other (neighbouring rows are a spacing apart). Matches
   are joined transitively (union-find), so a row over 3 or more tiles is one row.
2. Axis: a piece's axis vertices (slice centroids) are kept where they lie in their tile's
   core: every stretch of a row is taken from the tile that saw the most around it, never
   from the edge of a tile's data, where a slice or a track is cut short. A row lying along a
   border takes its vertices from both tiles (two estimates of the same line, interleaved).
3. Ends: a piece's end is "cut" when it is within `cut_margin_m` of its tile's extended edge
   (the data stops there, not the canopy). Each row end is the outermost of the pieces' uncut
   ends (all ends if every one is cut), and among those within 0.5 m of it the one furthest
   from its tile's edge.
4. Parcels: rows are grouped by direction (within `angle_tol_deg` of a group's mean), as the
   single build's detector groups them (one parcel per dominant direction); each group gets
   one frame (the length-weighted mean direction), the median of its tiles' spacings, and
   its rows ordered and indexed as `rows.detect_rows` orders them. Parcels are numbered by
   total row length, largest first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.mapping.lines import length_m
from companion.mapping.rows import Parcel, ParcelFrame, parcel_from_axes
from companion.mapping.tiles import Rect, TileKey

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StitchSettings:
    angle_tol_deg: float = 3.0
    lateral_fraction: float = 0.25
    min_common_m: float = 1.0
    cut_margin_m: float = 3.0

    def __post_init__(self) -> None:
        for name in ("angle_tol_deg", "lateral_fraction", "min_common_m", "cut_margin_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"StitchSettings.{name} must be > 0, got {value!r}")


@dataclass(frozen=True, eq=False)
class RowPiece:
    """A row as one tile found it: `axis` (n, 2) origin-relative, its first and last vertex
    the end points the tile found; `angle_rad` and `spacing_m` of the tile's parcel."""

    tile: TileKey
    angle_rad: float
    axis: FloatArray
    spacing_m: float

    @property
    def length_m(self) -> float:
        return length_m(self.axis)


@dataclass(frozen=True, eq=False)
class StitchedRows:
    parcels: tuple[Parcel, ...]
    #: per row id, the tiles its pieces came from
    tiles_of_row: dict[int, tuple[TileKey, ...]] = field(default_factory=dict)
    pieces: int = 0
    dropped: int = 0  # components with no vertex in any of their tiles' cores


def _angle_diff(a: float, b: float) -> float:
    """Smallest difference of two line directions (modulo pi), radians."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)


def _mean_angle(angles: list[float], weights: list[float]) -> float:
    """Weighted mean of line directions (doubled angles), in [0, pi)."""
    c = sum(w * math.cos(2.0 * a) for a, w in zip(angles, weights, strict=True))
    s = sum(w * math.sin(2.0 * a) for a, w in zip(angles, weights, strict=True))
    return (0.5 * math.atan2(s, c)) % math.pi


def _uv_sorted(frame: ParcelFrame, axis: FloatArray) -> tuple[FloatArray, FloatArray]:
    u, v = frame.uv(axis[:, 0], axis[:, 1])
    order = np.argsort(u, kind="stable")
    return u[order], v[order]


def _same_row(p: RowPiece, q: RowPiece, s: StitchSettings) -> bool:
    if _angle_diff(p.angle_rad, q.angle_rad) > math.radians(s.angle_tol_deg):
        return False
    frame = ParcelFrame(p.angle_rad)
    pu, pv = _uv_sorted(frame, p.axis)
    qu, qv = _uv_sorted(frame, q.axis)
    lo, hi = max(pu[0], qu[0]), min(pu[-1], qu[-1])
    if hi - lo < s.min_common_m:
        return False
    u = np.linspace(lo, hi, max(int((hi - lo) / 0.5), 1) + 1)
    lateral = float(np.mean(np.abs(np.interp(u, pu, pv) - np.interp(u, qu, qv))))
    return lateral <= s.lateral_fraction * min(p.spacing_m, q.spacing_m)


class _Union:
    def __init__(self, n: int) -> None:
        self.parent = list(range(n))

    def find(self, a: int) -> int:
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def join(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _inside(points: FloatArray, rect: Rect) -> NDArray[np.bool_]:
    x0, y0, x1, y1 = rect
    return ((points[:, 0] >= x0) & (points[:, 0] < x1)
            & (points[:, 1] >= y0) & (points[:, 1] < y1))


def _margin(point: FloatArray, rect: Rect) -> float:
    x0, y0, x1, y1 = rect
    return float(min(point[0] - x0, x1 - point[0], point[1] - y0, y1 - point[1]))


@dataclass(frozen=True, eq=False)
class _Merged:
    angle_rad: float
    axis: FloatArray
    spacings: tuple[float, ...]
    tiles: tuple[TileKey, ...]

    @property
    def length_m(self) -> float:
        return length_m(self.axis)


def _pick_end(candidates: list[tuple[float, float, FloatArray]], low: bool
              ) -> tuple[float, FloatArray]:
    """(u, point) of a row end from (u, margin, point) candidates (module docstring, 3)."""
    extreme = min(c[0] for c in candidates) if low else max(c[0] for c in candidates)
    near = [c for c in candidates if abs(c[0] - extreme) <= 0.5]
    best = max(near, key=lambda c: c[1])
    return best[0], best[2]


def _merge(pieces: list[RowPiece], cores: dict[TileKey, Rect],
           extents: dict[TileKey, Rect], s: StitchSettings) -> _Merged | None:
    angle = _mean_angle([p.angle_rad for p in pieces], [max(p.length_m, 1e-3) for p in pieces])
    frame = ParcelFrame(angle)
    lows: list[tuple[float, float, FloatArray]] = []
    highs: list[tuple[float, float, FloatArray]] = []
    inner_u: list[FloatArray] = []
    inner_xy: list[FloatArray] = []
    for p in pieces:
        u, _ = frame.uv(p.axis[:, 0], p.axis[:, 1])
        axis = p.axis if u[-1] >= u[0] else p.axis[::-1]
        u = u if u[-1] >= u[0] else u[::-1]
        ext = extents[p.tile]
        lows.append((float(u[0]), _margin(axis[0], ext), axis[0]))
        highs.append((float(u[-1]), _margin(axis[-1], ext), axis[-1]))
        owned = _inside(axis[1:-1], cores[p.tile])
        inner_u.append(u[1:-1][owned])
        inner_xy.append(axis[1:-1][owned])
    uncut_lows = [c for c in lows if c[1] >= s.cut_margin_m] or lows
    uncut_highs = [c for c in highs if c[1] >= s.cut_margin_m] or highs
    u_lo, e_lo = _pick_end(uncut_lows, low=True)
    u_hi, e_hi = _pick_end(uncut_highs, low=False)
    if u_hi - u_lo <= 0.0:
        return None
    us = np.concatenate(inner_u)
    xy = np.concatenate(inner_xy).reshape(-1, 2)
    keep = (us > u_lo) & (us < u_hi)
    order = np.argsort(us[keep], kind="stable")
    axis = np.vstack([e_lo[None, :], xy[keep][order], e_hi[None, :]])
    tiles = tuple(sorted({p.tile for p in pieces}))
    return _Merged(angle, axis, tuple(p.spacing_m for p in pieces), tiles)


def stitch_rows(pieces: list[RowPiece], cores: dict[TileKey, Rect],
                extents: dict[TileKey, Rect], settings: StitchSettings | None = None
                ) -> StitchedRows:
    """The estate's parcels from the tiles' row pieces (module docstring); `cores` and
    `extents` are the tiles' rectangles in the pieces' (origin-relative) coordinates."""
    s = settings if settings is not None else StitchSettings()
    n = len(pieces)
    union = _Union(n)
    boxes = np.array([[*p.axis.min(axis=0), *p.axis.max(axis=0)] for p in pieces]
                     ).reshape(-1, 4)
    by_tile: dict[TileKey, list[int]] = {}
    for k, p in enumerate(pieces):
        by_tile.setdefault(p.tile, []).append(k)
    for a, p in enumerate(pieces):
        i, j = p.tile
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == 0 and dj == 0:
                    continue
                for b in by_tile.get((i + di, j + dj), []):
                    if b <= a:
                        continue
                    pa, pb = boxes[a], boxes[b]
                    pad = 0.5 * max(p.spacing_m, pieces[b].spacing_m)
                    if (pa[0] > pb[2] + pad or pb[0] > pa[2] + pad
                            or pa[1] > pb[3] + pad or pb[1] > pa[3] + pad):
                        continue
                    if _same_row(p, pieces[b], s):
                        union.join(a, b)
    groups: dict[int, list[RowPiece]] = {}
    for k, p in enumerate(pieces):
        groups.setdefault(union.find(k), []).append(p)
    merged: list[_Merged] = []
    dropped = 0
    for root in sorted(groups):
        m = _merge(groups[root], cores, extents, s)
        if m is None:
            dropped += 1
            continue
        merged.append(m)
    return _parcels(merged, s, len(pieces), dropped)


def _parcels(merged: list[_Merged], s: StitchSettings, n_pieces: int, dropped: int
             ) -> StitchedRows:
    tol = math.radians(s.angle_tol_deg)
    clusters: list[list[_Merged]] = []
    means: list[float] = []
    for row in sorted(merged, key=lambda r: -r.length_m):
        for k, mean in enumerate(means):
            if _angle_diff(row.angle_rad, mean) <= tol:
                clusters[k].append(row)
                means[k] = _mean_angle([r.angle_rad for r in clusters[k]],
                                       [r.length_m for r in clusters[k]])
                break
        else:
            clusters.append([row])
            means.append(row.angle_rad)
    order = sorted(range(len(clusters)), key=lambda k: -sum(r.length_m for r in clusters[k]))
    parcels: list[Parcel] = []
    tiles_of_row: dict[int, tuple[TileKey, ...]] = {}
    first_row = 0
    for index, k in enumerate(order):
        frame = ParcelFrame(means[k])
        rows = clusters[k]
        axes = [_uv_sorted(frame, r.axis) for r in rows]
        spacing = float(np.median([sp for r in rows for sp in r.spacings]))
        parcel = parcel_from_axes(index, frame, spacing, axes, first_row)
        # parcel_from_axes orders rows by mean v: map them back to their tiles
        mean_v = [float(np.mean(v)) for _, v in axes]
        by_order = sorted(range(len(rows)), key=lambda r: mean_v[r])
        for made, source in zip(parcel.rows, by_order, strict=True):
            tiles_of_row[made.index] = rows[source].tiles
        parcels.append(parcel)
        first_row += len(parcel.rows)
    return StitchedRows(tuple(parcels), tiles_of_row, n_pieces, dropped)
