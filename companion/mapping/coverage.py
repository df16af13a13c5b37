"""What a survey's photos saw: each photo's footprint on the ground, the number of photos that
saw each ground cell, and a point cloud kept only where enough of them did.

This is how the synthetic cloud stands in for structure from motion (SfM) in the demo: SfM can
only place a ground point that several photos saw (a point needs two views to be triangulated,
Hartley & Zisserman, "Multiple View Geometry", 2nd ed., 2004, §12; tools want more: Pix4D's
quality report flags areas seen by fewer than 5 images as low overlap, support.pix4d.com
article 202558679 "Quality report specifications", Overlap), so a cell seen by fewer than
`min_views` photos loses its points, and a bad survey gives a visibly worse map.

The camera (`mission_io.camera`, Mission Planner's pinhole arithmetic) is fixed to the airframe
looking straight down (the paper's RedEdge on the MH900 has no gimbal), its long side across the
track (body y), its short side along it (body x). A photo's four corner rays, in body axes
(±tan(along half-angle), ±tan(across half-angle), 1), are turned into NED by the photo's
attitude (ZYX Euler: R = Rz(yaw) Ry(pitch) Rx(roll), the aerospace convention MAVLink's ATTITUDE
uses) and followed to the ground:

    alt - t d_down = H(position + t (d_north, d_east))    solved for t by fixed-point iteration
    t_{k+1} = (alt - H(p(t_k))) / d_down

which converges while slope x tan(off-nadir angle) < 1 (Parcel F: 0.26 x 0.47). Approximations:
the footprint is the quadrilateral through the four corners' ground points (straight edges:
exact on a plane; the Parcel F hillside bends by centimetres over a footprint); a cell is seen
when its centre is inside; nothing occludes (a nadir view of slopes gentler than the rays).
A photo whose ray is more than `max_off_nadir_deg` from straight down (a steep bank), or that
leaves the DEM, is skipped and counted.

Geometry is planar in an azimuthal equidistant frame about the photos' mean position (true north
and exact distances there), and the corners are carried into the cloud's CRS with pyproj.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS

from companion.mapping.cloud_io import PointCloud
from companion.mapping.geo import WGS84, transformer
from companion.mapping.survey_photos import Photo
from mission_io.camera import Camera
from mission_io.errors import MissionIoError
from mission_io.terrain import aeqd_crs

__all__ = ["CoverageGrid", "CoverageSettings", "Footprints", "count_views", "keep_seen",
           "project_footprints"]

FloatArray = NDArray[np.float64]
#: ground heights (m AMSL) at (lat, lon) degree arrays
GroundHeights = Callable[[FloatArray, FloatArray], FloatArray]


@dataclass(frozen=True)
class CoverageSettings:
    """`min_views`: photos a cell needs for its points to be kept (default 3: the two of a
    triangulation and one to spare, module docstring); `cell_m`: the coverage raster's cell;
    `max_off_nadir_deg`: corner rays further from straight down skip the photo."""

    min_views: int = 3
    cell_m: float = 1.0
    max_off_nadir_deg: float = 70.0

    def __post_init__(self) -> None:
        if self.min_views < 1:
            raise ValueError(f"min_views must be >= 1, got {self.min_views}")
        if not (math.isfinite(self.cell_m) and self.cell_m > 0):
            raise ValueError(f"cell_m must be > 0, got {self.cell_m!r}")
        if not (0.0 < self.max_off_nadir_deg < 90.0):
            raise ValueError(f"max_off_nadir_deg must be in (0, 90), got "
                             f"{self.max_off_nadir_deg!r}")


@dataclass(frozen=True)
class Footprints:
    """The photos' ground footprints: `corners_lonlat` (n, 4, 2) degrees, in order around the
    quadrilateral (front-left, front-right, back-right, back-left), for `photos`; the photos
    skipped, by reason."""

    photos: tuple[Photo, ...]
    corners_lonlat: FloatArray
    skipped_tilt: int
    skipped_off_dem: int


def _body_to_ned(roll: float, pitch: float, yaw: float) -> FloatArray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    # R = Rz(yaw) Ry(pitch) Rx(roll) (Stevens & Lewis, "Aircraft Control and Simulation",
    # 3rd ed., eq. 1.3-20, transposed: body -> NED)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def project_footprints(photos: tuple[Photo, ...] | list[Photo], camera: Camera,
                       ground: GroundHeights, settings: CoverageSettings | None = None,
                       tolerance_m: float = 0.01, max_iterations: int = 50) -> Footprints:
    """Each photo's footprint on `ground` (module docstring)."""
    s = settings if settings is not None else CoverageSettings()
    if not photos:
        return Footprints((), np.zeros((0, 4, 2)), 0, 0)
    lat0 = float(np.mean([p.lat_deg for p in photos]))
    lon0 = float(np.mean([p.lon_deg for p in photos]))
    frame = aeqd_crs(lat0, lon0)
    to_frame = transformer(WGS84, frame)
    to_geo = transformer(frame, WGS84)
    half_along = 0.5 * camera.sensor_short_mm / camera.focal_length_mm
    half_across = 0.5 * camera.sensor_long_mm / camera.focal_length_mm
    # body FRD corner rays: front-left, front-right, back-right, back-left
    rays_body = np.array([[half_along, -half_across, 1.0], [half_along, half_across, 1.0],
                          [-half_along, half_across, 1.0], [-half_along, -half_across, 1.0]])
    rays_body /= np.linalg.norm(rays_body, axis=1, keepdims=True)
    min_down = math.cos(math.radians(s.max_off_nadir_deg))
    kept: list[Photo] = []
    corners: list[FloatArray] = []
    tilt = off_dem = 0
    for photo in photos:
        rays = rays_body @ _body_to_ned(photo.roll_rad, photo.pitch_rad, photo.yaw_rad).T
        if np.any(rays[:, 2] < min_down):
            tilt += 1
            continue
        east, north = to_frame.transform(photo.lon_deg, photo.lat_deg)
        try:
            points = _follow_rays(east, north, photo.alt_amsl_m, rays, to_geo, ground,
                                  tolerance_m, max_iterations)
        except (MissionIoError, _NoIntersection):
            off_dem += 1
            continue
        lon, lat = to_geo.transform(points[:, 0], points[:, 1])
        kept.append(photo)
        corners.append(np.column_stack([lon, lat]))
    array = np.array(corners).reshape(-1, 4, 2)
    return Footprints(tuple(kept), array, tilt, off_dem)


class _NoIntersection(Exception):
    """The fixed-point iteration did not settle (the ground too steep for the ray)."""


def _follow_rays(east: float, north: float, alt_m: float, rays: FloatArray, to_geo: Any,
                 ground: GroundHeights, tolerance_m: float, max_iterations: int) -> FloatArray:
    """(4, 2) east/north frame points where the NED `rays` from the camera meet the ground."""
    lon, lat = to_geo.transform(east, north)
    below = float(np.asarray(ground(np.array([lat]), np.array([lon])))[0])
    if alt_m <= below:
        raise _NoIntersection
    t = (alt_m - below) / rays[:, 2]
    for _ in range(max_iterations):
        pe = east + t * rays[:, 1]
        pn = north + t * rays[:, 0]
        lon_p, lat_p = to_geo.transform(pe, pn)
        heights = np.asarray(ground(np.asarray(lat_p), np.asarray(lon_p)), float)
        t_next = (alt_m - heights) / rays[:, 2]
        if np.any(t_next <= 0) or not np.all(np.isfinite(t_next)):
            raise _NoIntersection
        if np.max(np.abs(t_next - t)) < tolerance_m:
            t = t_next
            return np.column_stack([east + t * rays[:, 1], north + t * rays[:, 0]])
        t = t_next
    raise _NoIntersection


@dataclass(frozen=True, eq=False)
class CoverageGrid:
    """Photos per ground cell: `views` (ny, nx), row 0 the southernmost, cell (i, j) centred
    at (x0 + (j + 0.5) cell, y0 + (i + 0.5) cell) in `crs` (absolute coordinates)."""

    views: NDArray[np.uint16]
    x0: float
    y0: float
    cell_m: float
    crs: CRS

    def cells_of(self, x: FloatArray, y: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(row, col) of absolute points, clipped to the grid."""
        ny, nx = self.views.shape
        col = np.clip(np.floor((x - self.x0) / self.cell_m).astype(np.intp), 0, nx - 1)
        row = np.clip(np.floor((y - self.y0) / self.cell_m).astype(np.intp), 0, ny - 1)
        return row, col

    def geotransform(self) -> tuple[float, float, float, float, float, float]:
        """GDAL/affine (a, b, c, d, e, f) of the north-up raster (row 0 the north)."""
        ny = self.views.shape[0]
        return (self.cell_m, 0.0, self.x0, 0.0, -self.cell_m, self.y0 + ny * self.cell_m)


def count_views(footprints: Footprints, crs: CRS,
                bounds_xy: tuple[float, float, float, float], cell_m: float) -> CoverageGrid:
    """How many footprints hold each cell centre of a grid over `bounds_xy` (xmin, ymin, xmax,
    ymax, absolute, in `crs`, a metric CRS)."""
    xmin, ymin, xmax, ymax = bounds_xy
    x0 = math.floor(xmin / cell_m) * cell_m
    y0 = math.floor(ymin / cell_m) * cell_m
    nx = max(1, math.ceil((xmax - x0) / cell_m))
    ny = max(1, math.ceil((ymax - y0) / cell_m))
    views = np.zeros((ny, nx), np.uint16)
    if len(footprints.corners_lonlat):
        flat = footprints.corners_lonlat.reshape(-1, 2)
        x, y = transformer(WGS84, crs).transform(flat[:, 0], flat[:, 1])
        quads = np.column_stack([x, y]).reshape(-1, 4, 2)
        for quad in quads:
            _add_quad(views, quad, x0, y0, cell_m)
    return CoverageGrid(views, x0, y0, cell_m, crs)


def _add_quad(views: NDArray[np.uint16], quad: FloatArray, x0: float, y0: float,
              cell_m: float) -> None:
    """views += 1 where a cell centre is inside the convex quadrilateral `quad` (4, 2)."""
    ny, nx = views.shape
    lo = np.floor((quad.min(axis=0) - (x0, y0)) / cell_m).astype(int)
    hi = np.ceil((quad.max(axis=0) - (x0, y0)) / cell_m).astype(int)
    c0, r0 = max(lo[0], 0), max(lo[1], 0)
    c1, r1 = min(hi[0], nx), min(hi[1], ny)
    if c0 >= c1 or r0 >= r1:
        return
    cx = x0 + (np.arange(c0, c1) + 0.5) * cell_m
    cy = y0 + (np.arange(r0, r1) + 0.5) * cell_m
    px, py = np.meshgrid(cx, cy)
    inside = np.ones(px.shape, bool)
    # a point is inside a convex polygon when it is on the same side of every edge
    edges = np.roll(quad, -1, axis=0) - quad
    area2 = float(np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1)
                         * quad[:, 1]))
    sign = 1.0 if area2 >= 0 else -1.0
    for (ax, ay), (ex, ey) in zip(quad, edges, strict=True):
        inside &= sign * (ex * (py - ay) - ey * (px - ax)) >= 0.0
    views[r0:r1, c0:c1] += inside.astype(np.uint16)


def _points_xy(cloud: PointCloud) -> tuple[FloatArray, FloatArray]:
    x = cloud.xyz[:, 0].astype(np.float64) + cloud.origin[0]
    y = cloud.xyz[:, 1].astype(np.float64) + cloud.origin[1]
    return x, y


def keep_seen(cloud: PointCloud, grid: CoverageGrid, min_views: int) -> NDArray[np.bool_]:
    """Per point of `cloud` (whose CRS is the grid's): seen by at least `min_views` photos."""
    row, col = grid.cells_of(*_points_xy(cloud))
    result: NDArray[np.bool_] = grid.views[row, col] >= min_views
    return result


def occupied_cells(cloud: PointCloud, grid: CoverageGrid) -> NDArray[np.bool_]:
    """(ny, nx): the grid's cells that hold at least one point of `cloud`."""
    row, col = grid.cells_of(*_points_xy(cloud))
    occupied = np.zeros(grid.views.shape, bool)
    occupied[row, col] = True
    return occupied


def write_coverage_geotiff(grid: CoverageGrid, path: str | Path) -> Path:
    """North-up uint16 GeoTIFF of photos per cell, in the grid's CRS."""
    import rasterio

    out = Path(path)
    profile = {
        "driver": "GTiff", "height": grid.views.shape[0], "width": grid.views.shape[1],
        "count": 1, "dtype": "uint16", "compress": "deflate",
        "transform": rasterio.Affine(*grid.geotransform()),
        "crs": rasterio.crs.CRS.from_wkt(grid.crs.to_wkt()),
    }
    with rasterio.open(str(out), "w", **profile) as dst:
        dst.write(grid.views[::-1], 1)
        dst.update_tags(UNITS="photos", CONTENT="photos that saw each cell (companion map "
                                                "from-survey)")
    return out
