"""The simulator's world: terrain, wind and ground contact.

Frames and units. Heights are metres above mean sea level (AMSL), as MAVLink's altitudes and
TERRAIN_DATA are; a DEM's values are taken as AMSL metres. The vehicles live in the repository's
one local NED frame, `mission_io.geo.LocalFrame`, about home: PX4's local projection (spherical
azimuthal equidistant, R = 6 371 km) with flat down = home_alt_amsl - altitude_amsl, so that
LOCAL_POSITION_NED and GLOBAL_POSITION_INT relate as on a PX4 vehicle. Its metres are not
exactly the ground's (at 45 deg latitude +0.06 % north, -0.28 % east: mission_io.geo's
docstring); the terrain is looked up through the frame, so the ground is where its lat/lon are.

Terrain. `Terrain` is the abstract base: heights in the terrain's own ("native") horizontal CRS.
The DEM reader and the built-in Parcel F hillside are the mission planner's (`mission_io.terrain`:
one definition, so a survey planned over a DEM and the ground flown agree), seen through
`PlanningTerrain`: `GeoTiffTerrain` (bilinear between raster cell centres, any CRS, read with
rasterio: the format the map builder writes as ``dem.tif``) and `parcel_f_hillside`;
`QuadraticTerrain` is the simulator's own analytic ground (flat ground when no DEM is given).
Query points in lat/lon or local north/east are reprojected into the native CRS with pyproj (an
exact transform per query, ~1 us). A query outside the terrain or on nodata raises
`TerrainError` (this package's, whoever answered).

Wind. Steady wind (speed, direction it blows FROM, as METAR and ArduPilot's SIM_WIND_DIR) plus
Dryden turbulence, MIL-F-8785C low-altitude model in the MIL-HDBK-1797 forms, discretised
exactly and driven by a seeded `numpy.random.Generator`.

Ground contact. `GroundContact` says whether an aircraft is airborne, touching or crashed (impact
speed into the terrain surface above thresholds); `rover_ground_pose` puts the rover on the
terrain (height, roll, pitch).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import rasterio
from affine import Affine
from numpy.typing import ArrayLike, NDArray
from pyproj import CRS, Transformer

from mission_io.errors import MissionFileError
from mission_io.errors import TerrainError as PlanningTerrainError
from mission_io.geo import LocalFrame
from mission_io.terrain import PARCEL_F_LAT_DEG as PARCEL_F_LAT_DEG  # re-exported
from mission_io.terrain import PARCEL_F_LON_DEG as PARCEL_F_LON_DEG  # re-exported
from mission_io.terrain import (
    PARCEL_F_MARGIN_M,
    NativeTerrain,
    ParcelFHillside,
)
from mission_io.terrain import GeoTiffTerrain as PlanningGeoTiff
from sitl.errors import ModelInputError, SettingsError, TerrainError

FT_PER_M = 1.0 / 0.3048



# --------------------------------------------------------------------------------------------
# Terrain


class Terrain(ABC):
    """Ground heights (m AMSL) over a region, in a native horizontal CRS `crs`."""

    crs: CRS

    @property
    @abstractmethod
    def bounds_xy(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) in the native CRS where queries are answered."""

    @abstractmethod
    def height_and_gradient_xy(self, x: float, y: float) -> tuple[float, float, float]:
        """(height_m, dh/dx, dh/dy) at native (x, y); gradient in metres per native unit."""

    def height_xy_m(self, x: float, y: float) -> float:
        return self.height_and_gradient_xy(x, y)[0]

    def gradient_xy(self, x: float, y: float) -> tuple[float, float]:
        _, gx, gy = self.height_and_gradient_xy(x, y)
        return gx, gy

    def heights_xy_array(self, xs: ArrayLike, ys: ArrayLike) -> NDArray[np.float64]:
        """Heights at many native points (broadcast); subclasses vectorise this."""
        bx, by = np.broadcast_arrays(np.asarray(xs, float), np.asarray(ys, float))
        out = np.empty(bx.shape)
        for index in np.ndindex(bx.shape):
            out[index] = self.height_xy_m(float(bx[index]), float(by[index]))
        return out

    def _geo_transformer(self) -> Any:
        tr = getattr(self, "_from_geo", None)
        if tr is None:
            tr = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
            self._from_geo = tr
        return tr

    def height_amsl_m(self, lat_deg: float, lon_deg: float) -> float:
        """Ground height (m AMSL) at a geodetic point."""
        x, y = self._geo_transformer().transform(lon_deg, lat_deg)
        return self.height_xy_m(float(x), float(y))

    def local(
        self, home_lat_deg: float, home_lon_deg: float, home_alt_amsl_m: float | None = None
    ) -> LocalTerrain:
        """This terrain seen from the local NED frame about home (`mission_io.geo.LocalFrame`;
        home altitude: the ground there, unless given)."""
        if home_alt_amsl_m is None:
            home_alt_amsl_m = self.height_amsl_m(home_lat_deg, home_lon_deg)
        return LocalTerrain(self, LocalFrame(home_lat_deg, home_lon_deg, home_alt_amsl_m))

    def to_geotiff(
        self, path: str | Path, cell_m: float = 2.0, crs: str | int | CRS = "EPSG:32632"
    ) -> Path:
        """Sample this terrain on a north-up grid in `crs` (metric) at `cell_m` spacing, covering
        the largest axis-aligned rectangle in `crs` whose cell centres all lie inside the
        terrain's bounds, and write it as a GeoTIFF."""
        target = CRS.from_user_input(crs)
        to_target = Transformer.from_crs(self.crs, target, always_xy=True)
        to_native = Transformer.from_crs(target, self.crs, always_xy=True)
        xmin, ymin, xmax, ymax = self.bounds_xy
        # corners of the native box in the target CRS; shrink to the inner rectangle
        xs = np.array([xmin, xmax, xmax, xmin, 0.5 * (xmin + xmax), 0.5 * (xmin + xmax)])
        ys = np.array([ymin, ymin, ymax, ymax, ymin, ymax])
        tx, ty = to_target.transform(xs, ys)
        left = max(tx[0], tx[3]) + cell_m
        right = min(tx[1], tx[2]) - cell_m
        bottom = max(ty[0], ty[1], ty[4]) + cell_m
        top = min(ty[2], ty[3], ty[5]) - cell_m
        ncols = int((right - left) // cell_m)
        nrows = int((top - bottom) // cell_m)
        if ncols < 2 or nrows < 2:
            raise TerrainError(f"terrain too small for a {cell_m} m grid")
        cx = left + cell_m * (np.arange(ncols) + 0.5)
        cy = top - cell_m * (np.arange(nrows) + 0.5)
        gx, gy = np.meshgrid(cx, cy)
        nx, ny = to_native.transform(gx, gy)
        heights = self.heights_xy_array(nx, ny)
        transform = Affine(cell_m, 0.0, left, 0.0, -cell_m, top)
        return write_geotiff(path, heights, transform, target)


class QuadraticTerrain(Terrain):
    """h = h0 + gx x + gy y + (cxx x^2 + 2 cxy x y + cyy y^2) / 2 in a metric native CRS,
    answered inside `bounds_xy` (a plane when the curvatures are zero)."""

    def __init__(
        self,
        crs: CRS,
        bounds_xy: tuple[float, float, float, float],
        h0_m: float,
        grad_x: float = 0.0,
        grad_y: float = 0.0,
        curv_xx_1_m: float = 0.0,
        curv_xy_1_m: float = 0.0,
        curv_yy_1_m: float = 0.0,
    ) -> None:
        self.crs = crs
        xmin, ymin, xmax, ymax = bounds_xy
        if not (xmin < xmax and ymin < ymax):
            raise TerrainError(f"empty terrain bounds {bounds_xy!r}")
        self._bounds = (float(xmin), float(ymin), float(xmax), float(ymax))
        self.coefficients = (h0_m, grad_x, grad_y, curv_xx_1_m, curv_xy_1_m, curv_yy_1_m)

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        return self._bounds

    def height_and_gradient_xy(self, x: float, y: float) -> tuple[float, float, float]:
        xmin, ymin, xmax, ymax = self._bounds
        if not (xmin <= x <= xmax and ymin <= y <= ymax):
            raise TerrainError(
                f"point ({x:.2f}, {y:.2f}) is outside the terrain {self._bounds!r} "
                f"({self.crs.name})"
            )
        h0, gx, gy, cxx, cxy, cyy = self.coefficients
        height = h0 + gx * x + gy * y + 0.5 * (cxx * x * x + 2.0 * cxy * x * y + cyy * y * y)
        return height, gx + cxx * x + cxy * y, gy + cxy * x + cyy * y

    def heights_xy_array(self, xs: ArrayLike, ys: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(xs, float)
        y = np.asarray(ys, float)
        xmin, ymin, xmax, ymax = self._bounds
        if np.any((x < xmin) | (x > xmax) | (y < ymin) | (y > ymax)):
            raise TerrainError(f"points outside the terrain {self._bounds!r}")
        h0, gx, gy, cxx, cxy, cyy = self.coefficients
        out: NDArray[np.float64] = (
            h0 + gx * x + gy * y + 0.5 * (cxx * x * x + 2.0 * cxy * x * y + cyy * y * y)
        )
        return out


class PlanningTerrain(Terrain):
    """A `mission_io.terrain.NativeTerrain` as the simulator's terrain: the very reader and
    surface the mission planner uses (`mission_io.terrain`), with its errors raised as this
    package's `TerrainError`. `source` names it in messages (a DEM's path, "parcel-f")."""

    def __init__(self, terrain: NativeTerrain, source: str | None = None) -> None:
        self.planning = terrain
        self.crs = terrain.crs
        self.source = source if source is not None else terrain.name

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        return self.planning.bounds_xy

    def height_and_gradient_xy(self, x: float, y: float) -> tuple[float, float, float]:
        try:
            return self.planning.height_and_gradient_xy(x, y)
        except PlanningTerrainError as exc:
            raise TerrainError(str(exc)) from None

    def heights_xy_array(self, xs: ArrayLike, ys: ArrayLike) -> NDArray[np.float64]:
        try:
            return self.planning.heights_xy(xs, ys)
        except PlanningTerrainError as exc:
            raise TerrainError(str(exc)) from None


def parcel_f_hillside(margin_m: float = PARCEL_F_MARGIN_M) -> PlanningTerrain:
    """The built-in ground: `mission_io.terrain.ParcelFHillside`, the smooth hillside over
    Parcel F (lat 44.6150-44.6157, lon 7.9244-7.9262, Barolo), extended by `margin_m` on every
    side so that aircraft circuits stay on the map. Analytic, no files: it rises 25 % to the
    north and 7 % to the east with a gentle convex curvature, ~30 m across the parcel and
    ~270 m AMSL at its centre (its docstring has the formula). Not a survey of the real site."""
    try:
        hill = ParcelFHillside(margin_m)
    except ValueError as exc:
        raise TerrainError(str(exc)) from None
    return PlanningTerrain(hill, "parcel-f")


class GeoTiffTerrain(PlanningTerrain):
    """A raster DEM (heights m AMSL), read and answered by `mission_io.terrain.GeoTiffTerrain`:
    bilinear between cell centres; inside the raster's footprint but within half a cell of its
    edge the bilinear patch of the edge cells is extended (so a plane stays exact up to the
    footprint's edge); outside the footprint, or where any of the four cells used is nodata, a
    query raises `TerrainError`. Any affine geotransform (rotated too) and any CRS (gradients
    are per native unit)."""

    def __init__(
        self,
        heights: ArrayLike,
        transform: Affine,
        crs: str | int | CRS,
        nodata: float | None = None,
        source: str = "<array>",
    ) -> None:
        try:
            dem = PlanningGeoTiff(heights, tuple(transform)[:6], crs, name=source,
                                  nodata=nodata)
        except PlanningTerrainError as exc:
            raise TerrainError(str(exc)) from None
        super().__init__(dem, source)
        self.dem = dem

    @classmethod
    def open(cls, path: str | Path, band: int = 1) -> GeoTiffTerrain:
        """Read band `band` of a GeoTIFF of heights (m AMSL); nodata and masked cells become
        holes that raise on query."""
        try:
            dem = PlanningGeoTiff.open(path, band)
        except (MissionFileError, PlanningTerrainError) as exc:
            raise TerrainError(str(exc)) from None
        out = cls.__new__(cls)
        PlanningTerrain.__init__(out, dem, str(path))
        out.dem = dem
        return out

    @property
    def heights(self) -> NDArray[np.float64]:
        """The raster, nodata as NaN."""
        return self.dem.heights

    @property
    def shape(self) -> tuple[int, int]:
        rows, cols = self.dem.heights.shape
        return rows, cols

    @property
    def transform(self) -> Affine:
        return Affine(*self.dem.transform)


def write_geotiff(
    path: str | Path,
    heights: ArrayLike,
    transform: Affine,
    crs: str | int | CRS,
    nodata: float | None = None,
) -> Path:
    """Write a single-band GeoTIFF of heights (m AMSL), deflate-compressed: float64 heights as
    float64, any other dtype as float32."""
    arr = np.asarray(heights)
    if arr.ndim != 2:
        raise TerrainError(f"heights must be a 2-D array, got shape {arr.shape}")
    dtype = np.float64 if arr.dtype == np.float64 else np.float32
    out = Path(path)
    profile = {
        "driver": "GTiff",
        "height": arr.shape[0],
        "width": arr.shape[1],
        "count": 1,
        "dtype": np.dtype(dtype).name,
        "crs": rasterio.crs.CRS.from_wkt(CRS.from_user_input(crs).to_wkt()),
        "transform": rasterio.Affine(*tuple(transform)[:6]),
        "nodata": nodata,
        "compress": "deflate",
    }
    with rasterio.open(str(out), "w", **profile) as dst:
        dst.write(arr.astype(dtype, copy=False), 1)
    return out


class LocalTerrain:
    """A `Terrain` in a `mission_io.geo.LocalFrame`: heights (m AMSL) and gradients by local
    north/east.

    Each query is reprojected exactly into the terrain's CRS (one pyproj call from the frame's
    `crs`). The gradient's chain rule uses the
    Jacobian of local -> native, evaluated (central differences) at the centre of the 1 km local
    cell the point is in and cached: the Jacobian varies by < 1e-4 relative across such a cell
    (meridian convergence, scale), far below a DEM's own slope error.
    """

    JACOBIAN_CELL_M = 1000.0

    def __init__(self, terrain: Terrain, frame: LocalFrame) -> None:
        self.terrain = terrain
        self.frame = frame
        self._to_native = Transformer.from_crs(frame.crs, terrain.crs, always_xy=True)
        self._jacobians: dict[tuple[int, int], tuple[float, float, float, float]] = {}
        # the last point reprojected: a simulation step asks about the same point several
        # times (contact, state, telemetry), and one pyproj call costs tens of µs
        self._last: tuple[float, float, float, float] = (math.nan, math.nan, 0.0, 0.0)

    def _native(self, north_m: float, east_m: float) -> tuple[float, float]:
        last = self._last
        if north_m == last[0] and east_m == last[1]:
            return last[2], last[3]
        x, y = self._to_native.transform(east_m, north_m)
        x, y = float(x), float(y)
        self._last = (north_m, east_m, x, y)
        return x, y

    def _jacobian(self, north_m: float, east_m: float) -> tuple[float, float, float, float]:
        cell = self.JACOBIAN_CELL_M
        key = (round(north_m / cell), round(east_m / cell))
        jac = self._jacobians.get(key)
        if jac is None:
            n0, e0 = key[0] * cell, key[1] * cell
            step = 1.0
            xs, ys = self._to_native.transform(
                [e0, e0, e0 + step, e0 - step], [n0 + step, n0 - step, n0, n0]
            )
            jac = (
                (xs[0] - xs[1]) / (2 * step), (xs[2] - xs[3]) / (2 * step),  # dx/dn, dx/de
                (ys[0] - ys[1]) / (2 * step), (ys[2] - ys[3]) / (2 * step),  # dy/dn, dy/de
            )
            self._jacobians[key] = jac
        return jac

    def height_m(self, north_m: float, east_m: float) -> float:
        """Ground height (m AMSL) under a local point."""
        return self.terrain.height_xy_m(*self._native(north_m, east_m))

    def height_and_gradient(self, north_m: float, east_m: float) -> tuple[float, float, float]:
        """(height_m AMSL, dh/dnorth, dh/deast) under a local point."""
        x, y = self._native(north_m, east_m)
        height, gx, gy = self.terrain.height_and_gradient_xy(x, y)
        xn, xe, yn, ye = self._jacobian(north_m, east_m)
        return height, gx * xn + gy * yn, gx * xe + gy * ye

    def gradient(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(dh/dnorth, dh/deast): the form `Rover4ws` takes as its terrain gradient."""
        _, gn, ge = self.height_and_gradient(north_m, east_m)
        return gn, ge

    def slope_rad(self, north_m: float, east_m: float) -> float:
        gn, ge = self.gradient(north_m, east_m)
        return math.atan(math.hypot(gn, ge))

    def ground_down_m(self, north_m: float, east_m: float) -> float:
        """NED down of the ground under a local point."""
        return self.frame.origin_alt_m - self.height_m(north_m, east_m)

    def normal_ned(self, north_m: float, east_m: float) -> tuple[float, float, float]:
        """Unit normal of the ground pointing up, in NED (its down component is negative)."""
        gn, ge = self.gradient(north_m, east_m)
        inv = 1.0 / math.sqrt(1.0 + gn * gn + ge * ge)
        return -gn * inv, -ge * inv, -inv


# --------------------------------------------------------------------------------------------
# Wind


@dataclass(frozen=True)
class WindParams:
    """Steady wind plus Dryden turbulence (MIL-F-8785C low altitude, MIL-HDBK-1797 forms).

    The turbulence intensities follow from `w20_m_s`, the mean wind at 20 ft (None: the steady
    speed), unless `sigma_m_s` gives them: (along-wind u, cross-wind v, vertical w). The u axis is
    the direction the mean wind blows to; with no mean wind, `turbulence_from_deg` (None: the
    steady direction) sets it.
    """

    speed_m_s: float = 0.0
    #: direction the wind blows FROM, degrees clockwise from north (METAR, SIM_WIND_DIR)
    from_deg: float = 0.0
    w20_m_s: float | None = None
    sigma_m_s: tuple[float, float, float] | None = None
    turbulence_from_deg: float | None = None
    #: the frozen-field mapping needs V > 0: slower vehicles see the field at this speed
    min_airspeed_m_s: float = 1.0

    def __post_init__(self) -> None:
        values = [self.speed_m_s, self.from_deg, self.min_airspeed_m_s]
        if self.w20_m_s is not None:
            values.append(self.w20_m_s)
        if self.sigma_m_s is not None:
            if len(self.sigma_m_s) != 3:
                raise SettingsError("WindParams.sigma_m_s needs three intensities (u, v, w)")
            values.extend(self.sigma_m_s)
        if self.turbulence_from_deg is not None:
            values.append(self.turbulence_from_deg)
        if not all(math.isfinite(v) for v in values):
            raise SettingsError(f"WindParams: non-finite value in {self!r}")
        if self.speed_m_s < 0.0 or (self.w20_m_s is not None and self.w20_m_s < 0.0):
            raise SettingsError("WindParams: wind speeds must be >= 0")
        if self.sigma_m_s is not None and min(self.sigma_m_s) < 0.0:
            raise SettingsError("WindParams: turbulence intensities must be >= 0")
        if self.min_airspeed_m_s <= 0.0:
            raise SettingsError("WindParams.min_airspeed_m_s must be > 0")

    @classmethod
    def calm(cls) -> WindParams:
        return cls(sigma_m_s=(0.0, 0.0, 0.0))

    @classmethod
    def paper_case(cls, from_deg: float = 270.0, amplitude_m_s: float = 1.0) -> WindParams:
        """The paper's §2 case: "a fixed-direction random wind turbulence of about 1 m/s in
        amplitude", no steady wind. Read here as Dryden along-wind turbulence only (horizontal,
        along a fixed direction; v = w = 0) with sigma = amplitude / 2, so that ~95 % of the
        samples lie within +-amplitude. The length scale is MIL-F-8785C's for the altitude."""
        return cls(
            speed_m_s=0.0, from_deg=from_deg, sigma_m_s=(0.5 * amplitude_m_s, 0.0, 0.0),
            turbulence_from_deg=from_deg,
        )

    def steady_ned_m_s(self) -> tuple[float, float, float]:
        """The steady wind's velocity in NED: blowing FROM `from_deg`, i.e. towards +180 deg."""
        rad = math.radians(self.from_deg)
        return -self.speed_m_s * math.cos(rad), -self.speed_m_s * math.sin(rad), 0.0


class DrydenScales(NamedTuple):
    """Length scales (m) and intensities (m/s) of the three turbulence components."""

    length_u_m: float
    length_v_m: float
    length_w_m: float
    sigma_u_m_s: float
    sigma_v_m_s: float
    sigma_w_m_s: float


def dryden_low_altitude(height_agl_m: float, w20_m_s: float) -> DrydenScales:
    """MIL-F-8785C §3.7.2.3 low-altitude (h < 1000 ft) scales in MIL-HDBK-1797's form (h in ft):
    L_u = 2 L_v = h / (0.177 + 0.000823 h)^1.2, 2 L_w = h; sigma_w = 0.1 W20,
    sigma_u / sigma_w = sigma_v / sigma_w = 1 / (0.177 + 0.000823 h)^0.4.
    The height is clamped to the model's 10-1000 ft range."""
    h_ft = min(max(height_agl_m * FT_PER_M, 10.0), 1000.0)
    base = 0.177 + 0.000823 * h_ft
    length_u_ft = h_ft / base**1.2
    sigma_w = 0.1 * w20_m_s
    sigma_uv = sigma_w / base**0.4
    return DrydenScales(
        length_u_ft / FT_PER_M, 0.5 * length_u_ft / FT_PER_M, 0.5 * h_ft / FT_PER_M,
        sigma_uv, sigma_uv, sigma_w,
    )


@dataclass
class _DrydenState:
    u: float = 0.0
    v1: float = 0.0
    v2: float = 0.0
    w1: float = 0.0
    w2: float = 0.0
    started: bool = False


class Wind:
    """Steady wind plus Dryden turbulence, sampled per step.

    Forming filters (MIL-HDBK-1797, Dryden, frozen field at airspeed V):
    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s),
    H_v(s) = sigma_v sqrt(2 L_v / (pi V)) (1 + 2 sqrt(3) (L_v / V) s) / (1 + 2 (L_v / V) s)^2,
    H_w likewise with L_w, sigma_w. Each is realised with unit output variance and scaled by its
    sigma; the second-order ones as sqrt(3) z1 + (1 - sqrt(3)) z2 with z1 = n / (1 + T s),
    z2 = z1 / (1 + T s), T = 2 L / V. The discretisation is exact for a step dt (transition
    matrix and noise covariance in closed form), so the variance and correlation hold for any dt.
    Turbulence axes (MIL-F-8785C low altitude): u along the mean wind, v horizontal to its right,
    w down. The filter state starts from its stationary distribution on the first sample.
    """

    def __init__(self, params: WindParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self._state = _DrydenState()
        axis_from = (
            params.turbulence_from_deg
            if params.turbulence_from_deg is not None and params.speed_m_s == 0.0
            else params.from_deg
        )
        to_rad = math.radians(axis_from + 180.0)
        self._axis = (math.cos(to_rad), math.sin(to_rad))
        self._steady = params.steady_ned_m_s()
        self._w20 = params.w20_m_s if params.w20_m_s is not None else params.speed_m_s
        self.last_turbulence_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def scales(self, height_agl_m: float) -> DrydenScales:
        """Length scales and intensities at a height (with the `sigma_m_s` override if set)."""
        scales = dryden_low_altitude(height_agl_m, self._w20)
        if self.params.sigma_m_s is not None:
            su, sv, sw = self.params.sigma_m_s
            scales = scales._replace(sigma_u_m_s=su, sigma_v_m_s=sv, sigma_w_m_s=sw)
        return scales

    def sample(
        self,
        t: float,
        dt_s: float,
        position_ned_m: Sequence[float],
        airspeed_m_s: float,
        height_agl_m: float | None = None,
    ) -> tuple[float, float, float]:
        """Advance the turbulence by `dt_s` and return the wind (NED, m/s) at the vehicle.

        The height for the Dryden scales is `height_agl_m`, or, if None, -down of
        `position_ned_m` (height above home). `t` is accepted for interface symmetry; the
        filters advance by `dt_s` alone.
        """
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ModelInputError(f"Wind.sample: dt_s must be > 0, got {dt_s!r}")
        height = -float(position_ned_m[2]) if height_agl_m is None else height_agl_m
        sc = self.scales(height)
        speed = max(abs(airspeed_m_s), self.params.min_airspeed_m_s)
        st = self._state
        noise = self.rng.standard_normal(5).tolist()
        if not st.started:
            # stationary start: z ~ N(0, P) with P = [[1/2, 1/4], [1/4, 1/4]] (unit output)
            st.u = noise[0]
            st.v1, st.v2 = _stationary_pair(noise[1], noise[2])
            st.w1, st.w2 = _stationary_pair(noise[3], noise[4])
            st.started = True
        else:
            keep = math.exp(-dt_s * speed / sc.length_u_m)
            st.u = keep * st.u + math.sqrt(max(1.0 - keep * keep, 0.0)) * noise[0]
            st.v1, st.v2 = _second_order_step(
                st.v1, st.v2, dt_s, 2.0 * sc.length_v_m / speed, noise[1], noise[2]
            )
            st.w1, st.w2 = _second_order_step(
                st.w1, st.w2, dt_s, 2.0 * sc.length_w_m / speed, noise[3], noise[4]
            )
        root3 = math.sqrt(3.0)
        tu = sc.sigma_u_m_s * st.u
        tv = sc.sigma_v_m_s * (root3 * st.v1 + (1.0 - root3) * st.v2)
        tw = sc.sigma_w_m_s * (root3 * st.w1 + (1.0 - root3) * st.w2)
        cn, ce = self._axis
        turb = (tu * cn - tv * ce, tu * ce + tv * cn, tw)
        self.last_turbulence_ned_m_s = turb
        sn, se, sd = self._steady
        return sn + turb[0], se + turb[1], sd + turb[2]


_P11, _P12, _P22 = 0.5, 0.25, 0.25  # stationary covariance of (z1, z2), unit output variance


def _stationary_pair(n1: float, n2: float) -> tuple[float, float]:
    l11 = math.sqrt(_P11)
    l21 = _P12 / l11
    l22 = math.sqrt(_P22 - l21 * l21)
    return l11 * n1, l21 * n1 + l22 * n2


def _second_order_step(
    z1: float, z2: float, dt_s: float, time_const_s: float, n1: float, n2: float
) -> tuple[float, float]:
    """Exact step of z1' = (n - z1)/T, z2' = (z1 - z2)/T with white n of intensity T (which
    gives sqrt(3) z1 + (1 - sqrt(3)) z2 unit variance). Transition exp(-h/T) [[1, 0], [h/T, 1]];
    noise covariance Q = int_0^h e^{A s} B B' e^{A' s} ds in closed form."""
    ratio = dt_s / time_const_s
    decay = math.exp(-ratio)
    e2 = decay * decay
    q11 = 0.5 * (1.0 - e2)
    q12 = 0.25 * (1.0 - e2 * (1.0 + 2.0 * ratio))
    q22 = 0.25 * (1.0 - e2 * (1.0 + 2.0 * ratio + 2.0 * ratio * ratio))
    l11 = math.sqrt(q11)
    l21 = q12 / l11 if l11 > 0.0 else 0.0
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    new1 = decay * z1 + l11 * n1
    new2 = decay * (ratio * z1 + z2) + l21 * n1 + l22 * n2
    return new1, new2


# --------------------------------------------------------------------------------------------
# Ground contact


class ContactState(Enum):
    AIRBORNE = "airborne"
    TOUCHING = "touching"
    CRASHED = "crashed"


@dataclass(frozen=True)
class GroundContactParams:
    """When an aircraft touching the ground has crashed.

    Speeds are taken relative to the terrain surface: the impact speed is the velocity component
    into the surface along its normal (the descent rate on flat ground; flying level into a
    rising slope counts too), the tangential speed the rest. Crash when touching with either
    above its limit, or when deeper than `max_penetration_m` below the surface (a step that
    jumped through it). The defaults suit a multirotor's skids (assumed); `fixed_wing` a belly
    landing.
    """

    #: height of the vehicle's reference point (its NED position) above its lowest point
    contact_offset_m: float = 0.0
    #: touching when the lowest point is within this of the surface (or below it)
    touch_tolerance_m: float = 0.02
    max_impact_speed_m_s: float = 2.0
    max_tangential_speed_m_s: float = 1.5
    max_penetration_m: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "contact_offset_m", "touch_tolerance_m", "max_impact_speed_m_s",
            "max_tangential_speed_m_s", "max_penetration_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise SettingsError(f"GroundContactParams.{name} must be finite and >= 0")

    @classmethod
    def multirotor(cls) -> GroundContactParams:
        return cls()

    @classmethod
    def fixed_wing(cls) -> GroundContactParams:
        """A small flying wing belly-landing on grass (assumed: <= 2.5 m/s into the ground,
        <= 12 m/s along it, about its landing speed)."""
        return cls(max_impact_speed_m_s=2.5, max_tangential_speed_m_s=12.0)


@dataclass(frozen=True)
class ContactReport:
    state: ContactState
    height_agl_m: float
    impact_speed_m_s: float
    tangential_speed_m_s: float
    #: for a STATUSTEXT (<= 50 characters); empty when airborne
    message: str = field(default="")


class GroundContact:
    """Touch and crash detection for aircraft over a `LocalTerrain`."""

    def __init__(self, terrain: LocalTerrain, params: GroundContactParams | None = None) -> None:
        self.terrain = terrain
        self.params = params if params is not None else GroundContactParams()

    def check(
        self, position_ned_m: Sequence[float], velocity_ned_m_s: Sequence[float]
    ) -> ContactReport:
        """Contact state of an aircraft at NED `position_ned_m` moving at `velocity_ned_m_s`
        (the frame is the terrain's `LocalFrame`). Off the map: `TerrainError`."""
        n, e, d = (float(v) for v in position_ned_m[:3])
        vn, ve, vd = (float(v) for v in velocity_ned_m_s[:3])
        p = self.params
        ground, gn, ge = self.terrain.height_and_gradient(n, e)
        alt = self.terrain.frame.origin_alt_m - d
        agl = alt - p.contact_offset_m - ground
        inv = 1.0 / math.sqrt(1.0 + gn * gn + ge * ge)
        # speed into the surface: -(v . n_up), n_up = (-gn, -ge, -1) / |.| in NED
        impact = (gn * vn + ge * ve + vd) * inv
        speed2 = vn * vn + ve * ve + vd * vd
        tangential = math.sqrt(max(speed2 - impact * impact, 0.0))
        if agl > p.touch_tolerance_m:
            return ContactReport(ContactState.AIRBORNE, agl, impact, tangential)
        if agl < -p.max_penetration_m:
            return ContactReport(
                ContactState.CRASHED, agl, impact, tangential,
                _clip_text(f"CRASH: {-agl:.1f} m below terrain"),
            )
        if impact > p.max_impact_speed_m_s:
            return ContactReport(
                ContactState.CRASHED, agl, impact, tangential,
                _clip_text(f"CRASH: hit terrain at {impact:.1f} m/s"),
            )
        if tangential > p.max_tangential_speed_m_s:
            return ContactReport(
                ContactState.CRASHED, agl, impact, tangential,
                _clip_text(f"CRASH: touched terrain at {tangential:.1f} m/s"),
            )
        return ContactReport(ContactState.TOUCHING, agl, impact, tangential, "Touchdown")


def _clip_text(text: str) -> str:
    return text[:50]  # STATUSTEXT.text is char[50]


class RoverGroundPose(NamedTuple):
    down_m: float
    roll_rad: float
    pitch_rad: float
    slope_rad: float


def rover_ground_pose(
    terrain: LocalTerrain, north_m: float, east_m: float, yaw_rad: float
) -> RoverGroundPose:
    """The rover resting on the ground at a local point: NED down of the ground there and the
    ZYX roll/pitch that lay its body on the tangent plane. With g_h the rise along the heading
    and g_r to the right: tan(pitch) = g_h, tan(roll) = -g_r / sqrt(1 + g_h^2) (body x and y
    tangent to the surface)."""
    height, gn, ge = terrain.height_and_gradient(north_m, east_m)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rise_ahead = gn * c + ge * s
    rise_right = -gn * s + ge * c
    return RoverGroundPose(
        terrain.frame.origin_alt_m - height,
        math.atan(-rise_right / math.sqrt(1.0 + rise_ahead * rise_ahead)),
        math.atan(rise_ahead),
        math.atan(math.hypot(gn, ge)),
    )
