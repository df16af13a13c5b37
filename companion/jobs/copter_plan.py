"""The quadrotor's flight over a map folder: route, canopy, terrain and reference in the
vehicle's local frame (issue 10; paper §4.2.1).

From a folder as `companion map build` writes it (`dem.tif`, `meshes/row_NN.ply|obj`, the
occupancy grid, rows and corridors) and the vehicle's home:

* the in-row route of `companion.planning.copter` (the quadrotor's rules: lanes on the
  mid-line of the row axes, turns on the spot, >= 1 m from the axes), from home;
* the ground: the map's DEM, queried in the vehicle's local NED frame (the autopilot's, about
  home: `mission_io.geo.LocalFrame`) through one pyproj transform per call;
* the canopy: each row's mesh read back, its vertices' height above the DEM binned along the
  row's axis (stations every `station_m`, each the highest vertex within a station either
  side, so the linear interpolation between stations never under-states the canopy), the
  half width the farthest vertex from the axis — `CanopyRow`s, the rows the return leg is
  checked against;
* the reference (`companion.guidance.build_copter_reference`): take-off at home, the route
  1.5 m above the DEM (the plane's terrain ramp), 3 m/s, a climb to 3 m above the terrain and
  the straight diagonal home, **checked** against the DEM and the canopy (`CopterPlanError`
  naming where it does not clear by 1 m; the height is not raised behind the operator's
  back), landing at home. The check takes each canopy as at least as wide as the keep-out
  from the row axes (`CopterProfile.min_row_distance_m`): wherever the return passes within
  1 m of an axis it is 1 m over that row's canopy top, so it never comes below canopy top +
  1 m near a row (on a cross-slope the ground beside a row rises above the ground under it).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from numpy.typing import NDArray
from pyproj import Transformer

from companion.errors import CompanionError
from companion.guidance.clearance import CanopyRow, Ground
from companion.guidance.copter_reference import (
    CopterReference,
    CopterReferenceSettings,
    build_copter_reference,
)
from companion.guidance.errors import GuidanceError
from companion.planning.copter import CopterProfile, CopterRoute, LaneKey, plan_copter_route
from companion.planning.mapdata import VineyardMap, load_map
from mission_io.errors import MissionIoError
from mission_io.geo import GeoPoint, LocalFrame
from mission_io.terrain import GeoTiffTerrain

FloatArray = NDArray[np.float64]


class CopterPlanError(CompanionError, ValueError):
    """A map folder the quadrotor's flight cannot be planned on (one line: where, what)."""


@dataclass(frozen=True, eq=False)
class CopterPlan:
    """Everything the copter's job flies and is judged on, in the local frame `frame`."""

    map: VineyardMap
    route: CopterRoute
    frame: LocalFrame
    route_ne_m: FloatArray  # K × 2, the route's vertices (north, east), home first
    lane_legs: tuple[bool, ...]
    rows: tuple[CanopyRow, ...]  # in the map's row order (index = rows.geojson id order)
    row_ids: tuple[int, ...]
    ground: Ground
    reference: CopterReference


class MapGround:
    """The map's DEM as a `Ground` in `frame` (vectorised: one transform per call)."""

    def __init__(self, dem: GeoTiffTerrain, m: VineyardMap, frame: LocalFrame) -> None:
        if m.crs is None:
            raise CopterPlanError(f"{m.source}: a local map (no CRS) cannot be placed under "
                                  "a vehicle's geodetic home")
        self.dem = dem
        self._to_map = Transformer.from_crs(frame.crs, m.crs, always_xy=True)

    def __call__(self, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        n, e = np.broadcast_arrays(np.asarray(north_m, float), np.asarray(east_m, float))
        x, y = self._to_map.transform(e.ravel(), n.ravel())
        return np.asarray(self.dem.heights_xy(x, y), float).reshape(n.shape)


def _read_ply(path: Path) -> FloatArray:
    """The vertices of a binary little-endian PLY as `companion.mapping.meshes` writes it."""
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if end < 0:
        raise CopterPlanError(f"{path}: not a PLY file (no end_header)")
    count = None
    for line in data[:end].decode("ascii", "replace").splitlines():
        parts = line.split()
        if parts[:2] == ["element", "vertex"] and len(parts) == 3:
            count = int(parts[2])
        if parts[:2] == ["format", "ascii"]:
            raise CopterPlanError(f"{path}: an ASCII PLY; the map writes binary ones")
    if count is None:
        raise CopterPlanError(f"{path}: no 'element vertex' in the header")
    start = end + len(b"end_header\n")
    size = count * 3 * 8
    if len(data) < start + size:
        raise CopterPlanError(f"{path}: {count} vertices announced, the file is shorter")
    return np.frombuffer(data, "<f8", count * 3, start).reshape(count, 3).astype(float)


def _read_obj(path: Path) -> FloatArray:
    rows = []
    with open(path) as handle:
        for number, line in enumerate(handle, 1):
            if line.startswith("v "):
                try:
                    rows.append([float(v) for v in line.split()[1:4]])
                except ValueError:
                    raise CopterPlanError(f"{path}:{number}: a bad vertex line") from None
    return np.asarray(rows, float).reshape(-1, 3)


def _mesh_row_id(path: Path) -> int:
    stem = path.stem  # row_NN
    try:
        return int(stem.split("_", 1)[1])
    except (IndexError, ValueError):
        raise CopterPlanError(f"{path}: not a row mesh name (row_NN.ply)") from None


def canopy_rows(folder: Path, m: VineyardMap, dem: GeoTiffTerrain, frame: LocalFrame,
                station_m: float = 1.0) -> tuple[tuple[CanopyRow, ...], tuple[int, ...]]:
    """The canopy of every row of `m` that has a mesh in `folder`/meshes (module
    docstring), in `frame`; `CopterPlanError` when a row has none or a mesh is unreadable."""
    mesh_dir = folder / "meshes"
    files: dict[int, Path] = {}
    for path in sorted(mesh_dir.glob("row_*.ply")) + sorted(mesh_dir.glob("row_*.obj")):
        files.setdefault(_mesh_row_id(path), path)
    if m.crs is None:
        raise CopterPlanError(f"{m.source}: a local map (no CRS) cannot be placed under a "
                              "vehicle's geodetic home")
    to_frame = Transformer.from_crs(m.crs, frame.crs, always_xy=True)
    out: list[CanopyRow] = []
    ids: list[int] = []
    for row in m.rows:
        found = files.get(row.id)
        if found is None:
            raise CopterPlanError(f"{mesh_dir}: no mesh of row {row.id} (parcel {row.parcel}): "
                                  "the return home cannot be checked against its canopy")
        path = found
        try:
            xyz = _read_ply(path) if path.suffix == ".ply" else _read_obj(path)
        except (OSError, struct.error, ValueError) as exc:
            raise CopterPlanError(f"{path}: cannot read: {exc}") from None
        if xyz.shape[0] == 0 or not np.all(np.isfinite(xyz)):
            raise CopterPlanError(f"{path}: no finite vertices")
        try:
            agl = xyz[:, 2] - np.asarray(dem.heights_xy(xyz[:, 0], xyz[:, 1]), float)
        except MissionIoError as exc:
            raise CopterPlanError(f"{path}: a vertex off the map's DEM: {exc}") from None
        # along the axis (planning frame): stations every station_m
        axis = shapely.LineString(row.axis)
        local_x, local_y = m.from_crs(xyz[:, 0], xyz[:, 1])
        points = shapely.points(local_x, local_y)
        along = shapely.line_locate_point(axis, points)
        across = shapely.distance(axis, points)
        count = max(2, math.ceil(axis.length / station_m) + 1)
        stations = np.linspace(0.0, axis.length, count)
        spacing = stations[1] - stations[0]
        top = np.zeros(count)
        for k, s in enumerate(stations):
            near = np.abs(along - s) <= spacing
            if np.any(near):
                top[k] = float(np.max(agl[near]))
        top = np.maximum(top, 0.0)
        sx = np.array([axis.interpolate(s).x for s in stations])
        sy = np.array([axis.interpolate(s).y for s in stations])
        east, north = to_frame.transform(*m.to_crs(sx, sy))
        out.append(CanopyRow(np.column_stack([north, east]), top, float(np.max(across))))
        ids.append(row.id)
    return tuple(out), tuple(ids)


def home_beside_first_lane(folder: str | Path, profile: CopterProfile | None = None,
                           out_m: float = 3.0,
                           order: Sequence[tuple[LaneKey, str]] | None = None) -> GeoPoint:
    """Where an operator would put the quadrotor down: `out_m` beyond the mouth its route
    (or the work order `order`) enters first, in the headland, on the ground (the DEM's
    height) — for simulated flights (the SITL's --home) and benchmarks."""
    m = load_map(folder)
    route = plan_copter_route(m, profile, order=order)
    lane, side = route.passes[0], route.entry_sides[0]
    heading = lane.outward_rad(side)
    xy = lane.mouth(side) + out_m * np.array([math.cos(heading), math.sin(heading)])
    lon, lat = m.to_lonlat(xy[:1], xy[1:])
    dem = GeoTiffTerrain.open(Path(folder) / "dem.tif")
    alt = float(np.asarray(dem.heights_xy(*m.to_crs(xy[:1], xy[1:])), float)[0])
    return GeoPoint(float(lat[0]), float(lon[0]), alt)


def plan_copter_flight(folder: str | Path, home: GeoPoint,
                       profile: CopterProfile | None = None,
                       settings: CopterReferenceSettings | None = None,
                       order: Sequence[tuple[LaneKey, str]] | None = None,
                       initial_yaw_rad: float | None = None) -> CopterPlan:
    """The quadrotor's flight over the map folder `folder` from `home` (the vehicle's home,
    altitude AMSL, also the local frame's origin: the autopilot's local positions are
    relative to it); `order`: a work order's lanes and entry sides (None: every lane, the
    planner's order). `initial_yaw_rad`: the yaw the vehicle stands on at home, where the
    reference starts (the take-off, then a turn on the spot to the first leg); None: the
    first leg's heading. `CopterPlanError` / the planner's errors name what is wrong."""
    d = Path(folder)
    frame = LocalFrame.at(home)
    try:
        m = load_map(d)
        if m.crs is None:
            raise CopterPlanError(f"{d}: a local map (no CRS) cannot be placed under a "
                                  "vehicle's geodetic home")
        dem_path = d / "dem.tif"
        if not dem_path.is_file():
            raise CopterPlanError(f"{dem_path}: missing from the map folder (the heights "
                                  "the quadrotor follows)")
        dem = GeoTiffTerrain.open(dem_path)
        hx, hy = m.from_lonlat(np.array([home.lon_deg]), np.array([home.lat_deg]))
        route = plan_copter_route(m, profile, start_xy=np.array([hx[0], hy[0]]),
                                  order=order)
        rows, ids = canopy_rows(d, m, dem, frame)
        east, north = Transformer.from_crs(m.crs, frame.crs, always_xy=True).transform(
            *m.to_crs(route.points[:, 0], route.points[:, 1]))
        route_ne = np.column_stack([north, east])
        lane_legs = tuple(leg.kind == "lane" for leg in route.legs)
        ground = MapGround(dem, m, frame)
        # the return is checked over each canopy widened to the keep-out from the axes: within
        # `min_row_distance_m` of a row's axis it must pass over that row's canopy top
        keep = route.profile.min_row_distance_m
        keep_out = [CanopyRow(r.axis_ne_m, r.top_agl_m, max(r.half_width_m, keep)) for r in rows]
        reference = build_copter_reference(route_ne, ground, settings=settings,
                                           origin_alt_m=home.alt_m, rows=keep_out,
                                           lane_legs=lane_legs, raise_return=False,
                                           initial_yaw_rad=initial_yaw_rad)
    except GuidanceError as exc:
        raise CopterPlanError(f"{d}: {exc}") from None
    except MissionIoError as exc:  # the DEM: unreadable, or a query off it
        raise CopterPlanError(f"{d}: {exc}") from None
    return CopterPlan(m, route, frame, route_ne, lane_legs, rows, ids, ground, reference)


__all__ = ["CopterPlan", "CopterPlanError", "MapGround", "canopy_rows", "home_beside_first_lane",
           "plan_copter_flight"]
