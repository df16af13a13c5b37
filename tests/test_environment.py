"""Terrain (GeoTIFF and analytic), local frame, Dryden wind and ground contact."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
from affine import Affine
from pyproj import CRS, Transformer

from mission_io.geo import LocalFrame
from sitl.environment import (
    PARCEL_F_LAT_DEG,
    PARCEL_F_LON_DEG,
    ContactState,
    GeoTiffTerrain,
    GroundContact,
    GroundContactParams,
    QuadraticTerrain,
    Wind,
    WindParams,
    dryden_low_altitude,
    parcel_f_hillside,
    rover_ground_pose,
    write_geotiff,
)
from sitl.errors import SitlError, TerrainError

UTM32N = "EPSG:32632"  # covers Barolo
WEST, NORTH = 414_000.0, 4_941_200.0  # a UTM 32N corner near Parcel F
CELL = 2.0


def pixel_to_xy(transform: Affine, col: Any, row: Any) -> tuple[Any, Any]:
    """The geotransform applied by hand (affine 2 spells it `*`, affine 3 `@`)."""
    t = transform
    return t.a * col + t.b * row + t.c, t.d * col + t.e * row + t.f


def plane_raster(
    nrows: int = 40, ncols: int = 50, gx: float = 0.07, gy: float = 0.25
) -> tuple[np.ndarray, Affine]:
    """Heights of h = 250 + gx (x - WEST) + gy (y - NORTH) at the cell centres."""
    transform = Affine(CELL, 0.0, WEST, 0.0, -CELL, NORTH)
    cols, rows = np.meshgrid(np.arange(ncols) + 0.5, np.arange(nrows) + 0.5)
    x = WEST + CELL * cols
    y = NORTH - CELL * rows
    return 250.0 + gx * (x - WEST) + gy * (y - NORTH), transform


def test_bilinear_is_exact_on_a_plane(tmp_path: Path) -> None:
    heights, transform = plane_raster()
    terrain = GeoTiffTerrain.open(
        write_geotiff(tmp_path / "dem.tif", heights, transform, UTM32N)
    )
    rng = np.random.default_rng(3)
    xmin, ymin, xmax, ymax = terrain.bounds_xy
    assert (xmin, ymax) == (WEST, NORTH)
    # anywhere in the footprint, the outer half cells included
    for x, y in zip(rng.uniform(xmin, xmax, 200), rng.uniform(ymin, ymax, 200), strict=True):
        h, gx, gy = terrain.height_and_gradient_xy(float(x), float(y))
        assert h == pytest.approx(250.0 + 0.07 * (x - WEST) + 0.25 * (y - NORTH), abs=1e-9)
        assert (gx, gy) == pytest.approx((0.07, 0.25), abs=1e-9)


def test_bilinear_on_a_rotated_raster() -> None:
    # a geotransform rotated by 30 deg: still exact on a plane, gradient in x/y
    angle = math.radians(30.0)
    transform = Affine(
        CELL * math.cos(angle), -CELL * math.sin(angle), WEST,
        -CELL * math.sin(angle), -CELL * math.cos(angle), NORTH,
    )
    cols, rows = np.meshgrid(np.arange(30) + 0.5, np.arange(20) + 0.5)
    x, y = pixel_to_xy(transform, cols, rows)
    terrain = GeoTiffTerrain(100.0 + 0.1 * (x - WEST) - 0.2 * (y - NORTH), transform, UTM32N)
    px, py = pixel_to_xy(transform, 12.3, 7.8)
    h, gx, gy = terrain.height_and_gradient_xy(px, py)
    assert h == pytest.approx(100.0 + 0.1 * (px - WEST) - 0.2 * (py - NORTH), abs=1e-9)
    assert (gx, gy) == pytest.approx((0.1, -0.2), abs=1e-9)


def test_geotiff_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    heights = 250.0 + 30.0 * rng.random((20, 30))
    transform = Affine(CELL, 0.0, WEST, 0.0, -CELL, NORTH)
    path = write_geotiff(tmp_path / "dem.tif", heights, transform, UTM32N)
    terrain = GeoTiffTerrain.open(path)
    assert terrain.crs.to_epsg() == 32632
    assert terrain.transform == transform
    np.testing.assert_array_equal(terrain.heights, heights)  # float64 in, float64 stored
    # a cell centre, queried by lat/lon, gives that cell's height
    to_geo = Transformer.from_crs(UTM32N, "EPSG:4326", always_xy=True)
    for row, col in [(0, 0), (5, 17), (19, 29), (11, 3)]:
        x, y = pixel_to_xy(transform, col + 0.5, row + 0.5)
        lon, lat = to_geo.transform(x, y)
        assert terrain.height_amsl_m(lat, lon) == pytest.approx(heights[row, col], abs=1e-6)
    # half way between two cell centres: their mean
    x, y = pixel_to_xy(transform, 5.0, 3.5)
    mean = 0.5 * (heights[3, 4] + heights[3, 5])
    assert terrain.height_xy_m(x, y) == pytest.approx(mean, abs=1e-9)


def test_float32_and_integer_heights_are_written_as_float32(tmp_path: Path) -> None:
    heights, transform = plane_raster(4, 5)
    with rasterio.open(
        write_geotiff(tmp_path / "f32.tif", heights.astype(np.float32), transform, 32632)
    ) as src:
        assert src.dtypes == ("float32",)
    path = write_geotiff(tmp_path / "i16.tif", heights.astype(np.int16), transform, 32632)
    with rasterio.open(path) as src:
        assert src.dtypes == ("float32",)
    np.testing.assert_array_equal(
        GeoTiffTerrain.open(path).heights, heights.astype(np.int16).astype(np.float64)
    )


def test_outside_and_nodata_raise(tmp_path: Path) -> None:
    heights, transform = plane_raster(10, 10)
    heights[4, 4] = -9999.0
    path = write_geotiff(tmp_path / "holes.tif", heights, transform, UTM32N, nodata=-9999.0)
    terrain = GeoTiffTerrain.open(path)
    with pytest.raises(TerrainError, match="outside"):
        terrain.height_xy_m(WEST - 0.01, NORTH - 5.0)
    with pytest.raises(TerrainError, match="outside"):
        terrain.height_xy_m(WEST + 5.0, NORTH + 1.0)
    x, y = pixel_to_xy(transform, 4.7, 4.2)
    with pytest.raises(TerrainError, match="nodata") as info:
        terrain.height_xy_m(x, y)
    assert isinstance(info.value, SitlError) and isinstance(info.value, ValueError)
    x, y = pixel_to_xy(transform, 8.5, 8.5)  # far from the hole
    assert math.isfinite(terrain.height_xy_m(x, y))
    with pytest.raises(TerrainError, match="outside"):
        terrain.height_amsl_m(45.0, 7.9)  # km away
    with pytest.raises(TerrainError, match="cannot read"):
        GeoTiffTerrain.open(tmp_path / "missing.tif")
    with pytest.raises(TerrainError, match="no band"):
        GeoTiffTerrain.open(path, band=2)


def test_parcel_f_hillside_height_range_and_slope() -> None:
    hill = parcel_f_hillside()
    lats = np.linspace(*PARCEL_F_LAT_DEG, 25)
    lons = np.linspace(*PARCEL_F_LON_DEG, 25)
    heights = np.array([[hill.height_amsl_m(a, o) for o in lons] for a in lats])
    assert 27.0 <= float(np.ptp(heights)) <= 33.0  # docs/paper.md: height variation ~30 m
    assert float(heights.min()) >= 250.0 and float(heights.max()) <= 300.0
    # uphill towards the north (and a little east): a south-south-west facing slope
    local = hill.local(float(np.mean(lats)), float(np.mean(lons)))
    gn, ge = local.gradient(0.0, 0.0)
    assert gn > 0.0 and ge > 0.0 and gn > 3.0 * ge
    assert 10.0 < math.degrees(local.slope_rad(0.0, 0.0)) < 20.0
    assert local.height_m(20.0, 0.0) > local.height_m(-20.0, 0.0)
    # the map extends ~300 m beyond the parcel, and ends there
    north_edge = hill.height_amsl_m(PARCEL_F_LAT_DEG[1] + 280.0 / 111_000.0, lons[0])
    assert math.isfinite(north_edge)
    with pytest.raises(TerrainError):
        hill.height_amsl_m(PARCEL_F_LAT_DEG[1] + 400.0 / 111_000.0, lons[0])


def test_hillside_written_as_a_geotiff_reads_back(tmp_path: Path) -> None:
    hill = parcel_f_hillside(margin_m=60.0)
    path = hill.to_geotiff(tmp_path / "dem.tif", cell_m=2.0, crs=UTM32N)
    dem = GeoTiffTerrain.open(path)
    assert dem.crs.to_epsg() == 32632
    for lat in np.linspace(*PARCEL_F_LAT_DEG, 5):
        for lon in np.linspace(*PARCEL_F_LON_DEG, 5):
            # bilinear on a 2 m grid of a gently curved surface, stored as float32
            assert dem.height_amsl_m(lat, lon) == pytest.approx(
                hill.height_amsl_m(lat, lon), abs=2e-3
            )


def test_local_terrain_looks_up_the_ground_at_the_frames_lat_lon() -> None:
    """A local point's ground is the DEM's at the lat/lon that mission_io.geo's frame gives it
    (the frame every SITL conversion uses), 3 km out as at home."""
    # a curved hill in a transverse Mercator CRS about a point near Parcel F
    tmerc = CRS.from_proj4("+proj=tmerc +lat_0=44.6 +lon_0=7.9 +k=0.9996 +ellps=WGS84")
    terrain = QuadraticTerrain(tmerc, (-6000.0, -6000.0, 6000.0, 6000.0), 250.0, 0.1, -0.3,
                               1e-4, 0.0, -2e-4)
    lat, lon = 44.61535, 7.9253
    local = terrain.local(lat, lon, 270.0)
    assert local.frame == LocalFrame(lat, lon, 270.0)
    for n, e in [(0.0, 0.0), (2500.0, -1500.0), (-3000.0, 3100.0)]:
        point_lat, point_lon = local.frame.to_geodetic(n, e)
        assert local.height_m(n, e) == pytest.approx(
            terrain.height_amsl_m(point_lat, point_lon), abs=1e-6)
        assert local.ground_down_m(n, e) == pytest.approx(
            270.0 - terrain.height_amsl_m(point_lat, point_lon), abs=1e-6)


def test_local_gradient_of_a_utm_dem_matches_finite_differences(tmp_path: Path) -> None:
    heights, transform = plane_raster(200, 200, gx=0.1, gy=-0.3)
    heights = heights + 0.002 * (np.arange(200)[:, None] - 100.0) ** 2  # some curvature
    terrain = GeoTiffTerrain.open(write_geotiff(tmp_path / "d.tif", heights, transform, UTM32N))
    to_geo = Transformer.from_crs(UTM32N, "EPSG:4326", always_xy=True)
    lon, lat = to_geo.transform(WEST + 200.0, NORTH - 200.0)
    local = terrain.local(lat, lon)
    assert local.frame.origin_alt_m == pytest.approx(local.height_m(0.0, 0.0))
    assert local.ground_down_m(0.0, 0.0) == pytest.approx(0.0, abs=1e-6)
    for n, e in [(0.0, 0.0), (37.0, -81.0), (-120.0, 95.0)]:
        gn, ge = local.gradient(n, e)
        step = 0.05
        fd_n = (local.height_m(n + step, e) - local.height_m(n - step, e)) / (2 * step)
        fd_e = (local.height_m(n, e + step) - local.height_m(n, e - step)) / (2 * step)
        assert (gn, ge) == pytest.approx((fd_n, fd_e), abs=1e-4)
        normal = local.normal_ned(n, e)
        assert math.fsum(c * c for c in normal) == pytest.approx(1.0)
        assert normal[2] < 0.0  # points up


def test_steady_wind_direction_convention() -> None:
    rng = np.random.default_rng(0)
    calm_turbulence = (0.0, 0.0, 0.0)
    from_north = Wind(WindParams(speed_m_s=5.0, from_deg=0.0, sigma_m_s=calm_turbulence), rng)
    wn, we, wd = from_north.sample(0.0, 0.1, (0.0, 0.0, -50.0), 12.0)
    assert wn == pytest.approx(-5.0) and we == pytest.approx(0.0, abs=1e-12) and wd == 0.0
    from_west = Wind(WindParams(speed_m_s=3.0, from_deg=270.0, sigma_m_s=calm_turbulence), rng)
    wn, we, _ = from_west.sample(0.0, 0.1, (0.0, 0.0, -50.0), 12.0)
    assert we == pytest.approx(3.0) and wn == pytest.approx(0.0, abs=1e-12)


def test_dryden_is_deterministic_per_seed() -> None:
    def series(seed: int) -> list[tuple[float, float, float]]:
        wind = Wind(WindParams(speed_m_s=6.0, from_deg=200.0), np.random.default_rng(seed))
        return [wind.sample(0.01 * k, 0.01, (0.0, 0.0, -30.0), 13.0) for k in range(500)]

    assert series(42) == series(42)  # bit for bit
    assert series(42) != series(43)


def test_dryden_low_altitude_scales() -> None:
    # at the model's top (1000 ft) the MIL-F-8785C forms give L_u = h, sigma_u = sigma_w
    top = dryden_low_altitude(1000.0 * 0.3048, 10.0)
    assert top.length_u_m == pytest.approx(304.8)
    assert top.length_v_m == pytest.approx(152.4) and top.length_w_m == pytest.approx(152.4)
    assert top.sigma_u_m_s == pytest.approx(1.0) and top.sigma_w_m_s == pytest.approx(1.0)
    # below 10 ft the height is clamped; the horizontal intensities exceed the vertical one
    assert dryden_low_altitude(0.5, 10.0) == dryden_low_altitude(10.0 * 0.3048, 10.0)
    low = dryden_low_altitude(10.0, 10.0)
    assert low.sigma_u_m_s > low.sigma_w_m_s and low.length_u_m < top.length_u_m


def test_dryden_intensity_and_correlation_over_a_long_run() -> None:
    dt, airspeed, height = 0.25, 12.0, 10.0
    wind = Wind(WindParams(speed_m_s=8.0, from_deg=90.0), np.random.default_rng(11))
    samples = np.array(
        [wind.sample(k * dt, dt, (0.0, 0.0, -height), airspeed) for k in range(80_000)]
    )
    scales = wind.scales(height)
    # wind from the east: u (along-wind) is -east... i.e. towards the west; v is north
    along = -(samples[:, 1] - (-8.0))
    cross = -samples[:, 0]
    vertical = samples[:, 2]
    assert np.std(along) == pytest.approx(scales.sigma_u_m_s, rel=0.1)
    assert np.std(cross) == pytest.approx(scales.sigma_v_m_s, rel=0.1)
    assert np.std(vertical) == pytest.approx(scales.sigma_w_m_s, rel=0.1)
    assert abs(np.mean(along)) < 0.1 and abs(np.mean(vertical)) < 0.05

    def autocorr(sig: np.ndarray, lag: int) -> float:
        sig = sig - sig.mean()
        return float(np.mean(sig[:-lag] * sig[lag:]) / np.var(sig))

    # u: exponential correlation exp(-V tau / L_u)
    lag = 4
    assert autocorr(along, lag) == pytest.approx(
        math.exp(-airspeed * lag * dt / scales.length_u_m), abs=0.03
    )
    # v: Dryden lateral correlation (1 - tau / (2 T)) exp(-tau / T), T = 2 L_v / V
    period = 2.0 * scales.length_v_m / airspeed
    lag = round(period / dt)
    tau = lag * dt
    expected = (1.0 - tau / (2.0 * period)) * math.exp(-tau / period)
    assert autocorr(cross, lag) == pytest.approx(expected, abs=0.03)


def test_paper_case_turbulence_has_a_fixed_direction() -> None:
    params = WindParams.paper_case(from_deg=300.0, amplitude_m_s=1.0)
    wind = Wind(params, np.random.default_rng(5))
    samples = np.array(
        [wind.sample(0.1 * k, 0.1, (0.0, 0.0, -150.0), 12.0) for k in range(20_000)]
    )
    axis = np.array([math.cos(math.radians(120.0)), math.sin(math.radians(120.0))])
    along = samples[:, :2] @ axis
    across = samples[:, :2] @ np.array([-axis[1], axis[0]])
    assert np.max(np.abs(across)) < 1e-12 and np.max(np.abs(samples[:, 2])) == 0.0
    assert np.std(along) == pytest.approx(0.5, rel=0.2)
    assert np.mean(np.abs(along) < 1.0) > 0.9  # "about 1 m/s in amplitude"


def test_ground_contact_on_a_slope() -> None:
    frame = LocalFrame(44.6153, 7.9253, 270.0)
    # a plane rising 25 % to the north, in the frame's own CRS
    plane = QuadraticTerrain(frame.crs, (-500.0, -500.0, 500.0, 500.0), 270.0, grad_y=0.25)
    local = plane.local(44.6153, 7.9253, 270.0)
    quad = GroundContact(local, GroundContactParams.multirotor())
    wing = GroundContact(local, GroundContactParams.fixed_wing())
    airborne = quad.check((0.0, 0.0, -5.0), (0.0, 0.0, 3.0))
    assert airborne.state is ContactState.AIRBORNE
    assert airborne.height_agl_m == pytest.approx(5.0)
    # 10 m north the ground is 2.5 m higher: down = -2.5 is on the surface
    soft = quad.check((10.0, 0.0, -2.5), (0.0, 0.0, 0.5))
    assert soft.state is ContactState.TOUCHING and soft.message == "Touchdown"
    hard = quad.check((10.0, 0.0, -2.5), (0.0, 0.0, 4.0))
    assert hard.state is ContactState.CRASHED
    assert hard.message.startswith("CRASH") and len(hard.message) <= 50
    # level flight north into the rising ground at 12 m/s: 12 * 0.25 / sqrt(1.0625) into it
    into_hill = wing.check((0.0, 0.0, 0.0), (12.0, 0.0, 0.0))
    assert into_hill.impact_speed_m_s == pytest.approx(12.0 * 0.25 / math.sqrt(1.0625))
    assert into_hill.state is ContactState.CRASHED
    # the same speed downhill along the surface: a belly slide, not a crash
    slide = (-12.0 / math.sqrt(1.0625), 0.0, 3.0 / math.sqrt(1.0625))
    assert wing.check((0.0, 0.0, 0.0), slide).state is ContactState.TOUCHING
    assert quad.check((0.0, 0.0, 0.0), slide).state is ContactState.CRASHED
    deep = quad.check((0.0, 0.0, 2.0), (0.0, 0.0, 0.0))
    assert deep.state is ContactState.CRASHED and "below terrain" in deep.message


def test_rover_ground_pose_on_a_slope() -> None:
    frame = LocalFrame(44.6153, 7.9253, 270.0)
    plane = QuadraticTerrain(frame.crs, (-500.0, -500.0, 500.0, 500.0), 270.0, grad_y=0.25)
    local = plane.local(44.6153, 7.9253, 270.0)
    north = rover_ground_pose(local, 10.0, 0.0, 0.0)
    assert north.down_m == pytest.approx(-2.5)
    assert north.pitch_rad == pytest.approx(math.atan(0.25))  # nose up, climbing
    assert north.roll_rad == pytest.approx(0.0, abs=1e-9)
    east = rover_ground_pose(local, 0.0, 0.0, math.pi / 2)
    assert east.pitch_rad == pytest.approx(0.0, abs=1e-9)
    assert east.roll_rad == pytest.approx(math.atan(0.25))  # uphill on its left: rolled right
    assert east.slope_rad == pytest.approx(math.atan(0.25))
