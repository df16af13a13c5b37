"""Square tiles of an estate's cloud, with overlap, spilled to disk (the tiled map build).

Tiles are fixed in the cloud's own CRS, not in the map's origin, so that a point's tile is
known before the whole cloud has been seen: tile (i, j) has the core [i M, (i+1) M) x
[j M, (j+1) M) (M = `tile_m`, absolute metres) and the extended region of its core grown by
`overlap_m` on every side. Every point belongs to the core of exactly one tile (the half-open
rule, decided in float64) and to the extended regions of up to three neighbours; since the
overlap is narrower than a tile, only the 3 x 3 neighbourhood can share a point.

On disk (`write_parts`): one .npy file per (piece of the input file, chunk, tile), float32
(n, 3) coordinates relative to the tile's south-west core corner (x, y; z as it is), the
tile's core points first. A tile is loaded by concatenating its parts (`load_tile`), which
only the task building that tile does: no process holds more than a tile and a chunk.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from companion.mapping.dem import Grid

TileKey = tuple[int, int]
Rect = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
Float32Array = NDArray[np.float32]
Float64Array = NDArray[np.float64]


@dataclass(frozen=True)
class TileSettings:
    """Tile side and overlap (metres); `piece_points` points per split task;
    `rows_per_task` rows per meshing task."""

    tile_m: float
    overlap_m: float = 15.0
    piece_points: int = 2_000_000
    rows_per_task: int = 8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tile_m) and self.tile_m > 0.0):
            raise ValueError(f"--tile-m must be a positive number of metres, got {self.tile_m!r}")
        if not (math.isfinite(self.overlap_m) and self.overlap_m > 0.0):
            raise ValueError(f"the tile overlap must be > 0 m, got {self.overlap_m!r}")
        if self.tile_m <= self.overlap_m:
            raise ValueError(f"--tile-m {self.tile_m:g} must be larger than the tiles' "
                             f"overlap ({self.overlap_m:g} m)")
        if self.piece_points < 1 or self.rows_per_task < 1:
            raise ValueError("TileSettings: piece_points and rows_per_task must be >= 1")


@dataclass(frozen=True)
class TilePart:
    """One spilled file of a tile: `n` points, the first `n_core` in the tile's core."""

    path: str
    n: int
    n_core: int


def core_rect(key: TileKey, tile_m: float) -> Rect:
    """The tile's core in absolute coordinates."""
    i, j = key
    return (i * tile_m, j * tile_m, (i + 1) * tile_m, (j + 1) * tile_m)


def extended_rect(key: TileKey, tile_m: float, overlap_m: float) -> Rect:
    x0, y0, x1, y1 = core_rect(key, tile_m)
    return (x0 - overlap_m, y0 - overlap_m, x1 + overlap_m, y1 + overlap_m)


def shifted(rect: Rect, dx: float, dy: float) -> Rect:
    return (rect[0] - dx, rect[1] - dy, rect[2] - dx, rect[3] - dy)


def split_points(xyz: Float64Array, tile_m: float, overlap_m: float
                 ) -> dict[TileKey, tuple[Float32Array, int]]:
    """Absolute float64 (n, 3) points -> per tile, (its points relative to its core corner,
    core points first; how many are core points)."""
    if not len(xyz):
        return {}
    x = xyz[:, 0]
    y = xyz[:, 1]
    i = np.floor(x / tile_m).astype(np.int64)
    j = np.floor(y / tile_m).astype(np.int64)
    fx = x - i * tile_m
    fy = y - j * tile_m
    member_x = {0: np.ones(len(x), bool), -1: fx < overlap_m, 1: fx >= tile_m - overlap_m}
    member_y = {0: np.ones(len(y), bool), -1: fy < overlap_m, 1: fy >= tile_m - overlap_m}
    keys_i: list[NDArray[np.int64]] = []
    keys_j: list[NDArray[np.int64]] = []
    points: list[NDArray[np.intp]] = []
    core: list[NDArray[np.bool_]] = []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            idx = np.flatnonzero(member_x[di] & member_y[dj])
            if not len(idx):
                continue
            keys_i.append(i[idx] + di)
            keys_j.append(j[idx] + dj)
            points.append(idx)
            core.append(np.full(len(idx), di == 0 and dj == 0))
    ki = np.concatenate(keys_i)
    kj = np.concatenate(keys_j)
    pi = np.concatenate(points)
    pc = np.concatenate(core)
    # one integer key: by tile, core points first
    i_lo, j_lo = int(ki.min()), int(kj.min())
    span_j = int(kj.max()) - j_lo + 1
    combined = ((ki - i_lo) * span_j + (kj - j_lo)) * 2 + (~pc)
    if int(combined.max()) < 2 ** 15:  # numpy sorts 16-bit integers by radix: O(n)
        combined = combined.astype(np.int16)
    order = np.argsort(combined, kind="stable")
    combined = combined[order]
    tile_of = combined >> 1
    breaks = np.flatnonzero(np.diff(tile_of) != 0) + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [len(combined)]])
    pi = np.take(pi, order)
    is_core = (combined & 1) == 0
    out: dict[TileKey, tuple[Float32Array, int]] = {}
    for a, b in zip(starts, ends, strict=True):
        first = order[a]
        key = (int(ki[first]), int(kj[first]))
        # np.take, not fancy indexing: several times faster for rows of a 2-D array
        rel = np.take(xyz, pi[a:b], axis=0)
        rel -= np.array([key[0] * tile_m, key[1] * tile_m, 0.0])
        out[key] = (rel.astype(np.float32), int(is_core[a:b].sum()))
    return out


def tile_dir(work: Path, key: TileKey) -> Path:
    return work / "tiles" / f"{key[0]}_{key[1]}"


def write_parts(work: Path, name: str, split: dict[TileKey, tuple[Float32Array, int]]
                ) -> dict[TileKey, TilePart]:
    """Spill one chunk's tile point sets as `<work>/tiles/<i>_<j>/<name>.npy`."""
    out: dict[TileKey, TilePart] = {}
    for key, (rel, n_core) in split.items():
        folder = tile_dir(work, key)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}.npy"
        np.save(path, rel, allow_pickle=False)
        out[key] = TilePart(os.fspath(path), len(rel), n_core)
    return out


def load_tile(parts: list[TilePart], key: TileKey, tile_m: float,
              origin: tuple[float, float, float]) -> tuple[Float32Array, NDArray[np.bool_]]:
    """A tile's points relative to the map's `origin` (float32) and its core mask."""
    total = sum(p.n for p in parts)
    xyz = np.empty((total, 3), np.float32)
    core = np.zeros(total, bool)
    shift = np.array([key[0] * tile_m - origin[0], key[1] * tile_m - origin[1], -origin[2]])
    filled = 0
    for part in parts:
        rel = np.load(part.path, allow_pickle=False)
        block = xyz[filled:filled + part.n]
        np.add(rel, shift, out=block, casting="same_kind")
        core[filled:filled + part.n_core] = True
        filled += part.n
    return xyz, core


# --------------------------------------------------------------------------------------------
# The estate's DEM grid cut along the tiles


@dataclass(frozen=True)
class GridWindow:
    """A tile's window of the estate grid: cells [iy0:iy1, ix0:ix1] (its extended region);
    of them, [cy0:cy1, cx0:cx1] (estate grid indices) have their centres in its core."""

    ix0: int
    ix1: int
    iy0: int
    iy1: int
    cx0: int
    cx1: int
    cy0: int
    cy1: int

    def grid(self, estate: Grid) -> Grid:
        c = estate.cell_m
        return Grid(estate.x0 + self.ix0 * c, estate.y0 + self.iy0 * c, c,
                    self.ix1 - self.ix0, self.iy1 - self.iy0)

    @property
    def core_in_window(self) -> tuple[slice, slice]:
        return (slice(self.cy0 - self.iy0, self.cy1 - self.iy0),
                slice(self.cx0 - self.ix0, self.cx1 - self.ix0))

    @property
    def core(self) -> tuple[slice, slice]:
        return (slice(self.cy0, self.cy1), slice(self.cx0, self.cx1))


def grid_windows(estate: Grid, origin: tuple[float, float, float], keys: list[TileKey],
                 tile_m: float, overlap_m: float) -> dict[TileKey, GridWindow]:
    """Each tile's window of the estate grid. A cell belongs to the core of the tile its
    centre is in (decided once per grid column and row, so the cores partition the grid)."""
    xs, ys = estate.centres()
    ax = xs + origin[0]
    ay = ys + origin[1]
    col_tile = np.floor(ax / tile_m).astype(np.int64)
    row_tile = np.floor(ay / tile_m).astype(np.int64)
    out: dict[TileKey, GridWindow] = {}
    for key in keys:
        i, j = key
        cx0 = int(np.searchsorted(col_tile, i, "left"))
        cx1 = int(np.searchsorted(col_tile, i, "right"))
        cy0 = int(np.searchsorted(row_tile, j, "left"))
        cy1 = int(np.searchsorted(row_tile, j, "right"))
        ex0, ey0, ex1, ey1 = extended_rect(key, tile_m, overlap_m)
        ix0 = int(np.searchsorted(ax, ex0, "left"))
        ix1 = int(np.searchsorted(ax, ex1, "left"))
        iy0 = int(np.searchsorted(ay, ey0, "left"))
        iy1 = int(np.searchsorted(ay, ey1, "left"))
        # at least 2 x 2 cells (bilinear interpolation needs them)
        ix0, ix1 = _at_least_two(ix0, ix1, estate.nx)
        iy0, iy1 = _at_least_two(iy0, iy1, estate.ny)
        out[key] = GridWindow(ix0, ix1, iy0, iy1, cx0, cx1, cy0, cy1)
    return out


def _at_least_two(lo: int, hi: int, n: int) -> tuple[int, int]:
    if hi - lo >= 2:
        return lo, hi
    hi = min(max(hi, lo + 2), n)
    lo = max(min(lo, hi - 2), 0)
    return lo, hi
