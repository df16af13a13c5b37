"""The tiled map build (`companion.mapping.estate`, Dask) against the single build on the
same cloud: rows within 0.02 m (mean distance between the axes) and 1 % in length, the same
DEM where there are points, the same files.

The estate (local metres, 80 points/m^2, ~1.2 M points) is two fields with a 60 m gap, tiles
of 30 m (overlap 15 m), on a LocalCluster of 2 workers (threads: a process cluster costs
~5 s more to start here, and its memory per worker is the benchmark's business):

- block A: 7 north-south rows 66 m long (each crosses 4 tiles: longer than a tile), the
  middle one exactly on the tile border x = 0;
- block C: 8 rows at azimuth 60 deg, crossing tile corners obliquely;
- block B: 8 east-west rows starting exactly on the tile border x = 90;
- the gap: tiles with no point at all, and tiles with points only in their overlap.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
from numpy.typing import NDArray
from scipy import ndimage

from companion.mapping import synth
from companion.mapping.cloud_io import write_las
from companion.mapping.cluster import ClusterSettings
from companion.mapping.estate import WORK_DIR, build_estate
from companion.mapping.lines import point_to_polyline_m, resample
from companion.mapping.pipeline import MapResult, MapSettings, map_file, write_map
from companion.mapping.synth import BlockLayout, VineyardLayout
from companion.mapping.tiles import TileSettings

DENSITY = 80.0
TILE_M = 30.0
SETTINGS = MapSettings(pictures=False)
Axis = NDArray[np.float64]


def two_fields(density: float, seed: int) -> list[synth.Synthetic]:
    """The estate of the module docstring, as two synthetic clouds (local metres)."""
    kw: dict[str, Any] = {"headland_m": 5.0, "side_margin_m": 2.5}
    a = BlockLayout(n_rows=7, azimuth_deg=0.0, length_first_m=66.0, length_last_m=66.0, **kw)
    c = BlockLayout(n_rows=8, azimuth_deg=60.0, centre_east_m=-45.0, length_first_m=40.0,
                    length_last_m=44.0, **kw)
    # 40 plants of 0.9 m from x = 108 - 18 = 90
    b = BlockLayout(n_rows=8, azimuth_deg=90.0, centre_east_m=108.0, centre_north_m=15.0,
                    length_first_m=36.0, length_last_m=36.0, **kw)
    west = VineyardLayout(blocks=(a, c), extent_m=(-80.0, -45.0, 14.9, 45.0), name="west")
    east = VineyardLayout(blocks=(b,), extent_m=(75.1, -45.0, 140.0, 45.0), name="east")
    settings = synth.SynthSettings(density_per_m2=density, crs="local")
    rngs = np.random.default_rng(seed).spawn(2)
    return [synth.generate(layout, settings, rng)
            for layout, rng in zip((west, east), rngs, strict=True)]


@pytest.fixture(scope="module")
def fields() -> list[synth.Synthetic]:
    return two_fields(DENSITY, 2)


@pytest.fixture(scope="module")
def cloud(fields: list[synth.Synthetic], tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("estate") / "fields.laz"
    write_las(path, [f.cloud.absolute(f.cloud.xyz) for f in fields], None)
    return path


@pytest.fixture(scope="module")
def single(cloud: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[MapResult, Path]:
    out = tmp_path_factory.mktemp("single")
    result = map_file(cloud, SETTINGS)
    write_map(result, out)
    return result, out


@pytest.fixture(scope="module")
def tiled(cloud: Path, tmp_path_factory: pytest.TempPathFactory
          ) -> tuple[MapResult, dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("tiled")
    result, report = build_estate(cloud, out, SETTINGS, TileSettings(tile_m=TILE_M),
                                  ClusterSettings(workers=2, processes=False))
    return result, report, out


def _axes(result: MapResult) -> list[Axis]:
    return [r.axis + np.asarray(result.origin[:2]) for r in result.detection.rows]


def _distance(a: Axis, b: Axis) -> float:
    """Mean distance between two axes, each sampled every 0.5 m, the larger way round."""
    return max(float(point_to_polyline_m(resample(a, 0.5), b).mean()),
               float(point_to_polyline_m(resample(b, 0.5), a).mean()))


def _pairs(single: MapResult, tiled: MapResult) -> list[tuple[int, int, float]]:
    """(single row, tiled row, distance) for each single row and its nearest tiled row."""
    a, b = _axes(single), _axes(tiled)
    out = []
    for i, axis in enumerate(a):
        j = min(range(len(b)), key=lambda k: _distance(axis, b[k]))
        out.append((i, j, _distance(axis, b[j])))
    return out


def test_single_build_finds_the_truth(single: tuple[MapResult, Path],
                                      fields: list[synth.Synthetic]) -> None:
    """The reference itself: every planted row, none invented (else the comparison below
    would compare with a wrong map)."""
    truth = [np.asarray(r.axis) for f in fields for r in f.truth.rows]
    rows = _axes(single[0])
    assert len(rows) == len(truth) == 23
    for axis in rows:
        assert min(_distance(axis, t) for t in truth) < 0.1


def test_tiled_rows_equal_the_single_builds(single: tuple[MapResult, Path],
                                            tiled: tuple[MapResult, dict[str, Any], Path]
                                            ) -> None:
    s, t = single[0], tiled[0]
    assert len(t.detection.rows) == len(s.detection.rows)
    pairs = _pairs(s, t)
    assert len({j for _, j, _ in pairs}) == len(pairs)  # one to one
    for i, j, distance in pairs:
        assert distance <= 0.02, (i, j, distance)
        length_s = s.detection.rows[i].length_m
        length_t = t.detection.rows[j].length_m
        assert abs(length_t - length_s) <= 0.01 * length_s, (i, j, length_s, length_t)
    # the parcels: one per direction, as the single build groups them
    def parcels(r: MapResult) -> list[tuple[int, float, float]]:
        return sorted((len(p.rows), p.frame.azimuth_deg % 180.0, p.spacing_m)
                      for p in r.detection.parcels)
    for (n_s, az_s, sp_s), (n_t, az_t, sp_t) in zip(parcels(s), parcels(t), strict=True):
        assert n_s == n_t
        assert min(abs(az_s - az_t), 180.0 - abs(az_s - az_t)) < 0.2
        assert sp_t == pytest.approx(sp_s, abs=0.02)


def _row_near(result: MapResult, x: float, y: float) -> int:
    axes = _axes(result)
    return min(range(len(axes)),
               key=lambda k: float(point_to_polyline_m(np.array([[x, y]]), axes[k])[0]))


def test_a_row_on_a_tile_border_is_one_row_from_both_tiles(
        single: tuple[MapResult, Path], tiled: tuple[MapResult, dict[str, Any], Path]
) -> None:
    s, t, report = single[0], tiled[0], tiled[1]
    k = _row_near(t, 0.0, 0.0)
    axis = _axes(t)[k]
    assert np.abs(axis[:, 0]).max() < 0.1  # along x = 0, the border of tiles -1 and 0
    tiles = {tuple(key) for key in report["tiles"]["tiles_of_row"][str(k)]}
    assert {i for i, _ in tiles} == {-1, 0}
    assert _distance(axis, _axes(s)[_row_near(s, 0.0, 0.0)]) <= 0.02
    # one row, not two half rows nor a row per tile
    assert sum(1 for a in _axes(t) if np.abs(a[:, 0]).max() < 1.0) == 1


def test_a_row_longer_than_a_tile_is_stitched_over_4_tiles(
        single: tuple[MapResult, Path], tiled: tuple[MapResult, dict[str, Any], Path]
) -> None:
    s, t, report = single[0], tiled[0], tiled[1]
    k = _row_near(t, 5.0, 0.0)  # block A's rows: y -33 .. 33 (tiles j = -2 .. 1)
    assert t.detection.rows[k].length_m > 2 * TILE_M
    tiles = {tuple(key) for key in report["tiles"]["tiles_of_row"][str(k)]}
    assert {j for _, j in tiles} == {-2, -1, 0, 1}
    assert report["tiles"]["most_tiles_per_row"] >= 4
    length_s = s.detection.rows[_row_near(s, 5.0, 0.0)].length_m
    assert t.detection.rows[k].length_m == pytest.approx(length_s, rel=0.01)


def test_rows_ending_on_a_tile_border(single: tuple[MapResult, Path],
                                      tiled: tuple[MapResult, dict[str, Any], Path]) -> None:
    """Block B's canopy starts at x = 90, the border of tiles 2 and 3."""
    s, t = single[0], tiled[0]
    for result in (s, t):
        b_rows = [a for a in _axes(result) if a[:, 0].min() > 80.0]
        assert len(b_rows) == 8
        for axis in b_rows:
            assert axis[:, 0].min() == pytest.approx(90.0, abs=0.3)
            assert axis[:, 0].max() == pytest.approx(126.0, abs=0.3)


def test_tiles_without_points_and_the_dem(single: tuple[MapResult, Path],
                                          tiled: tuple[MapResult, dict[str, Any], Path]
                                          ) -> None:
    report = tiled[1]
    assert report["tiles"]["without_points"] >= 3  # x 30..60: no point within 15 m
    assert report["tiles"]["with_points"] > report["tiles"]["with_core_points"]
    with rasterio.open(single[1] / "dem.tif") as a, rasterio.open(tiled[2] / "dem.tif") as b:
        assert a.transform == b.transform and a.shape == b.shape
        ha, hb = a.read(1), b.read(1)
        nodata = a.nodata
    valid = ha != nodata
    assert np.array_equal(valid, hb != nodata)  # the gap is nodata in both
    col = int((45.0 - a.transform.c) / a.transform.a)
    assert not valid[:, col].any()
    # The same more than 2 m inside the data. At the data's edge the ground filter's windows
    # reach into the empty cells, which the single build fills across the gap from the other
    # field and a tile does not: there (the cells beside the data, extrapolated, included)
    # they may differ by up to ~0.1 m.
    inner = ndimage.binary_erosion(valid, iterations=4, border_value=1)
    assert float(np.abs(ha - hb)[inner].max()) < 0.005
    assert float(np.abs(ha - hb)[valid].max()) < 0.2


def test_the_same_files_occupancy_and_corridors(
        single: tuple[MapResult, Path], tiled: tuple[MapResult, dict[str, Any], Path]
) -> None:
    s, t = single[0], tiled[0]

    def files(root: Path) -> set[str]:
        return {str(p.relative_to(root)) for p in root.rglob("*")}

    assert files(tiled[2]) == files(single[1])
    assert not (tiled[2] / WORK_DIR).exists()  # the spilled tiles are gone
    assert len(t.meshes) == len(s.meshes) == 23
    assert len(t.corridors) == len(s.corridors)
    assert len(t.occupancy.virtual) == len(s.occupancy.virtual)
    assert len(t.occupancy.headlands) == len(s.occupancy.headlands)
    cs, ct = s.occupancy.value_counts(), t.occupancy.value_counts()
    for name in ("row", "free", "outside"):
        assert ct[name] == pytest.approx(cs[name], rel=0.03), name
    rs = json.loads((single[1] / "report.json").read_text())
    rt = json.loads((tiled[2] / "report.json").read_text())
    assert rt["points_in"] == rs["points_in"]
    assert rt["mesh_containment"] == pytest.approx(rs["mesh_containment"], abs=0.01)
    assert rt["mesh_volume_m3"] == pytest.approx(rs["mesh_volume_m3"], rel=0.03)
    assert rt["canopy"]["canopy_band"] == pytest.approx(rs["canopy"]["canopy_band"],
                                                        rel=0.005)


def test_the_report_says_tiles_workers_and_stage_times(
        tiled: tuple[MapResult, dict[str, Any], Path]) -> None:
    report = json.loads((tiled[2] / "report.json").read_text())
    tiles = report["tiles"]
    assert tiles["tile_m"] == TILE_M and tiles["overlap_m"] == 15.0
    # every point stored once in its core and again in up to 3 neighbours' overlaps
    assert report["points_in"] < tiles["points_stored"] <= 4 * report["points_in"]
    workers = report["workers"]
    assert workers["scheduler"] == "local" and workers["count"] == 2
    for worker in workers["per_worker"].values():
        assert worker["peak_rss_mb"] > 0.0
    # the peak per stage (each worker's high-water mark reset after every stage): the
    # workers' peak is the largest of them
    by_stage = workers["peak_rss_mb_by_stage"]
    assert set(by_stage) == {"split", "tile_dems", "tile_rows", "row_points", "meshes"}
    assert max(by_stage.values()) == pytest.approx(workers["peak_rss_mb_max"])
    for stage in ("split", "tile_dems", "tile_rows", "stitch", "row_points", "meshes",
                  "occupancy", "corridors", "write"):
        assert stage in report["timings_s"], stage
    for stage in ("split", "tile_dems", "tile_rows", "row_points", "meshes"):
        assert report["task_cpu_s"][stage] > 0.0, stage
        assert report["tasks"][stage] >= 1
    assert report["tasks"]["tile_dems"] == tiles["with_points"]
