"""The tiled build's parts: cutting a cloud file into pieces, points into tiles (cores and
overlaps), the estate grid into tile windows, and rows found per tile stitched back."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.mapping.cloud_io import (
    plan_pieces,
    read_cloud,
    read_piece,
    write_las,
    write_ply,
    write_xyz,
)
from companion.mapping.dem import Grid
from companion.mapping.stitch import RowPiece, stitch_rows
from companion.mapping.tiles import (
    TileKey,
    TileSettings,
    core_rect,
    extended_rect,
    grid_windows,
    load_tile,
    split_points,
    write_parts,
)

TILE_M = 30.0
OVERLAP_M = 15.0


def _points(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(-100.0, 100.0, n) + 500_000.0,
                           rng.uniform(-70.0, 70.0, n) + 4_900_000.0,
                           rng.uniform(250.0, 300.0, n)])
    # points exactly on tile borders and on overlap edges
    xyz[:40, 0] = 500_010.0 + np.repeat([0.0, 20.0, 5.0, 35.0], 10)  # 500010 = 16667 x 30
    xyz[40:80, 1] = 4_900_020.0 + np.repeat([0.0, 15.0, -15.0, 30.0], 10)
    return xyz


def test_every_point_is_in_one_core_and_in_each_extended_region_it_lies_in() -> None:
    xyz = _points(20_000, 1)
    xyz[:, 2] = np.arange(len(xyz))
    split = split_points(xyz, TILE_M, OVERLAP_M)
    seen_core = np.zeros(len(xyz), int)
    seen_any: dict[TileKey, int] = {}
    for key, (rel, n_core) in split.items():
        ids = rel[:, 2].astype(np.int64)  # z carries the point's index (exact in float32)
        absolute = rel[:, :2].astype(np.float64) + np.array([key[0], key[1]]) * TILE_M
        assert np.allclose(absolute, xyz[ids, :2], atol=1e-5)
        seen_core[ids[:n_core]] += 1
        seen_any[key] = len(ids)
        x0, y0, x1, y1 = core_rect(key, TILE_M)
        core = xyz[ids[:n_core]]
        assert ((core[:, 0] >= x0) & (core[:, 0] < x1)
                & (core[:, 1] >= y0) & (core[:, 1] < y1)).all()
    assert (seen_core == 1).all()
    for key, count in seen_any.items():
        ex0, ey0, ex1, ey1 = extended_rect(key, TILE_M, OVERLAP_M)
        inside = ((xyz[:, 0] >= ex0) & (xyz[:, 0] < ex1)
                  & (xyz[:, 1] >= ey0) & (xyz[:, 1] < ey1))
        assert count == int(inside.sum()), key


def test_spilled_tiles_load_back_relative_to_the_origin(tmp_path: Path) -> None:
    xyz = _points(5_000, 2)
    origin = (499_900.0, 4_899_900.0, 0.0)
    parts: dict[TileKey, list] = {}
    for k, chunk in enumerate(np.array_split(xyz, 3)):
        for key, part in write_parts(tmp_path, f"c{k}", split_points(chunk, TILE_M,
                                                                       OVERLAP_M)).items():
            parts.setdefault(key, []).append(part)
    total_core = 0
    for key, ps in parts.items():
        pts, core = load_tile(ps, key, TILE_M, origin)
        assert pts.dtype == np.float32 and len(pts) == len(core)
        absolute = pts[core].astype(np.float64) + origin
        x0, y0, x1, y1 = core_rect(key, TILE_M)
        assert ((absolute[:, 0] > x0 - 1e-3) & (absolute[:, 0] < x1 + 1e-3)).all()
        assert ((absolute[:, 1] > y0 - 1e-3) & (absolute[:, 1] < y1 + 1e-3)).all()
        total_core += int(core.sum())
    assert total_core == len(xyz)


def test_tile_cores_partition_the_estate_grid() -> None:
    origin = (499_900.0, 4_899_900.0, 0.0)
    grid = Grid.covering(0.3, 1.1, 197.2, 139.9, 0.5)
    i0 = math.floor((origin[0] + grid.x0) / TILE_M)
    j0 = math.floor((origin[1] + grid.y0) / TILE_M)
    keys = [(i, j) for i in range(i0, i0 + 8) for j in range(j0, j0 + 6)]
    windows = grid_windows(grid, origin, keys, TILE_M, OVERLAP_M)
    owners = np.zeros(grid.shape, int)
    for key, w in windows.items():
        owners[w.core] += 1
        assert w.ix0 <= w.cx0 <= w.cx1 <= w.ix1 and w.iy0 <= w.cy0 <= w.cy1 <= w.iy1
        xs, _ = w.grid(grid).centres()
        ex0, _, ex1, _ = extended_rect(key, TILE_M, OVERLAP_M)
        assert xs.min() + origin[0] >= ex0 and xs.max() + origin[0] < ex1
    assert (owners == 1).all()


def test_bad_tile_settings() -> None:
    for tile_m in (0.0, -5.0, math.nan, math.inf, 10.0):
        with pytest.raises(ValueError, match="tile"):
            TileSettings(tile_m=tile_m)


# --------------------------------------------------------------------------------------------
# Stitching


def _pieces_of(line: np.ndarray, angle: float, spacing: float) -> list[RowPiece]:
    """A row (vertices every 1 m) as the tiles whose extended regions it crosses see it."""
    pieces = []
    keys = {(math.floor(x / TILE_M) + di, math.floor(y / TILE_M) + dj)
            for x, y in line for di in (-1, 0, 1) for dj in (-1, 0, 1)}
    for key in sorted(keys):
        ex0, ey0, ex1, ey1 = extended_rect(key, TILE_M, OVERLAP_M)
        inside = ((line[:, 0] >= ex0) & (line[:, 0] < ex1)
                  & (line[:, 1] >= ey0) & (line[:, 1] < ey1))
        if inside.sum() >= 10:
            pieces.append(RowPiece(key, angle, line[inside], spacing))
    return pieces


def _rects(pieces: list[RowPiece]) -> tuple[dict, dict]:
    keys = {p.tile for p in pieces}
    return ({k: core_rect(k, TILE_M) for k in keys},
            {k: extended_rect(k, TILE_M, OVERLAP_M) for k in keys})


def test_rows_over_several_tiles_are_stitched_and_neighbours_kept_apart() -> None:
    x = np.arange(-70.0, 70.5, 1.0)
    rng = np.random.default_rng(3)
    rows = [np.column_stack([x, 0.3 + k * 2.5 + rng.normal(0.0, 0.01, len(x))])
            for k in range(3)]
    # another parcel: rows at 60 deg, 2.2 m apart
    t = np.arange(0.0, 40.5, 1.0)
    d = np.array([math.cos(math.radians(60.0)), math.sin(math.radians(60.0))])
    n = np.array([-d[1], d[0]])
    other = [np.array([50.0, -60.0]) + np.outer(t, d) + k * 2.2 * n for k in range(2)]
    pieces = [p for r in rows for p in _pieces_of(r, 0.0, 2.5)]
    pieces += [p for r in other for p in _pieces_of(r, math.radians(60.0), 2.2)]
    assert len({p.tile for p in pieces}) >= 6
    cores, extents = _rects(pieces)
    stitched = stitch_rows(pieces, cores, extents)
    assert [len(p.rows) for p in stitched.parcels] == [3, 2]  # by total length
    first, second = stitched.parcels
    for row, truth in zip(first.rows, rows, strict=True):
        assert row.length_m == pytest.approx(140.0, abs=0.2)
        assert np.allclose(row.start, truth[0], atol=0.05)
        assert np.allclose(row.end, truth[-1], atol=0.05)
        assert len(stitched.tiles_of_row[row.index]) >= 5  # 140 m over 30 m tiles
    assert first.spacing_m == 2.5 and second.spacing_m == 2.2
    for row in second.rows:
        assert row.length_m == pytest.approx(40.0, abs=0.1)
    assert [r.index for p in stitched.parcels for r in p.rows] == list(range(5))


def test_a_cut_end_loses_to_the_tile_that_sees_the_end() -> None:
    """A row ending at x = 44.2, 0.8 m inside tile 0's extended edge (x = 45): tile 0 finds
    an end that is cut (its data stops there), here 0.75 m too far; tile 1 sees the end with
    14 m around it. The row's end is tile 1's."""
    y = 10.0
    tile0 = np.column_stack([np.linspace(-20.0, 44.95, 66), np.full(66, y)])
    tile1 = np.column_stack([np.linspace(15.2, 44.2, 30), np.full(30, y)])
    before = np.column_stack([np.linspace(-20.0, 14.0, 35), np.full(35, y)])
    pieces = [RowPiece((0, 0), 0.0, tile0, 2.5), RowPiece((1, 0), 0.0, tile1, 2.5),
              RowPiece((-1, 0), 0.0, before, 2.5)]
    cores, extents = _rects(pieces)
    (parcel,) = stitch_rows(pieces, cores, extents).parcels
    (row,) = parcel.rows
    assert row.end[0] == pytest.approx(44.2)
    assert row.start[0] == pytest.approx(-20.0)
    assert row.length_m == pytest.approx(64.2)


# --------------------------------------------------------------------------------------------
# Reading a file in pieces


@pytest.mark.parametrize("suffix", [".laz", ".las", ".ply"])
def test_pieces_read_the_whole_file_once(tmp_path: Path, suffix: str) -> None:
    xyz = _points(25_001, 4)
    path = tmp_path / f"cloud{suffix}"
    if suffix == ".ply":
        write_ply(path, [xyz], len(xyz), None)
    else:
        write_las(path, [xyz[:12_000], xyz[12_000:]], None)
    plan = plan_pieces(path, None, 4_000)
    assert len(plan.pieces) == 7 and plan.count == len(xyz)
    got = np.vstack([c for k in range(len(plan.pieces)) for c in read_piece(plan, k, 1_500)])
    whole = read_cloud(path)
    assert np.allclose(got, whole.absolute(whole.xyz), atol=2e-3)


def test_a_text_cloud_is_one_sequential_piece(tmp_path: Path) -> None:
    xyz = _points(3_000, 5)
    path = tmp_path / "cloud.xyz"
    write_xyz(path, [xyz])
    plan = plan_pieces(path, None, 1_000)
    assert plan.pieces == ((0, -1),)
    got = np.vstack(list(read_piece(plan, 0, 700)))
    assert np.allclose(got, xyz, atol=1e-3)
