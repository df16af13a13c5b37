"""Ground heights for mission planning: a GeoTIFF DEM in any CRS, or the built-in Parcel F
hillside. Heights are metres above mean sea level (a DEM's values are taken as AMSL metres).

Queries are WGS-84 latitude/longitude arrays (vectorised), reprojected into the terrain's own
("native") CRS with pyproj, or native coordinates directly: `heights_xy` (vectorised) and
`height_and_gradient_xy` (one point, with the gradient in metres per native unit: the
simulator's per-step query). A GeoTIFF is bilinear between cell centres; within half a cell of
the raster's edge the edge cells' bilinear patch is extended, so a plane stays exact up to the
footprint's edge. A query outside the terrain, or where any of the four cells is nodata, raises
TerrainError. The simulator reads its terrain through these classes (`sitl.environment` wraps
them), so a mission planned here and the ground the SITL flies over are one surface.

The Parcel F hillside (the paper's validation parcel, lat 44.6150-44.6157, lon 7.9244-7.9262)
is the analytic surface, in the azimuthal equidistant frame about the parcel's centre
(x east, y north, metres):

    h = 270 + 0.07 x + 0.25 y - 0.5e-4 (x^2 + y^2)        [m AMSL]

answered within the parcel's lat/lon box grown by 300 m on every side. The simulator's built-in
terrain (`sitl.environment.parcel_f_hillside`) is this class; the map synthesiser
(`companion.mapping.synth`) writes the formula again (a test checks that the two agree).
"""

from __future__ import annotations

import math
import os
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import CRS, Geod, Transformer

from mission_io.errors import MissionFileError, TerrainError

__all__ = [
    "PARCEL_F_LAT_DEG",
    "PARCEL_F_LON_DEG",
    "GeoTiffTerrain",
    "NativeTerrain",
    "ParcelFHillside",
    "Terrain",
    "aeqd_crs",
    "open_terrain",
]

FloatArray = NDArray[np.float64]

#: Parcel F, the paper's validation scenario (Mammarella et al. 2022, §3), Barolo (Piedmont)
PARCEL_F_LAT_DEG = (44.6150, 44.6157)
PARCEL_F_LON_DEG = (7.9244, 7.9262)
PARCEL_F_MARGIN_M = 300.0

_GEOD = Geod(ellps="WGS84")


def aeqd_crs(lat_deg: float, lon_deg: float) -> CRS:
    """The azimuthal equidistant projection about (lat, lon) on WGS-84, metres (x east,
    y north): distances and bearings from the centre are exact, and within a few km the scale
    error is below 1e-7 (PX4's MapProjection uses the same projection for its local frame)."""
    if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0
            and math.isfinite(lon_deg) and -180.0 <= lon_deg <= 180.0):
        raise ValueError(f"bad projection centre {lat_deg!r}, {lon_deg!r}")
    return CRS.from_proj4(
        f"+proj=aeqd +lat_0={lat_deg!r} +lon_0={lon_deg!r} +ellps=WGS84 +units=m +no_defs")


class Terrain(ABC):
    """Ground heights (m AMSL) at WGS-84 points."""

    #: what the terrain is, for summaries ("parcel-f", a file name)
    name: str
    #: horizontal resolution in metres: the step at which a profile samples the ground
    resolution_m: float

    @abstractmethod
    def heights_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
        """Heights at the (broadcast) points; TerrainError if any point cannot be answered."""

    def height_m(self, lat_deg: float, lon_deg: float) -> float:
        return float(self.heights_m(lat_deg, lon_deg))


class NativeTerrain(Terrain):
    """A terrain answered in its own CRS `crs` within `bounds_xy` (xmin, ymin, xmax, ymax)."""

    crs: CRS
    bounds_xy: tuple[float, float, float, float]

    @abstractmethod
    def heights_xy(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Heights at (broadcast) native points; TerrainError if any cannot be answered."""

    @abstractmethod
    def height_and_gradient_xy(self, x: float, y: float) -> tuple[float, float, float]:
        """(height m, dh/dx, dh/dy) at one native point, the gradient per native unit;
        TerrainError outside or on nodata."""

    def heights_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
        lat, lon = np.broadcast_arrays(np.asarray(lat_deg, float), np.asarray(lon_deg, float))
        x, y = self._from_geo.transform(lon, lat)
        try:
            return self.heights_xy(np.asarray(x, float), np.asarray(y, float))
        except _PointError as exc:  # say where in degrees, as the caller asked
            i = exc.index
            raise TerrainError(f"lat {lat.ravel()[i]:.6f}, lon {lon.ravel()[i]:.6f} is "
                               f"{exc.what} {self._what()}") from None

    def _what(self) -> str:
        return f"the terrain {self.name}"

    @property
    def _from_geo(self) -> Transformer:
        tr: Transformer | None = getattr(self, "_geo", None)
        if tr is None:
            tr = self._geo = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        return tr


class _PointError(TerrainError):
    """A vectorised native query's first bad point (index into the flattened arrays)."""

    def __init__(self, index: int, what: str, message: str) -> None:
        self.index = index
        self.what = what
        super().__init__(message)


class ParcelFHillside(NativeTerrain):
    """The built-in Parcel F hillside (module doc)."""

    def __init__(self, margin_m: float = PARCEL_F_MARGIN_M) -> None:
        if not (math.isfinite(margin_m) and margin_m >= 0.0):
            raise ValueError(f"margin_m must be >= 0, not {margin_m!r}")
        self.name = "parcel-f"
        self.resolution_m = 5.0  # smooth: curvature 1e-4 /m, so 5 m samples are exact to 0.3 mm
        self.margin_m = float(margin_m)
        lat_c = 0.5 * (PARCEL_F_LAT_DEG[0] + PARCEL_F_LAT_DEG[1])
        lon_c = 0.5 * (PARCEL_F_LON_DEG[0] + PARCEL_F_LON_DEG[1])
        self.crs = aeqd_crs(lat_c, lon_c)
        to_frame = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        xs, ys = to_frame.transform(
            [PARCEL_F_LON_DEG[0], PARCEL_F_LON_DEG[1]], [PARCEL_F_LAT_DEG[0], PARCEL_F_LAT_DEG[1]])
        self.bounds_xy = (float(xs[0]) - margin_m, float(ys[0]) - margin_m,
                          float(xs[1]) + margin_m, float(ys[1]) + margin_m)

    @staticmethod
    def height_xy_m(x: ArrayLike, y: ArrayLike) -> FloatArray:
        """The surface at frame coordinates (module doc), without a bounds check."""
        xa = np.asarray(x, float)
        ya = np.asarray(y, float)
        out: FloatArray = 270.0 + 0.07 * xa + 0.25 * ya - 0.5e-4 * (xa * xa + ya * ya)
        return out

    def _what(self) -> str:
        return f"the parcel-f terrain (the parcel's box + {self.margin_m:g} m)"

    def heights_xy(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        xa, ya = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        xmin, ymin, xmax, ymax = self.bounds_xy
        outside = ~((xa >= xmin) & (xa <= xmax) & (ya >= ymin) & (ya <= ymax))
        if np.any(outside):
            i = int(np.flatnonzero(outside.ravel())[0])
            raise _PointError(i, "outside", f"point ({xa.ravel()[i]:.2f}, {ya.ravel()[i]:.2f}) "
                              f"is outside {self._what()}")
        return self.height_xy_m(xa, ya)

    def height_and_gradient_xy(self, x: float, y: float) -> tuple[float, float, float]:
        xmin, ymin, xmax, ymax = self.bounds_xy
        if not (xmin <= x <= xmax and ymin <= y <= ymax):
            raise TerrainError(f"point ({x:.2f}, {y:.2f}) is outside {self._what()}")
        height = 270.0 + 0.07 * x + 0.25 * y - 0.5e-4 * (x * x + y * y)
        return height, 0.07 - 1.0e-4 * x, 0.25 - 1.0e-4 * y


class GeoTiffTerrain(NativeTerrain):
    """A raster DEM (heights m AMSL), bilinear between cell centres (module doc). `transform`
    is the GDAL/affine geotransform (a, b, c, d, e, f): x = a col + b row + c,
    y = d col + e row + f; any CRS, rotated rasters too. Cells equal to `nodata` (and NaN) are
    holes."""

    def __init__(self, heights: ArrayLike, transform: Sequence[float], crs: CRS | str | int,
                 name: str = "<array>", nodata: float | None = None) -> None:
        arr = np.array(heights, dtype=np.float64)  # a private copy: nodata becomes NaN
        if arr.ndim != 2 or arr.shape[0] < 2 or arr.shape[1] < 2:
            raise TerrainError(f"{name}: a DEM needs at least 2 x 2 cells, got {arr.shape}")
        if nodata is not None:
            arr[arr == nodata] = np.nan
        self.name = name
        self.crs = CRS.from_user_input(crs)
        self.heights = arr
        a, b, c, d, e, f = (float(v) for v in tuple(transform)[:6])
        det = a * e - b * d
        if not math.isfinite(det) or det == 0.0:
            raise TerrainError(f"{name}: the raster's geotransform is singular")
        self.transform = (a, b, c, d, e, f)
        # pixel (col, row) = inverse affine of (x, y); cell centres are at col + 0.5, row + 0.5
        ia, ib = e / det, -b / det
        id_, ie = -d / det, a / det
        self._inverse = (ia, ib, -(ia * c + ib * f) - 0.5, id_, ie, -(id_ * c + ie * f) - 0.5)
        nrows, ncols = arr.shape
        self._nrows, self._ncols = nrows, ncols
        self._flat = np.ascontiguousarray(arr).reshape(-1).data  # indexing gives Python floats
        corners = [(col, row) for col in (0, ncols) for row in (0, nrows)]
        xs = [a * col + b * row + c for col, row in corners]
        ys = [d * col + e * row + f for col, row in corners]
        self.bounds_xy = (min(xs), min(ys), max(xs), max(ys))
        self.resolution_m = self._cell_size_m()

    @classmethod
    def open(cls, path: str | os.PathLike[str], band: int = 1) -> GeoTiffTerrain:
        """Band `band` of a GeoTIFF; nodata and masked cells become holes that raise on query."""
        import rasterio  # deferred: only DEM users pay for GDAL

        name = os.fspath(path)
        try:
            with rasterio.open(name) as src:
                if not 1 <= band <= src.count:
                    raise MissionFileError(name, None, f"the DEM has no band {band} (it has "
                                           f"{src.count})")
                if src.crs is None:
                    raise MissionFileError(name, None, "the DEM has no CRS")
                masked = src.read(band, masked=True)
                crs = CRS.from_wkt(src.crs.to_wkt())
                transform = tuple(src.transform)[:6]
        except rasterio.errors.RasterioIOError as exc:
            raise MissionFileError(name, None, f"cannot read the DEM: {exc}") from None
        heights = np.ma.filled(masked.astype(np.float64), np.nan)
        return cls(heights, transform, crs, name=os.path.basename(name))

    def _what(self) -> str:
        return f"the DEM {self.name}"

    def _cell_size_m(self) -> float:
        """The smaller cell side, in metres on the ground, at the raster's centre."""
        rows, cols = self.heights.shape
        a, b, c, d, e, f = self.transform
        col, row = cols / 2.0, rows / 2.0
        xs = np.array([a * col + b * row + c, a * (col + 1) + b * row + c,
                       a * col + b * (row + 1) + c])
        ys = np.array([d * col + e * row + f, d * (col + 1) + e * row + f,
                       d * col + e * (row + 1) + f])
        lon, lat = Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True).transform(xs, ys)
        _, _, along_row = _GEOD.inv(lon[0], lat[0], lon[1], lat[1])
        _, _, along_col = _GEOD.inv(lon[0], lat[0], lon[2], lat[2])
        size = min(float(along_row), float(along_col))
        if not (math.isfinite(size) and size > 0.0):
            raise TerrainError(f"{self.name}: cannot tell the DEM's cell size")
        return size

    def heights_xy(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        xa, ya = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        ia, ib, ic, id_, ie, if_ = self._inverse
        fc = ia * xa + ib * ya + ic
        fr = id_ * xa + ie * ya + if_
        nrows, ncols = self._nrows, self._ncols
        inside = (fc >= -0.5) & (fc <= ncols - 0.5) & (fr >= -0.5) & (fr <= nrows - 0.5)
        if not np.all(inside):
            i = int(np.flatnonzero(~inside.ravel())[0])
            raise _PointError(i, "outside", f"{self.name}: point ({xa.ravel()[i]:.3f}, "
                              f"{ya.ravel()[i]:.3f}) is outside the raster {self.bounds_xy!r} "
                              f"({self.crs.name})")
        col = np.clip(np.floor(fc).astype(np.int64), 0, ncols - 2)
        row = np.clip(np.floor(fr).astype(np.int64), 0, nrows - 2)
        tx = fc - col
        ty = fr - row
        h = self.heights
        h00 = h[row, col]
        h01 = h[row, col + 1]
        h10 = h[row + 1, col]
        h11 = h[row + 1, col + 1]
        top = h00 + tx * (h01 - h00)
        bottom = h10 + tx * (h11 - h10)
        out: FloatArray = top + ty * (bottom - top)
        bad = ~np.isfinite(out)
        if np.any(bad):
            i = int(np.flatnonzero(bad.ravel())[0])
            raise _PointError(i, "on nodata in", f"{self.name}: nodata near ({xa.ravel()[i]:.3f}, "
                              f"{ya.ravel()[i]:.3f})")
        return out

    def height_and_gradient_xy(self, x: float, y: float) -> tuple[float, float, float]:
        # the scalar form of `heights_xy` (plain floats: numpy costs microseconds per call)
        ia, ib, ic, id_, ie, if_ = self._inverse
        fc = ia * x + ib * y + ic
        fr = id_ * x + ie * y + if_
        ncols, nrows = self._ncols, self._nrows
        if not (-0.5 <= fc <= ncols - 0.5 and -0.5 <= fr <= nrows - 0.5):
            raise TerrainError(f"{self.name}: point ({x:.3f}, {y:.3f}) is outside the raster "
                               f"{self.bounds_xy!r} ({self.crs.name})")
        col = math.floor(fc)
        col = 0 if col < 0 else (ncols - 2 if col > ncols - 2 else col)
        row = math.floor(fr)
        row = 0 if row < 0 else (nrows - 2 if row > nrows - 2 else row)
        tx = fc - col
        ty = fr - row
        flat = self._flat
        i = row * ncols + col
        h00 = flat[i]
        h01 = flat[i + 1]
        h10 = flat[i + ncols]
        h11 = flat[i + ncols + 1]
        total = h00 + h01 + h10 + h11
        if total != total:  # a NaN (nodata) among the four cells
            raise TerrainError(f"{self.name}: nodata near ({x:.3f}, {y:.3f}) (cells row "
                               f"{row}-{row + 1}, col {col}-{col + 1})")
        top = h00 + tx * (h01 - h00)
        bottom = h10 + tx * (h11 - h10)
        height = top + ty * (bottom - top)
        dh_dc = (h01 - h00) + ty * ((h11 - h10) - (h01 - h00))
        dh_dr = bottom - top
        # chain rule through the inverse affine
        return height, dh_dc * ia + dh_dr * id_, dh_dc * ib + dh_dr * ie


def open_terrain(spec: str) -> Terrain:
    """`parcel-f` (the built-in hillside) or the path of a GeoTIFF DEM."""
    if spec == "parcel-f":
        return ParcelFHillside()
    if not os.path.exists(spec):
        raise MissionFileError(spec, None, "no such DEM file (or give 'parcel-f' for the "
                               "built-in Parcel F hillside)")
    return GeoTiffTerrain.open(spec)
