"""mission_io.terrain: the Parcel F hillside and the GeoTIFF reader, which the simulator uses as
its own terrain (one definition; sitl.environment wraps them), and the hillside agrees with the
map synthesiser's copy of the formula."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer

from companion.mapping import synth
from mission_io.errors import MissionFileError, TerrainError
from mission_io.terrain import GeoTiffTerrain, ParcelFHillside, open_terrain
from sitl.environment import GeoTiffTerrain as SitlGeoTiff
from sitl.environment import parcel_f_hillside
from sitl.errors import TerrainError as SitlTerrainError


def _points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    # the parcel and ~250 m around it (inside the 300 m margin of both)
    return rng.uniform(44.6128, 44.6179, n), rng.uniform(7.9215, 7.9291, n)


def test_the_sitl_flies_over_this_hillside() -> None:
    """One definition: the simulator's built-in terrain is this class, answering the same
    heights (bit for bit) with the gradient of the formula, and its own error family."""
    ours = ParcelFHillside()
    theirs = parcel_f_hillside()
    assert isinstance(theirs.planning, ParcelFHillside)
    assert theirs.bounds_xy == ours.bounds_xy and theirs.crs == ours.crs
    lat, lon = _points(200, 1)
    expected = np.array([theirs.height_amsl_m(a, b) for a, b in zip(lat, lon, strict=True)])
    np.testing.assert_array_equal(ours.heights_m(lat, lon), expected)
    x, y = 40.0, -25.0
    h, gx, gy = theirs.height_and_gradient_xy(x, y)
    assert h == pytest.approx(270.0 + 0.07 * x + 0.25 * y - 0.5e-4 * (x * x + y * y), abs=1e-12)
    step = 1e-3
    assert gx == pytest.approx(float(np.diff(ours.height_xy_m([x - step, x + step], y))[0])
                               / (2 * step), abs=1e-9)
    assert gy == pytest.approx(float(np.diff(ours.height_xy_m(x, [y - step, y + step]))[0])
                               / (2 * step), abs=1e-9)
    with pytest.raises(SitlTerrainError, match="outside the parcel-f terrain"):
        theirs.height_and_gradient_xy(5000.0, 0.0)


def test_hillside_agrees_with_the_map_synthesiser() -> None:
    lat, lon = _points(200, 2)
    x, y = Transformer.from_crs("EPSG:4326", synth.parcel_f_frame(),
                                always_xy=True).transform(lon, lat)
    np.testing.assert_allclose(ParcelFHillside().heights_m(lat, lon),
                               synth.parcel_f_ground_m(np.asarray(x), np.asarray(y)),
                               atol=1e-6, rtol=0)


def test_hillside_refuses_points_beyond_its_margin() -> None:
    hill = ParcelFHillside()
    assert hill.height_m(44.61535, 7.9253) == pytest.approx(270.0, abs=0.01)
    with pytest.raises(TerrainError, match="outside the parcel-f terrain"):
        hill.heights_m([44.61535, 44.6300], [7.9253, 7.9253])  # the second is 1.6 km north
    with pytest.raises(SitlTerrainError):  # the simulator agrees that it is off the map
        parcel_f_hillside().height_amsl_m(44.6300, 7.9253)


@pytest.mark.parametrize("crs", ["EPSG:32632", "EPSG:3035"])
def test_the_sitl_reads_a_geotiff_with_this_reader(tmp_path: Path, crs: str) -> None:
    path = parcel_f_hillside(margin_m=160.0).to_geotiff(tmp_path / "dem.tif", cell_m=7.0,
                                                        crs=crs)
    ours = GeoTiffTerrain.open(path)
    theirs = SitlGeoTiff.open(path)
    assert isinstance(theirs.dem, GeoTiffTerrain)  # the simulator wraps this reader
    assert ours.resolution_m == pytest.approx(7.0, rel=2e-3)
    rng = np.random.default_rng(3)
    lat = rng.uniform(44.6140, 44.6166, 300)
    lon = rng.uniform(7.9236, 7.9270, 300)
    expected = np.array([theirs.height_amsl_m(a, b) for a, b in zip(lat, lon, strict=True)])
    np.testing.assert_allclose(ours.heights_m(lat, lon), expected, atol=1e-9, rtol=0)
    # the scalar native query (the simulator's per-step one) is the vectorised one
    x, y = Transformer.from_crs("EPSG:4326", ours.crs, always_xy=True).transform(lon, lat)
    scalar = [ours.height_and_gradient_xy(float(a), float(b))[0] for a, b in zip(x, y,
                                                                                 strict=True)]
    np.testing.assert_allclose(scalar, ours.heights_xy(x, y), atol=1e-9, rtol=0)
    # a 7 m grid of a smooth hill: bilinear is within a few cm of the surface itself
    np.testing.assert_allclose(ours.heights_m(lat, lon), ParcelFHillside().heights_m(lat, lon),
                               atol=0.05)


def test_geotiff_outside_and_nodata(tmp_path: Path) -> None:
    from affine import Affine

    from sitl.environment import write_geotiff

    heights = np.full((10, 10), 100.0)
    heights[4, 4] = -9999.0
    path = tmp_path / "holes.tif"
    transform = Affine(10.0, 0.0, 420000.0, 0.0, -10.0, 4940000.0)
    write_geotiff(path, heights, transform, "EPSG:32632", nodata=-9999.0)
    dem = GeoTiffTerrain.open(path)
    to_geo = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True)
    lon, lat = to_geo.transform(420015.0, 4939985.0)  # inside, cell centres (1, 1)
    assert dem.height_m(lat, lon) == pytest.approx(100.0)
    lon, lat = to_geo.transform(420045.0, 4939955.0)  # next to the nodata cell
    with pytest.raises(TerrainError, match="nodata"):
        dem.height_m(lat, lon)
    lon, lat = to_geo.transform(420200.0, 4939985.0)
    with pytest.raises(TerrainError, match="outside the DEM"):
        dem.height_m(lat, lon)


def test_open_terrain_names_the_bad_file(tmp_path: Path) -> None:
    assert isinstance(open_terrain("parcel-f"), ParcelFHillside)
    with pytest.raises(MissionFileError, match="no such DEM"):
        open_terrain(str(tmp_path / "missing.tif"))
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a tiff")
    with pytest.raises(MissionFileError, match="cannot read the DEM"):
        open_terrain(str(junk))


def test_geographic_dem(tmp_path: Path) -> None:
    """A DEM in plain lon/lat degrees (EPSG:4326) works too; its cell size is told in metres."""
    from affine import Affine

    from sitl.environment import write_geotiff

    step = 0.0001  # ~7.9 m of longitude, ~11.1 m of latitude at 44.6 deg
    lons = 7.9220 + step * (np.arange(75) + 0.5)
    lats = 44.6175 - step * (np.arange(50) + 0.5)
    glon, glat = np.meshgrid(lons, lats)
    heights = ParcelFHillside().heights_m(glat, glon)
    path = write_geotiff(tmp_path / "geo.tif", heights, Affine(step, 0.0, 7.9220, 0.0, -step,
                                                               44.6175), "EPSG:4326")
    ours = GeoTiffTerrain.open(path)
    assert ours.resolution_m == pytest.approx(7.92, abs=0.05)
    theirs = SitlGeoTiff.open(path)
    lat, lon = _points(100, 4)
    lat = np.clip(lat, 44.6130, 44.6170)
    lon = np.clip(lon, 7.9225, 7.9290)
    expected = np.array([theirs.height_amsl_m(a, b) for a, b in zip(lat, lon, strict=True)])
    np.testing.assert_allclose(ours.heights_m(lat, lon), expected, atol=1e-9, rtol=0)
