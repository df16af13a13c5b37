"""The map builder: point cloud -> DEM -> canopy -> rows -> light meshes -> occupancy map ->
corridors, each stage timed (wall time, and the process's peak resident memory after it).

`build_map` runs the stages on a cloud in memory (or, `stream=True` through `map_file`, on
chunks re-read from the file for every pass, for clouds larger than memory: then only the
canopy points are kept); `write_map` writes the products into a directory (see
`companion.mapping.products` for the GeoJSON contracts, `occupancy` for the grid, `dem` for
the GeoTIFF, `meshes` for the PLY/OBJ meshes):

    rows.geojson  obstacles.geojson  corridors.geojson  dem.tif
    occupancy.npy  occupancy.json  occupancy.png  meshes/row_NN.ply  report.json
    rows_top.png  meshes_3d.png

(NN is the row's ``id``, its index across the whole map; ``row`` in rows.geojson is its index
across its parcel.)

Size reduction (the paper's 98.6 %): `reduction_percent` = 1 - (bytes of the meshes as
written) / (bytes of the cloud's x, y, z as float32, 12 per point: the cloud's payload
whatever its file format); `file_reduction_percent` compares with the input file's size.
"""

from __future__ import annotations

import json
import math
import os
import resource
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS

from companion.mapping.canopy import CanopyPoints, CanopySettings, extract_canopy
from companion.mapping.cloud_io import (
    DEFAULT_CHUNK_POINTS,
    PointCloud,
    check_not_degrees,
    iter_cloud_chunks,
    read_cloud,
)
from companion.mapping.corridors import Corridor, build_corridors
from companion.mapping.dem import Dem, DemSettings, Grid, build_dem
from companion.mapping.errors import BoundaryError, EmptyCloudError
from companion.mapping.geo import crs_label, to_lonlat
from companion.mapping.meshes import (
    MeshSettings,
    RowMesh,
    build_meshes,
    write_mesh_obj,
    write_mesh_ply,
)
from companion.mapping.occupancy import (
    OccupancyMap,
    OccupancySettings,
    build_occupancy,
    cloud_hull,
    read_boundary,
)
from companion.mapping.products import (
    GeoJsonWriter,
    corridors_geojson,
    obstacles_geojson,
    rows_geojson,
)
from companion.mapping.rows import RowDetection, RowSettings, detect_rows

Chunks = Callable[[], Iterator[NDArray[np.floating]]]


@dataclass(frozen=True)
class MapSettings:
    """All stages' settings; `mesh_format` is "ply" or "obj"."""

    dem: DemSettings = field(default_factory=DemSettings)
    canopy: CanopySettings = field(default_factory=CanopySettings)
    rows: RowSettings = field(default_factory=RowSettings)
    mesh: MeshSettings = field(default_factory=MeshSettings)
    occupancy: OccupancySettings = field(default_factory=OccupancySettings)
    mesh_format: str = "ply"
    pictures: bool = True
    chunk_points: int = DEFAULT_CHUNK_POINTS

    def __post_init__(self) -> None:
        if self.mesh_format not in ("ply", "obj"):
            raise ValueError(f"MapSettings.mesh_format must be 'ply' or 'obj', "
                             f"got {self.mesh_format!r}")
        if self.chunk_points < 1:
            raise ValueError("MapSettings.chunk_points must be >= 1")


class StageClock:
    """Wall time per stage and the process's peak RSS (MB) after it."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.peak_rss_mb: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start
            self.peak_rss_mb[name] = peak_rss_mb()


def peak_rss_mb() -> float:
    """The process's peak resident set size so far, MB (Linux reports KiB, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


@dataclass(frozen=True, eq=False)
class MapResult:
    """A built map, origin-relative, with what the report needs."""

    source: str
    crs: CRS | None
    crs_note: str
    origin: tuple[float, float, float]
    points_in: int
    dem: Dem
    canopy: CanopyPoints
    detection: RowDetection
    meshes: list[RowMesh]
    occupancy: OccupancyMap
    corridors: list[Corridor]
    clock: StageClock
    settings: MapSettings
    input_file_bytes: int | None = None
    #: a subsample of the cloud for the top-view picture
    preview_xyz: NDArray[np.float32] = field(default_factory=lambda: np.empty((0, 3),
                                                                                np.float32))
    #: the tiled build keeps no canopy in memory: it counts each row's points and those
    #: inside its mesh as it meshes them (None: count from `canopy`)
    row_points: RowPointCounts | None = None
    #: more report entries (the tiled build's tiles, workers and task times)
    extra_report: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class RowPointCounts:
    """Per row id, its canopy points and how many of them its mesh contains."""

    points: dict[int, int]
    inside: dict[int, int]


def build_map(
    cloud: PointCloud,
    settings: MapSettings | None = None,
    boundary: str | Path | None = None,
    progress: bool = False,
    clock: StageClock | None = None,
) -> MapResult:
    """Run every stage on an in-memory cloud (module docstring)."""
    s = settings if settings is not None else MapSettings()
    if cloud.n_points == 0:
        raise EmptyCloudError(cloud.source, "the cloud has no points")
    xmin, ymin, _, xmax, ymax, _ = cloud.bounds()
    grid = Grid.covering(xmin, ymin, xmax, ymax, s.dem.cell_m)
    step = max(cloud.n_points // 300_000, 1)
    return _run(lambda: cloud.chunks(s.chunk_points), grid, cloud.n_points, cloud.source,
                cloud.crs, cloud.crs_note, cloud.origin, s, boundary, progress,
                clock or StageClock(), None, cloud.xyz[::step])


def _run(
    chunks: Chunks, grid: Grid, n_points: int, source: str, crs: CRS | None, crs_note: str,
    origin: tuple[float, float, float], s: MapSettings, boundary: str | Path | None,
    progress: bool, clock: StageClock, file_bytes: int | None,
    preview: NDArray[np.float32] | None,
) -> MapResult:
    with clock.stage("dem"):
        dem = build_dem(chunks, grid, origin, crs, s.dem, n_points, progress, source)
    with clock.stage("canopy"):
        canopy = extract_canopy(chunks, dem, s.canopy, n_points, progress)
    with clock.stage("rows"):
        detection = detect_rows(canopy, s.rows, progress, source)
    with clock.stage("meshes"):
        meshes = build_meshes(detection.rows, canopy, dem, s.mesh, progress)
    with clock.stage("occupancy"):
        if boundary is not None:
            outline = read_boundary(boundary, crs, origin)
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
    if preview is None or not len(preview):
        step = max(canopy.n_points // 300_000, 1)
        preview = canopy.xyz[::step]
    return MapResult(source, crs, crs_note, origin, n_points, dem, canopy, detection, meshes,
                     occupancy, corridors, clock, s, file_bytes, preview)


def map_file(
    path: str | Path,
    settings: MapSettings | None = None,
    crs: str | None = None,
    boundary: str | Path | None = None,
    progress: bool = False,
    stream: bool = False,
) -> MapResult:
    """Read a cloud file (in chunks) and build its map; `stream` re-reads the file for each
    pass instead of keeping the cloud (module docstring)."""
    s = settings if settings is not None else MapSettings()
    clock = StageClock()
    file_bytes = os.path.getsize(path) if os.path.exists(path) else None
    if not stream:
        with clock.stage("read"):
            cloud = read_cloud(path, crs, s.chunk_points, progress)
        result = build_map(cloud, s, boundary, progress, clock)
        return _with_file_bytes(result, file_bytes)
    name = str(path)
    with clock.stage("read"):  # one pass for the extent and the origin
        working, first_pass = iter_cloud_chunks(path, crs, s.chunk_points)
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        count = 0
        for chunk in first_pass:
            if len(chunk):
                lo = np.minimum(lo, chunk.min(axis=0))
                hi = np.maximum(hi, chunk.max(axis=0))
                count += len(chunk)
        if count == 0:
            raise EmptyCloudError(name, "the cloud has no points")
        check_not_degrees(name, lo, hi)
    origin = (math.floor(lo[0] / 100.0) * 100.0, math.floor(lo[1] / 100.0) * 100.0, 0.0)
    shift = np.asarray(origin)

    def chunks() -> Iterator[NDArray[np.floating]]:
        for chunk in iter_cloud_chunks(path, crs, s.chunk_points)[1]:
            yield (chunk - shift).astype(np.float32)

    grid = Grid.covering(lo[0] - origin[0], lo[1] - origin[1], hi[0] - origin[0],
                         hi[1] - origin[1], s.dem.cell_m)
    note = "argument" if crs is not None else ("file" if working is not None else "none")
    return _run(chunks, grid, count, name, working, note, origin, s, boundary, progress,
                clock, file_bytes, None)


def _with_file_bytes(result: MapResult, file_bytes: int | None) -> MapResult:
    from dataclasses import replace

    return replace(result, input_file_bytes=file_bytes)


# --------------------------------------------------------------------------------------------
# Writing


def write_map(result: MapResult, out_dir: str | Path, progress: bool = False) -> dict[str, Any]:
    """Write every product into `out_dir` (created) and return the report (also written as
    report.json)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clock = result.clock
    crs = result.crs
    writer = GeoJsonWriter(crs, result.origin)
    with clock.stage("write"):
        result.dem.write_geotiff(out / "dem.tif")
        _write_json(out / "rows.geojson",
                    rows_geojson(writer, result.detection.parcels, result.dem,
                                 result.occupancy))
        _write_json(out / "obstacles.geojson", obstacles_geojson(writer, result.occupancy))
        _write_json(out / "corridors.geojson", corridors_geojson(writer, result.corridors))
        result.occupancy.write(out, result.origin, crs)
        mesh_dir = out / "meshes"
        mesh_dir.mkdir(exist_ok=True)
        for old in list(mesh_dir.glob("row_*.ply")) + list(mesh_dir.glob("row_*.obj")):
            old.unlink()
        mesh_bytes = 0
        crs_text = crs_label(crs)
        write = write_mesh_ply if result.settings.mesh_format == "ply" else write_mesh_obj
        for mesh in result.meshes:
            name = f"row_{mesh.row:02d}.{result.settings.mesh_format}"
            mesh_bytes += write(mesh_dir / name, mesh, result.origin, crs_text)
    if result.settings.pictures:
        with clock.stage("pictures"):
            from companion.mapping import pictures

            title = f"{Path(result.source).name}: {len(result.detection.rows)} rows"
            pictures.rows_top_view(out / "rows_top.png", result.preview_xyz,
                                   result.detection.rows, result.occupancy, result.corridors,
                                   title)
            pictures.meshes_3d_view(out / "meshes_3d.png", result.meshes, result.dem, title)
            pictures.occupancy_view(out / "occupancy.png", result.occupancy)
    report = make_report(result, mesh_bytes)
    _write_json(out / "report.json", report, indent=1)
    return report


def _write_json(path: Path, data: dict[str, Any], indent: int | None = None) -> None:
    path.write_text(json.dumps(data, indent=indent, allow_nan=False) + "\n")


def _mesh_containment(result: MapResult) -> float:
    """Fraction of the rows' own canopy points inside their meshes."""
    if result.row_points is not None:
        ids = {m.row for m in result.meshes}
        total = sum(n for r, n in result.row_points.points.items() if r in ids)
        hits = sum(n for r, n in result.row_points.inside.items() if r in ids)
        return hits / total if total else float("nan")
    inside = 0
    total = 0
    by_row = {m.row: m for m in result.meshes}
    for row in result.detection.rows:
        mesh = by_row.get(row.index)
        if mesh is None:
            continue
        pts = result.canopy.xyz[row.point_indices]
        inside += int(mesh.contains(pts).sum())
        total += len(pts)
    return inside / total if total else float("nan")


def make_report(result: MapResult, mesh_bytes: int) -> dict[str, Any]:
    rows = result.detection.rows
    n_vertices = sum(m.n_vertices for m in result.meshes)
    n_faces = sum(m.n_faces for m in result.meshes)
    cloud_bytes = 12 * result.points_in
    org = np.asarray(result.origin[:2])

    def lonlat(point: NDArray[np.floating]) -> list[float]:
        p = np.asarray(point, float) + org
        lon, lat = to_lonlat(result.crs, p[:1], p[1:2])
        return [round(float(lon[0]), 8), round(float(lat[0]), 8)]

    containment = _mesh_containment(result)
    dem = result.dem
    report: dict[str, Any] = {
        "schema": "companion.mapping.report/1",
        "source": result.source,
        "crs": crs_label(result.crs),
        "crs_note": result.crs_note,
        "coordinates": ("WGS-84 lon/lat in the GeoJSON files; the CRS's metres in dem.tif, "
                        "occupancy.json and the meshes") if result.crs is not None else
                       "local metres (no CRS): every product is in the cloud's own frame",
        "origin": list(result.origin),
        "points_in": result.points_in,
        "rows_detected": len(rows),
        "parcels": [{"parcel": p.index, "rows": len(p.rows),
                     "azimuth_deg": round(p.frame.azimuth_deg, 3),
                     "spacing_m": round(p.spacing_m, 4)} for p in result.detection.parcels],
        "mean_row_length_m": round(float(np.mean([r.length_m for r in rows])), 3),
        "rows": [{"id": r.index, "parcel": r.parcel, "length_m": round(r.length_m, 3),
                  "spacing_m": None if r.spacing_m is None else round(r.spacing_m, 4),
                  "start": lonlat(r.start), "end": lonlat(r.end),
                  "canopy_points": (len(r.point_indices) if result.row_points is None
                                    else result.row_points.points.get(r.index, 0))}
                 for r in rows],
        "mesh_vertices": n_vertices,
        "mesh_faces": n_faces,
        "mesh_components": sum(len(m.components) for m in result.meshes),
        "mesh_volume_m3": round(sum(m.volume_m3 for m in result.meshes), 3),
        "mesh_containment": round(containment, 5) if math.isfinite(containment) else None,
        "mesh_bytes": mesh_bytes,
        "cloud_xyz_bytes": cloud_bytes,
        "reduction_percent": round(100.0 * (1.0 - mesh_bytes / cloud_bytes), 3),
        "input_file_bytes": result.input_file_bytes,
        "file_reduction_percent": (
            round(100.0 * (1.0 - mesh_bytes / result.input_file_bytes), 3)
            if result.input_file_bytes else None),
        "dem": {"cell_m": dem.grid.cell_m, "width": dem.grid.nx, "height": dem.grid.ny,
                "ground_points": dem.ground_points,
                "nodata_cells": int((~np.isfinite(dem.heights)).sum()),
                "height_range_m": [round(float(np.nanmin(dem.heights)) + dem.origin[2], 3),
                                   round(float(np.nanmax(dem.heights)) + dem.origin[2], 3)]},
        "canopy": result.canopy.counts,
        "occupancy": {"resolution_m": result.occupancy.resolution_m,
                      "width": int(result.occupancy.grid.shape[1]),
                      "height": int(result.occupancy.grid.shape[0]),
                      "cells": result.occupancy.value_counts(),
                      "virtual_obstacles": len(result.occupancy.virtual),
                      "headlands": len(result.occupancy.headlands),
                      "boundary": result.occupancy.boundary_source},
        "corridors": len(result.corridors),
        "timings_s": {k: round(v, 3) for k, v in result.clock.seconds.items()},
        "peak_rss_mb_after": {k: round(v, 1) for k, v in result.clock.peak_rss_mb.items()},
        "settings": _settings_json(result.settings),
    }
    report.update(result.extra_report)
    return report


def _settings_json(settings: MapSettings) -> dict[str, Any]:
    return asdict(settings)
