"""Estate-scale maps: the map build cut into tiles and run as Dask tasks
(``companion map build CLOUD --out DIR --tile-m M [--scheduler ADDRESS] [--workers N]``).

A whole estate (100 ha at 1500 points/m^2: ~1.5 billion points, ~36 GB as float64 xyz) does
not fit one build in memory; here no process holds more than a tile. Stages (each task is a
Dask task; the client, "the driver", keeps only small things: the DEM, row axes, meshes):

1. split: the file is cut into pieces (`cloud_io.plan_pieces`: LAS/LAZ by seeking, binary PLY
   by offset; a text file is one sequential piece), each read in chunks by a task that spills
   every chunk's points per tile to ``<out>/.tiles/`` (`tiles`: square tiles of `tile_m`,
   overlap `overlap_m` > a row spacing, in the cloud's CRS).
2. tile DEMs: each tile's DEM over its extended region (`dem.build_dem`, on a window of the
   estate's grid); its core cells are pasted into the estate's DEM. The ground filter's
   reach (windows up to 9 m, harmonic fills that are local under a row) is inside the
   overlap, so a core's cells are what the single build computes there. Cells of tiles
   without points stay nodata (their extrapolated `filled` value, never written, is the
   nearest cell's).
3. tile rows: the canopy of each tile's extended region above the estate's DEM, and its rows
   (`rows.detect_rows`) as pieces; the tile's core canopy points are spilled.
4. stitch (driver): pieces -> the estate's rows and parcels (`stitch`).
5. row points: per tile, its core canopy points within each crossing row's corridor, spilled
   per row (every canopy point is in exactly one core, so a row's points are read once).
6. meshes: per batch of rows, each row's light mesh from its points and a DEM window.
7. occupancy and corridors (driver), per parcel as in the single build, then the same files
   (`pipeline.write_map`).

The DEM is written as one GeoTIFF (dem.tif), not a VRT over tile GeoTIFFs: the SITL, the
survey planner and GIS read one file, and the DEM is ~1/375 of the cloud (0.5 m cells at
1500 points/m^2: 16 MB of float32 for 100 ha), so the merged raster fits the driver.

report.json has the single build's keys plus ``tiles`` (side, overlap, counts, points per
tile), ``workers`` (address, pid, RSS at the start and the peak, per worker), ``task_cpu_s``
and ``task_wall_max_s`` per stage; ``timings_s`` are the driver's wall times per stage.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS
from scipy import ndimage

from companion.mapping.canopy import CanopyPoints, CanopySettings, extract_canopy
from companion.mapping.cloud_io import CloudPieces, check_not_degrees, plan_pieces, read_piece
from companion.mapping.cluster import ClusterSettings, dask_client, peak_rss_mb, reset_peak_rss
from companion.mapping.corridors import build_corridors
from companion.mapping.dem import Dem, DemSettings, Grid, build_dem_cells
from companion.mapping.errors import BoundaryError, EmptyCloudError, NoRowsError
from companion.mapping.meshes import MeshSettings, RowMesh, build_row_mesh
from companion.mapping.occupancy import build_occupancy, cloud_hull, read_boundary
from companion.mapping.pipeline import (
    MapResult,
    MapSettings,
    RowPointCounts,
    StageClock,
    write_map,
)
from companion.mapping.progress import Progress
from companion.mapping.rows import ParcelFrame, Row, RowDetection, RowSettings, detect_rows
from companion.mapping.stitch import RowPiece, StitchedRows, stitch_rows
from companion.mapping.tiles import (
    GridWindow,
    Rect,
    TileKey,
    TilePart,
    TileSettings,
    core_rect,
    extended_rect,
    grid_windows,
    load_tile,
    shifted,
    split_points,
    write_parts,
)

Float32Array = NDArray[np.float32]
WORK_DIR = ".tiles"
PREVIEW_POINTS = 300_000


# --------------------------------------------------------------------------------------------
# Task results (small: what crosses from a worker to the driver)


@dataclass(frozen=True)
class _Timed:
    cpu_s: float
    wall_s: float


def _clock() -> tuple[float, float]:
    return time.thread_time(), time.perf_counter()


def _timed(start: tuple[float, float]) -> _Timed:
    return _Timed(time.thread_time() - start[0], time.perf_counter() - start[1])


@dataclass(frozen=True, eq=False)
class SplitOut:
    parts: dict[TileKey, list[TilePart]]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    count: int
    time: _Timed


@dataclass(frozen=True, eq=False)
class TileDemOut:
    key: TileKey
    filled: Float32Array | None  # the core cells; None: no ground in this tile
    covered: NDArray[np.bool_]
    ground_points: int
    time: _Timed


@dataclass(frozen=True, eq=False)
class TileRowsOut:
    key: TileKey
    pieces: list[RowPiece]
    counts: dict[str, int]  # of the core points: below, in and above the canopy band
    canopy_file: str | None
    canopy_core: int
    preview: Float32Array
    points: int
    core_points: int
    time: _Timed


@dataclass(frozen=True)
class _RowSpec:
    """What the row-points task needs of a row: its axis in its parcel frame."""

    row: int
    angle_rad: float
    u: NDArray[np.float64]
    v: NDArray[np.float64]
    corridor_m: float


# --------------------------------------------------------------------------------------------
# Tasks (module-level: the workers import them)


def split_task(plan: CloudPieces, index: int, work: str, tile_m: float, overlap_m: float,
               chunk_points: int) -> SplitOut:
    """Read piece `index` of the file chunk by chunk; spill each chunk's tile point sets."""
    start = _clock()
    parts: dict[TileKey, list[TilePart]] = {}
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    count = 0
    for k, chunk in enumerate(read_piece(plan, index, chunk_points)):
        lo = np.minimum(lo, chunk.min(axis=0))
        hi = np.maximum(hi, chunk.max(axis=0))
        count += len(chunk)
        written = write_parts(Path(work), f"p{index:06d}_{k:04d}",
                              split_points(chunk, tile_m, overlap_m))
        for key, part in written.items():
            parts.setdefault(key, []).append(part)
        del chunk
    return SplitOut(parts, lo, hi, count, _timed(start))


def _array_chunks(xyz: Float32Array, size: int) -> Callable[[], Iterator[Float32Array]]:
    def chunks() -> Iterator[Float32Array]:
        for a in range(0, len(xyz), size):
            yield xyz[a:a + size]
    return chunks


def tile_dem_task(key: TileKey, parts: list[TilePart], tile_m: float,
                  origin: tuple[float, float, float], grid: Grid, window: GridWindow,
                  settings: DemSettings, chunk_points: int) -> TileDemOut:
    """The DEM of one tile's extended region; its core cells."""
    start = _clock()
    xyz, _ = load_tile(parts, key, tile_m, origin)
    tile_grid = window.grid(grid)
    core = window.core_in_window
    try:
        dem, ground, covered = build_dem_cells(_array_chunks(xyz, chunk_points), tile_grid,
                                               origin, None, settings, len(xyz))
    except EmptyCloudError:  # no ground here (or no point inside the grid)
        idx, inside = tile_grid.flat_index(xyz[:, 0], xyz[:, 1])
        any_point = np.bincount(idx[inside], minlength=tile_grid.nx * tile_grid.ny) > 0
        return TileDemOut(key, None, any_point.reshape(tile_grid.shape)[core].copy(), 0,
                          _timed(start))
    return TileDemOut(key, dem.filled[core].copy(), covered[core].copy(),
                      int(ground[core].sum()), _timed(start))


def tile_rows_task(key: TileKey, parts: list[TilePart], tile_m: float,
                   origin: tuple[float, float, float], dem: Dem, canopy_settings: CanopySettings,
                   row_settings: RowSettings, canopy_path: str, preview_step: int,
                   chunk_points: int) -> TileRowsOut:
    """The canopy of one tile's extended region and its rows (pieces); its core canopy
    points spilled to `canopy_path`."""
    start = _clock()
    xyz, core = load_tile(parts, key, tile_m, origin)
    n_core = int(core.sum())
    core_pts = xyz[:n_core] if core[:n_core].all() else xyz[core]
    inner = extract_canopy(_array_chunks(core_pts, chunk_points), dem, canopy_settings)
    outer = extract_canopy(_array_chunks(xyz[~core], chunk_points), dem, canopy_settings)
    preview = core_pts[::preview_step].copy()
    n_points = len(xyz)
    del xyz, core, core_pts
    canopy_file: str | None = None
    if inner.n_points:
        np.save(canopy_path, inner.xyz, allow_pickle=False)
        canopy_file = canopy_path
    both = CanopyPoints(np.concatenate([inner.xyz, outer.xyz]),
                        np.concatenate([inner.height_m, outer.height_m]), {})
    pieces: list[RowPiece] = []
    try:
        detection = detect_rows(both, row_settings)
    except NoRowsError:
        detection = RowDetection(())
    for parcel in detection.parcels:
        for row in parcel.rows:
            pieces.append(RowPiece(key, parcel.frame.angle_rad, row.axis.copy(),
                                   parcel.spacing_m))
    return TileRowsOut(key, pieces, dict(inner.counts), canopy_file, inner.n_points, preview,
                       n_points, n_core, _timed(start))


def row_points_task(key: TileKey, canopy_file: str, rows: list[_RowSpec], work: str
                    ) -> tuple[dict[int, tuple[str, int]], _Timed]:
    """Per row crossing this tile, its canopy points in this tile's core, spilled."""
    start = _clock()
    xyz = np.load(canopy_file, allow_pickle=False)
    out: dict[int, tuple[str, int]] = {}
    for spec in rows:
        frame = ParcelFrame(spec.angle_rad)
        u, v = frame.uv(xyz[:, 0], xyz[:, 1])
        sel = ((u >= spec.u[0] - 0.5) & (u <= spec.u[-1] + 0.5)
               & (np.abs(v - np.interp(u, spec.u, spec.v)) <= spec.corridor_m))
        n = int(sel.sum())
        if not n:
            continue
        folder = Path(work) / "rows" / f"{spec.row:05d}"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{key[0]}_{key[1]}.npy"
        np.save(path, xyz[sel], allow_pickle=False)
        out[spec.row] = (os.fspath(path), n)
    return out, _timed(start)


def mesh_task(batch: list[tuple[Row, list[str], Dem]], settings: MeshSettings
              ) -> tuple[list[tuple[RowMesh, int, int]], _Timed]:
    """Each row's light mesh from its spilled points; with its point count and how many
    of them the mesh contains."""
    start = _clock()
    out: list[tuple[RowMesh, int, int]] = []
    for row, files, dem in batch:
        arrays = [np.load(f, allow_pickle=False) for f in files]
        pts = np.concatenate(arrays) if arrays else np.empty((0, 3), np.float32)
        canopy = CanopyPoints(pts, np.zeros(len(pts), np.float32), {})
        mesh = build_row_mesh(replace(row, point_indices=np.arange(len(pts))), canopy, dem,
                              settings)
        inside = int(mesh.contains(pts).sum()) if len(pts) else 0
        out.append((mesh, len(pts), inside))
    return out, _timed(start)


# --------------------------------------------------------------------------------------------
# The driver


def _crop(dem: Dem, ix0: int, ix1: int, iy0: int, iy1: int) -> Dem:
    g = dem.grid
    ix0, ix1 = max(ix0, 0), min(ix1, g.nx)
    iy0, iy1 = max(iy0, 0), min(iy1, g.ny)
    if ix1 - ix0 < 2:
        ix0, ix1 = max(min(ix0, g.nx - 2), 0), min(max(ix1, ix0 + 2), g.nx)
    if iy1 - iy0 < 2:
        iy0, iy1 = max(min(iy0, g.ny - 2), 0), min(max(iy1, iy0 + 2), g.ny)
    grid = Grid(g.x0 + ix0 * g.cell_m, g.y0 + iy0 * g.cell_m, g.cell_m, ix1 - ix0, iy1 - iy0)
    return Dem(grid, dem.heights[iy0:iy1, ix0:ix1].copy(), dem.filled[iy0:iy1, ix0:ix1].copy(),
               dem.origin, dem.crs, 0)


def _crop_box(dem: Dem, xmin: float, ymin: float, xmax: float, ymax: float) -> Dem:
    g = dem.grid
    return _crop(dem, math.floor((xmin - g.x0) / g.cell_m) - 1,
                 math.ceil((xmax - g.x0) / g.cell_m) + 2,
                 math.floor((ymin - g.y0) / g.cell_m) - 1,
                 math.ceil((ymax - g.y0) / g.cell_m) + 2)


class _Stages:
    """Runs one stage's tasks with a progress bar; keeps the tasks' CPU and wall times and
    each worker's peak RSS in the stage (the high-water mark is reset after each stage)."""

    def __init__(self, client: Any, clock: StageClock, progress: bool) -> None:
        self.client = client
        self.clock = clock
        self.progress = progress
        self.cpu_s: dict[str, float] = {}
        self.wall_max_s: dict[str, float] = {}
        self.tasks: dict[str, int] = {}
        #: per stage, per worker address: its peak RSS (MB) during the stage
        self.peak_rss_mb: dict[str, dict[str, float]] = {}

    def run(self, name: str, futures: list[Any], timing: Callable[[Any], _Timed]
            ) -> list[Any]:
        from distributed import as_completed

        results: dict[Any, Any] = {}
        with Progress(len(futures), name, enabled=self.progress) as bar:
            for future in as_completed(futures, loop=self.client.loop):
                results[future.key] = future.result()
                bar.advance(1)
        out = [results[f.key] for f in futures]
        times = [timing(r) for r in out]
        self.cpu_s[name] = round(sum(t.cpu_s for t in times), 3)
        self.wall_max_s[name] = round(max((t.wall_s for t in times), default=0.0), 3)
        self.tasks[name] = len(futures)
        self.peak_rss_mb[name] = {a: round(float(v), 1)
                                  for a, v in self.client.run(peak_rss_mb).items()}
        self.client.run(reset_peak_rss)
        return out

    def worker_peaks_mb(self) -> dict[str, float]:
        """Each worker's peak RSS over all stages, MB."""
        out: dict[str, float] = {}
        for peaks in self.peak_rss_mb.values():
            for address, mb in peaks.items():
                out[address] = max(out.get(address, 0.0), mb)
        return out


def build_estate(
    path: str | Path,
    out_dir: str | Path,
    settings: MapSettings | None = None,
    tiles: TileSettings | None = None,
    cluster: ClusterSettings | None = None,
    crs: str | None = None,
    boundary: str | Path | None = None,
    progress: bool = False,
    keep_work: bool = False,
) -> tuple[MapResult, dict[str, Any]]:
    """Build the map of the cloud file `path` tile by tile on Dask and write it into
    `out_dir` (the files of `pipeline.write_map`); returns the result and the report."""
    s = settings if settings is not None else MapSettings()
    t = tiles if tiles is not None else TileSettings(tile_m=100.0)
    c = cluster if cluster is not None else ClusterSettings()
    if t.overlap_m <= s.rows.max_spacing_m:
        raise ValueError(f"the tiles' overlap ({t.overlap_m:g} m) must be wider than a row "
                         f"spacing (up to {s.rows.max_spacing_m:g} m)")
    name = str(path)
    plan = plan_pieces(path, crs, t.piece_points)  # the header only, before any cluster
    file_bytes = os.path.getsize(path) if os.path.exists(path) else None
    clock = StageClock()
    out = Path(out_dir)
    work = out / WORK_DIR
    made = False
    try:
        with dask_client(c) as client:  # nothing is written before the cluster answers
            out.mkdir(parents=True, exist_ok=True)
            if work.exists():
                shutil.rmtree(work)
            work.mkdir()
            made = True
            result = _build(client, plan, name, work, s, t, c, boundary, progress, clock,
                            file_bytes)
    finally:
        # after the cluster is closed: a local cluster's workers are stopped by then, so
        # none of its tasks (after an error or a signal) writes a tile after the removal
        if made and not keep_work:
            shutil.rmtree(work, ignore_errors=True)
    report = write_map(result, out, progress)
    return result, report


def _build(client: Any, plan: CloudPieces, name: str, work: Path, s: MapSettings,
           t: TileSettings, c: ClusterSettings, boundary: str | Path | None, progress: bool,
           clock: StageClock, file_bytes: int | None) -> MapResult:
    started = client.run(reset_peak_rss)
    stages = _Stages(client, clock, progress)
    tile_m, overlap = t.tile_m, t.overlap_m

    # 1. split
    with clock.stage("split"):
        futures = [client.submit(split_task, plan, k, str(work), tile_m, overlap,
                                 s.chunk_points, pure=False)
                   for k in range(len(plan.pieces))]
        splits: list[SplitOut] = stages.run("split", futures, lambda r: r.time)
    count = sum(r.count for r in splits)
    if count == 0:
        raise EmptyCloudError(name, "the cloud has no points")
    lo = np.min([r.lo for r in splits if r.count], axis=0)
    hi = np.max([r.hi for r in splits if r.count], axis=0)
    if plan.geographic is None:
        check_not_degrees(name, lo, hi)
    parts: dict[TileKey, list[TilePart]] = {}
    for r in splits:
        for key, ps in r.parts.items():
            parts.setdefault(key, []).extend(ps)
    keys = sorted(parts)
    origin = (math.floor(lo[0] / 100.0) * 100.0, math.floor(lo[1] / 100.0) * 100.0, 0.0)
    grid = Grid.covering(lo[0] - origin[0], lo[1] - origin[1], hi[0] - origin[0],
                         hi[1] - origin[1], s.dem.cell_m)
    windows = grid_windows(grid, origin, keys, tile_m, overlap)

    # 2. tile DEMs -> the estate's DEM
    with clock.stage("tile_dems"):
        futures = [client.submit(tile_dem_task, key, parts[key], tile_m, origin, grid,
                                 windows[key], s.dem, s.chunk_points, pure=False)
                   for key in keys]
        dems: list[TileDemOut] = stages.run("tile_dems", futures, lambda r: r.time)
        dem = _merge_dems(dems, windows, grid, origin, plan.working, name)

    # 3. tile rows
    core_total = sum(p.n_core for ps in parts.values() for p in ps)
    preview_step = max(core_total // PREVIEW_POINTS, 1)
    (work / "canopy").mkdir(exist_ok=True)
    with clock.stage("tile_rows"):
        futures = []
        for key in keys:
            w = windows[key]
            tile_dem = _crop(dem, w.ix0, w.ix1, w.iy0, w.iy1)
            futures.append(client.submit(
                tile_rows_task, key, parts[key], tile_m, origin, tile_dem, s.canopy, s.rows,
                str(work / "canopy" / f"{key[0]}_{key[1]}.npy"), preview_step,
                s.chunk_points, pure=False))
        tile_rows: list[TileRowsOut] = stages.run("tile_rows", futures, lambda r: r.time)

    # 4. stitch
    with clock.stage("stitch"):
        cores = {k: shifted(core_rect(k, tile_m), origin[0], origin[1]) for k in keys}
        extents = {k: shifted(extended_rect(k, tile_m, overlap), origin[0], origin[1])
                   for k in keys}
        stitched = stitch_rows([p for r in tile_rows for p in r.pieces], cores, extents)
    canopy_core = sum(r.canopy_core for r in tile_rows)
    if not stitched.parcels:
        raise NoRowsError(name, f"no vine rows found among {canopy_core} canopy points "
                                f"(rows must be >= {s.rows.min_row_length_m:g} m long and "
                                f"{s.rows.min_spacing_m:g}-{s.rows.max_spacing_m:g} m apart)")
    detection = RowDetection(stitched.parcels)

    # 5. row points
    with clock.stage("row_points"):
        files = _row_points(client, stages, tile_rows, cores, detection, s, work)

    # 6. meshes
    with clock.stage("meshes"):
        meshes, row_points = _meshes(client, stages, detection, files, dem, s, t)

    # 7. occupancy, corridors: per parcel, as in the single build
    with clock.stage("occupancy"):
        if boundary is not None:
            outline = read_boundary(boundary, plan.working, origin)
            boundary_source = str(boundary)
            if not outline.intersects(cloud_hull(dem, s.occupancy.hull_closing_m)):
                raise BoundaryError(str(boundary), "the boundary does not overlap the cloud")
        else:
            outline = cloud_hull(dem, s.occupancy.hull_closing_m)
            boundary_source = "concave hull of the cloud"
        occupancy = build_occupancy(detection.parcels, meshes, outline, boundary_source,
                                    s.occupancy)
    with clock.stage("corridors"):
        corridors = build_corridors(detection.parcels, meshes)

    peaks = stages.worker_peaks_mb()
    counts = {"below_band": 0, "canopy_band": 0, "above_band": 0}
    for tr in tile_rows:
        for k in counts:
            counts[k] += tr.counts.get(k, 0)
    canopy = CanopyPoints(np.empty((0, 3), np.float32), np.empty(0, np.float32), counts)
    preview = np.concatenate([r.preview for r in tile_rows]) if tile_rows else None
    extra = _extra_report(t, c, client, keys, parts, tile_rows, stitched, stages, started,
                          peaks, grid, origin)
    return MapResult(name, plan.working, plan.crs_note, origin, count, dem, canopy, detection,
                     meshes, occupancy, corridors, clock, s, file_bytes,
                     preview if preview is not None else np.empty((0, 3), np.float32),
                     row_points, extra)


def _merge_dems(dems: list[TileDemOut], windows: dict[TileKey, GridWindow], grid: Grid,
                origin: tuple[float, float, float], crs: CRS | None, name: str) -> Dem:
    filled = np.full(grid.shape, np.nan, np.float32)
    have = np.zeros(grid.shape, bool)
    covered = np.zeros(grid.shape, bool)
    ground = 0
    for d in dems:
        core = windows[d.key].core
        covered[core] = d.covered
        if d.filled is None:
            continue
        filled[core] = d.filled
        have[core] = True
        ground += d.ground_points
    if not have.any():
        raise EmptyCloudError(name, "no ground found (every cell looks like an object)")
    if not have.all():  # tiles without points (or ground): the nearest cell's value
        nearest = ndimage.distance_transform_edt(~have, return_distances=False,
                                                 return_indices=True)
        filled = filled[tuple(nearest)]
    trusted = ndimage.binary_dilation(covered, iterations=1)
    heights = np.where(trusted, filled, np.nan).astype(np.float32)
    return Dem(grid, heights, filled, origin, crs, ground)


def _row_points(client: Any, stages: _Stages, tile_rows: list[TileRowsOut],
                cores: dict[TileKey, Rect], detection: RowDetection, s: MapSettings,
                work: Path) -> dict[int, list[str]]:
    specs: list[tuple[_RowSpec, tuple[float, float, float, float]]] = []
    spacing = {p.index: p.spacing_m for p in detection.parcels}
    for row in detection.rows:
        corridor = 0.75 * s.rows.corridor_fraction * spacing[row.parcel]
        pad = corridor + 0.5
        lo = row.axis.min(axis=0) - pad
        hi = row.axis.max(axis=0) + pad
        specs.append((_RowSpec(row.index, row.frame.angle_rad, row.u, row.v, corridor),
                      (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))))
    futures = []
    for r in tile_rows:
        if r.canopy_file is None:
            continue
        x0, y0, x1, y1 = cores[r.key]
        crossing = [spec for spec, (a, b, c, d) in specs
                    if a < x1 and c >= x0 and b < y1 and d >= y0]
        if crossing:
            futures.append(client.submit(row_points_task, r.key, r.canopy_file, crossing,
                                         str(work), pure=False))
    results = stages.run("row_points", futures, lambda r: r[1])
    files: dict[int, list[str]] = {}
    for found, _ in results:
        for row_id, (path, _n) in found.items():
            files.setdefault(row_id, []).append(path)
    return files


def _meshes(client: Any, stages: _Stages, detection: RowDetection,
            files: dict[int, list[str]], dem: Dem, s: MapSettings, t: TileSettings
            ) -> tuple[list[RowMesh], RowPointCounts]:
    rows = list(detection.rows)
    futures = []
    for a in range(0, len(rows), t.rows_per_task):
        batch = []
        for row in rows[a:a + t.rows_per_task]:
            lo = row.axis.min(axis=0) - 3.0
            hi = row.axis.max(axis=0) + 3.0
            batch.append((row, sorted(files.get(row.index, [])),
                          _crop_box(dem, float(lo[0]), float(lo[1]), float(hi[0]),
                                    float(hi[1]))))
        futures.append(client.submit(mesh_task, batch, s.mesh, pure=False))
    results = stages.run("meshes", futures, lambda r: r[1])
    meshes: list[RowMesh] = []
    points: dict[int, int] = {}
    inside: dict[int, int] = {}
    for built, _ in results:
        for mesh, n, hits in built:
            meshes.append(mesh)
            points[mesh.row] = n
            inside[mesh.row] = hits
    return meshes, RowPointCounts(points, inside)


def _extra_report(t: TileSettings, c: ClusterSettings, client: Any, keys: list[TileKey],
                  parts: dict[TileKey, list[TilePart]], tile_rows: list[TileRowsOut],
                  stitched: StitchedRows, stages: _Stages, started: dict[str, Any],
                  peaks: dict[str, float], grid: Grid, origin: tuple[float, float, float]
                  ) -> dict[str, Any]:
    points = [sum(p.n for p in parts[k]) for k in keys]
    core_points = [sum(p.n_core for p in parts[k]) for k in keys]
    # tiles of the estate's extent that have no point at all
    i0 = math.floor((origin[0] + grid.x0) / t.tile_m)
    i1 = math.floor((origin[0] + grid.x0 + grid.nx * grid.cell_m) / t.tile_m)
    j0 = math.floor((origin[1] + grid.y0) / t.tile_m)
    j1 = math.floor((origin[1] + grid.y0 + grid.ny * grid.cell_m) / t.tile_m)
    in_extent = {(i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)}
    spans = [len(v) for v in stitched.tiles_of_row.values()]
    info = client.scheduler_info()
    workers: dict[str, Any] = {}
    for address in sorted(peaks):
        w = info.get("workers", {}).get(address, {})
        begin = started.get(address, {})
        workers[address] = {"name": str(w.get("name", address)), "pid": begin.get("pid"),
                            "rss_at_start_mb": begin.get("rss_mb"),
                            "peak_rss_mb": round(float(peaks[address]), 1),
                            "peak_since_start": bool(begin.get("peak_reset"))}
    return {
        "tiles": {
            "tile_m": t.tile_m, "overlap_m": t.overlap_m,
            "with_points": len(keys),
            "with_core_points": sum(1 for n in core_points if n),
            "without_points": len(in_extent - set(keys)),
            "points_max": max(points), "points_mean": round(float(np.mean(points)), 1),
            "points_stored": int(sum(points)),
            "row_pieces": stitched.pieces,
            "rows_over_several_tiles": sum(1 for n in spans if n > 1),
            "most_tiles_per_row": max(spans, default=0),
            "tiles_of_row": {str(r): [list(k) for k in ks]
                             for r, ks in sorted(stitched.tiles_of_row.items())},
        },
        "workers": {
            "scheduler": c.scheduler or "local",
            "processes": c.processes if c.scheduler is None else True,
            "count": len(peaks),
            "per_worker": workers,
            "peak_rss_mb_max": round(max(peaks.values()), 1) if peaks else None,
            "peak_rss_mb_by_stage": {name: round(max(p.values()), 1) if p else None
                                     for name, p in stages.peak_rss_mb.items()},
        },
        "task_cpu_s": stages.cpu_s,
        "task_wall_max_s": stages.wall_max_s,
        "tasks": stages.tasks,
    }
