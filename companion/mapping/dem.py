"""The ground model: a digital terrain model (DEM) from an unclassified cloud.

Method (grid-based, every pass a streaming binning over point chunks, so its memory is the
grid's, not the cloud's):

1. Lowest point per cell (`cell_m`, default 0.5 m) — the classic start of grid ground filters.
2. Low outliers (SfM's sunken points) are cells lower than the median of their 5 x 5
   neighbourhood by more than `despike_m`: dropped.
3. Progressive morphological filter, Zhang et al. (2003), "A progressive morphological filter
   for removing nonground measurements from airborne LIDAR data", IEEE TGRS 41(4) 872-882:
   grey openings of the lowest-point surface with windows growing exponentially
   (w_k = 2^(k+1) + 1 cells, up to `max_window_m`) flag cells that rise above the opened
   surface by more than dh_k = dh0 (first window), slope * (w_k - w_{k-1}) * cell + dh0
   (later ones), capped at dh_max. Canopy walls (< 1 m wide) go with the first windows, tree
   crowns with the largest; an opening preserves planes, so a steep smooth slope stays.
4. The lowest points of the remaining (ground) cells, interpolated (harmonic, `_fill`) over
   the others, give a first surface S0. It is biased low (the minimum of noisy points on a slope),
   so it only selects: the ground points are those within [S0 + band_low_m, S0 + band_high_m].
5. The DEM is the mean height of the ground points per cell (unbiased for a plane through the
   cell centre, unlike the minimum), then once more with the points within
   ±`refine_band_m` of that first mean. Cells without ground points (under canopies and
   trees) are interpolated harmonically from their neighbours; cells without any point stay
   nodata.

Heights are those of the cloud (m AMSL for an SfM cloud georeferenced in heights above mean
sea level). The DEM is written as a north-up GeoTIFF (rasterio, float32, nodata -9999) in the
cloud's CRS: the file the SITL reads as its terrain (`sitl.environment.GeoTiffTerrain`) and
the terrain-following guidance samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from numpy.typing import NDArray
from pyproj import CRS
from scipy import ndimage, sparse
from scipy.sparse import linalg as sparse_linalg

from companion.mapping.cloud_io import PointCloud
from companion.mapping.errors import EmptyCloudError
from companion.mapping.progress import Progress

NODATA = -9999.0
Chunks = Callable[[], Iterator[NDArray[np.floating]]]
Float32Grid = NDArray[np.float32]
Float64Array = NDArray[np.float64]


@dataclass(frozen=True)
class DemSettings:
    """Ground filter and grid (module docstring); lengths in metres."""

    cell_m: float = 0.5
    max_window_m: float = 9.0
    slope: float = 0.35
    dh0_m: float = 0.2
    dh_max_m: float = 3.0
    despike_m: float = 0.5
    band_low_m: float = -0.3
    band_high_m: float = 0.35
    refine_band_m: float = 0.15

    def __post_init__(self) -> None:
        for name in ("cell_m", "max_window_m", "dh0_m", "dh_max_m", "despike_m",
                     "band_high_m", "refine_band_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"DemSettings.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.slope) and self.slope >= 0.0):
            raise ValueError("DemSettings.slope must be >= 0")
        if not self.band_low_m < 0.0 < self.band_high_m:
            raise ValueError("DemSettings: band_low_m < 0 < band_high_m")
        if self.max_window_m < 3.0 * self.cell_m:
            raise ValueError("DemSettings.max_window_m must span at least 3 cells")


@dataclass(frozen=True)
class Grid:
    """A regular grid in origin-relative coordinates: cell (iy, ix) covers
    [x0 + ix c, x0 + (ix+1) c) x [y0 + iy c, y0 + (iy+1) c); iy grows northwards."""

    x0: float
    y0: float
    cell_m: float
    nx: int
    ny: int

    @classmethod
    def covering(cls, xmin: float, ymin: float, xmax: float, ymax: float, cell_m: float
                 ) -> Grid:
        x0 = math.floor(xmin / cell_m) * cell_m
        y0 = math.floor(ymin / cell_m) * cell_m
        nx = max(math.floor((xmax - x0) / cell_m) + 1, 2)
        ny = max(math.floor((ymax - y0) / cell_m) + 1, 2)
        return cls(x0, y0, cell_m, nx, ny)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.ny, self.nx)

    def flat_index(self, x: NDArray[np.floating], y: NDArray[np.floating]
                   ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        ix = np.floor((x - self.x0) / self.cell_m).astype(np.int64)
        iy = np.floor((y - self.y0) / self.cell_m).astype(np.int64)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        return iy * self.nx + ix, inside

    def centres(self) -> tuple[Float64Array, Float64Array]:
        xs = self.x0 + (np.arange(self.nx, dtype=np.float64) + 0.5) * self.cell_m
        ys = self.y0 + (np.arange(self.ny, dtype=np.float64) + 0.5) * self.cell_m
        return xs, ys


@dataclass(frozen=True, eq=False)
class Dem:
    """Ground heights per cell (rows south to north), NaN where there is no data; `filled`
    has every cell interpolated or extrapolated, for evaluating heights anywhere nearby."""

    grid: Grid
    heights: Float32Grid
    filled: Float32Grid
    origin: tuple[float, float, float]
    crs: CRS | None
    ground_points: int

    def height_at(self, x: NDArray[np.floating], y: NDArray[np.floating]
                  ) -> NDArray[np.float32]:
        """Bilinear height between cell centres at origin-relative (x, y); outside the grid
        the edge cells' planes are extended."""
        return _bilinear(self.grid, self.filled, x, y)

    def geotransform(self) -> tuple[float, float, float, float, float, float]:
        """GDAL/affine (a, b, c, d, e, f) of the north-up raster in absolute coordinates."""
        g = self.grid
        left = self.origin[0] + g.x0
        top = self.origin[1] + g.y0 + g.ny * g.cell_m
        return (g.cell_m, 0.0, left, 0.0, -g.cell_m, top)

    def write_geotiff(self, path: str | Path) -> Path:
        """North-up float32 GeoTIFF of heights (m), nodata -9999, in the cloud's CRS (none
        for a local cloud), deflate-compressed."""
        out = Path(path)
        data = np.where(np.isfinite(self.heights), self.heights + self.origin[2], NODATA)
        profile = {
            "driver": "GTiff", "height": self.grid.ny, "width": self.grid.nx, "count": 1,
            "dtype": "float32", "nodata": NODATA, "compress": "deflate",
            "transform": rasterio.Affine(*self.geotransform()),
        }
        if self.crs is not None:
            profile["crs"] = rasterio.crs.CRS.from_wkt(self.crs.to_wkt())
        with rasterio.open(str(out), "w", **profile) as dst:
            dst.write(data[::-1].astype(np.float32), 1)
            dst.update_tags(UNITS="metre", CONTENT="ground heights (DEM) from companion map")
        return out


def _bilinear(grid: Grid, values: Float32Grid, x: NDArray[np.floating],
              y: NDArray[np.floating]) -> NDArray[np.float32]:
    fx = (np.asarray(x, np.float32) - np.float32(grid.x0)) / np.float32(grid.cell_m) - 0.5
    fy = (np.asarray(y, np.float32) - np.float32(grid.y0)) / np.float32(grid.cell_m) - 0.5
    ix = np.clip(np.floor(fx).astype(np.int64), 0, grid.nx - 2)
    iy = np.clip(np.floor(fy).astype(np.int64), 0, grid.ny - 2)
    tx = fx - ix
    ty = fy - iy
    flat = values.reshape(-1)
    i = iy * grid.nx + ix
    h00 = flat[i]
    h01 = flat[i + 1]
    h10 = flat[i + grid.nx]
    h11 = flat[i + grid.nx + 1]
    top = h00 + tx * (h01 - h00)
    bottom = h10 + tx * (h11 - h10)
    result: NDArray[np.float32] = (top + ty * (bottom - top)).astype(np.float32, copy=False)
    return result


def _fill(grid: Grid, values: Float64Array) -> Float64Array:
    """Fill the NaN cells by harmonic (Laplace) interpolation from the valid ones: the
    5-point Laplacian is zero on every filled cell (zero normal gradient at the grid's edge),
    solved as one sparse system. Harmonic fills reproduce planes exactly inside holes, unlike
    nearest-neighbour or averaging fills, and cost ~0.1 s for 1e5 unknowns."""
    valid = np.isfinite(values)
    if valid.all():
        return values
    if not valid.any():
        return np.zeros_like(values)
    ny, nx = values.shape
    unknown = ~valid
    m = int(unknown.sum())
    uid = np.full(values.shape, -1, np.int64)
    uid[unknown] = np.arange(m)
    diag = np.zeros(m)
    rhs = np.zeros(m)
    rows: list[NDArray[np.int64]] = []
    cols: list[NDArray[np.int64]] = []
    known_values = np.where(valid, values, 0.0)
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        # cells (y, x) whose neighbour (y + dy, x + dx) is inside the grid
        ys = slice(max(-dy, 0), ny - max(dy, 0))
        xs = slice(max(-dx, 0), nx - max(dx, 0))
        nys = slice(max(dy, 0), ny - max(-dy, 0))
        nxs = slice(max(dx, 0), nx - max(-dx, 0))
        centre = uid[ys, xs]
        neighbour = uid[nys, nxs]
        has = centre >= 0
        diag_idx = centre[has]
        np.add.at(diag, diag_idx, 1.0)
        both = has & (neighbour >= 0)
        rows.append(centre[both])
        cols.append(neighbour[both])
        only = has & (neighbour < 0)
        np.add.at(rhs, centre[only], known_values[nys, nxs][only])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    matrix = sparse.csr_matrix(
        (np.concatenate([diag, -np.ones(len(r))]),
         (np.concatenate([np.arange(m), r]), np.concatenate([np.arange(m), c]))),
        shape=(m, m),
    )
    solution = sparse_linalg.spsolve(matrix.tocsc(), rhs)
    out = values.copy()
    out[unknown] = solution
    return out


def _windows(settings: DemSettings) -> list[int]:
    largest = max(round(settings.max_window_m / settings.cell_m), 3)
    sizes = []
    k = 1
    while True:
        w = 2 ** k + 1
        if w > largest:
            break
        sizes.append(w)
        k += 1
    if not sizes or sizes[-1] < largest:
        sizes.append(largest | 1)  # odd
    return sizes


def progressive_morphological_filter(surface: Float64Array, settings: DemSettings
                                     ) -> NDArray[np.bool_]:
    """Zhang et al. (2003) on a filled lowest-point grid: True where the cell is non-ground."""
    nonground = np.zeros(surface.shape, bool)
    current = surface
    previous_w = 1
    for k, w in enumerate(_windows(settings)):
        opened = ndimage.grey_opening(current, size=(w, w), mode="nearest")
        if k == 0:
            dh = settings.dh0_m
        else:
            dh = min(settings.slope * (w - previous_w) * settings.cell_m + settings.dh0_m,
                     settings.dh_max_m)
        nonground |= (current - opened) > dh
        current = opened
        previous_w = w
    return nonground


def build_dem(
    chunks: Chunks,
    grid: Grid,
    origin: tuple[float, float, float],
    crs: CRS | None,
    settings: DemSettings | None = None,
    n_points: int | None = None,
    progress: bool = False,
    source: str | None = None,
) -> Dem:
    """The DEM (module docstring) from a chunk factory: every call of `chunks()` iterates the
    cloud's origin-relative (n, 3) coordinates once more (three passes)."""
    return build_dem_cells(chunks, grid, origin, crs, settings, n_points, progress,
                           source)[0]


def build_dem_cells(
    chunks: Chunks,
    grid: Grid,
    origin: tuple[float, float, float],
    crs: CRS | None,
    settings: DemSettings | None = None,
    n_points: int | None = None,
    progress: bool = False,
    source: str | None = None,
) -> tuple[Dem, NDArray[np.int64], NDArray[np.bool_]]:
    """`build_dem`, and per cell its ground points and whether any point fell in it (the
    tiled build keeps a tile's core cells of each)."""
    s = settings if settings is not None else DemSettings()
    size = grid.nx * grid.ny
    lowest = np.full(size, np.inf, np.float32)
    any_count = np.zeros(size, np.int64)
    total = n_points if n_points is not None else 1
    with Progress(3 * total, "ground", enabled=progress) as bar:
        for chunk in chunks():
            idx, inside = grid.flat_index(chunk[:, 0], chunk[:, 1])
            idx = idx[inside]
            np.minimum.at(lowest, idx, chunk[inside, 2].astype(np.float32))
            any_count += np.bincount(idx, minlength=size)
            bar.advance(len(chunk))
        covered = (any_count > 0).reshape(grid.shape)
        if not covered.any():
            raise EmptyCloudError(source, "no points inside the DEM grid")
        low = lowest.astype(np.float64).reshape(grid.shape)
        low[~covered] = np.nan
        # low outliers: far below their neighbourhood's median
        filled_low = _fill(grid, low)
        median = ndimage.median_filter(filled_low, size=5, mode="nearest")
        spikes = covered & (low < median - s.despike_m)
        low[spikes] = np.nan
        filled_low = _fill(grid, low)
        nonground = progressive_morphological_filter(filled_low, s)
        seeds = np.where(covered & ~spikes & ~nonground, low, np.nan)
        if not np.isfinite(seeds).any():
            raise EmptyCloudError(source, "no ground found (every cell looks like an object)")
        surface = _fill(grid, seeds).astype(np.float32)

        mean1 = _band_mean(chunks, grid, surface, s.band_low_m, s.band_high_m, bar)[0]
        surface1 = _fill(grid, mean1).astype(np.float32)
        mean2, count2 = _band_mean(chunks, grid, surface1, -s.refine_band_m, s.refine_band_m,
                                   bar)
    filled = _fill(grid, mean2)
    # nodata where no point at all: a cell's neighbours' points are enough to trust it
    trusted = ndimage.binary_dilation(covered, iterations=1)
    heights = np.where(trusted, filled, np.nan).astype(np.float32)
    return (Dem(grid, heights, filled.astype(np.float32), origin, crs, int(count2.sum())),
            count2, covered)


def _band_mean(chunks: Chunks, grid: Grid, surface: Float32Grid, low_m: float, high_m: float,
               bar: Progress) -> tuple[Float64Array, NDArray[np.int64]]:
    size = grid.nx * grid.ny
    sums = np.zeros(size)
    counts = np.zeros(size, np.int64)
    for chunk in chunks():
        dz = chunk[:, 2] - _bilinear(grid, surface, chunk[:, 0], chunk[:, 1])
        keep = (dz >= low_m) & (dz <= high_m)
        idx, inside = grid.flat_index(chunk[keep, 0], chunk[keep, 1])
        idx = idx[inside]
        sums += np.bincount(idx, weights=chunk[keep, 2][inside].astype(np.float64),
                            minlength=size)
        counts += np.bincount(idx, minlength=size)
        bar.advance(len(chunk))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return mean.reshape(grid.shape), counts.reshape(grid.shape)


def dem_from_cloud(cloud: PointCloud, settings: DemSettings | None = None,
                   progress: bool = False, chunk_points: int = 2_000_000) -> Dem:
    """`build_dem` over an in-memory cloud."""
    s = settings if settings is not None else DemSettings()
    xmin, ymin, _, xmax, ymax, _ = cloud.bounds()
    grid = Grid.covering(xmin, ymin, xmax, ymax, s.cell_m)
    return build_dem(lambda: cloud.chunks(chunk_points), grid, cloud.origin, cloud.crs, s,
                     cloud.n_points, progress, cloud.source)
