"""A seeded synthetic vineyard point cloud, as structure from motion would give it, with its
ground truth: the embedded default input of the map builder.

The ground. `parcel_f_ground_m` is the Parcel F hillside (docs/paper.md: lat 44.6150-44.6157, lon
7.9244-7.9262, Barolo; ~30 m of height difference; ~270 m AMSL at the centre), an analytic
surface in the azimuthal equidistant frame about the parcel's centre (x east, y north, m):

    h = 270 + 0.07 x + 0.25 y - 0.5e-4 (x^2 + y^2)        [m AMSL]

a slope rising 25 % to the north and 7 % to the east with a gentle convex curvature. It is the
same surface, with the same frame, as the simulator's built-in terrain (`sitl.environment.
parcel_f_hillside`; a test checks that they agree), so a DEM built from this cloud and the
SITL's terrain describe one hill. `companion` does not import `sitl`: the numbers are written
here again, on purpose. Not a survey of the real site.

The vineyard. Blocks of parallel rows (`BlockLayout`): rows `spacing_m` apart along an
azimuth, lengths varying linearly across the block, optionally curved (a parabolic bow of
`sagitta_m`), plants every `plant_spacing_m` with a fraction missing (never the two at each
end, which hold the end posts). Each plant's canopy is a vertically shoot-positioned wall: a
box `plant_spacing_m` long, 2 x `half_width_m` wide, from `bottom_m` to `top_m` above the
ground at the row axis (per-plant uniform draws). Posts (2 m, every `post_every` plants and at
both row ends), a few trees outside the parcel, grass and outliers complete the scene.

The points. Positions are drawn uniformly over the cloud's extent at `density_per_m2` (the
paper's ~1500 points per m^2 of terrain) and then "seen" as SfM sees them: a point over a
canopy lands on its top (or, a few, inside it or on the ground below); a point on the ground
next to a canopy wall is, with probability `side_fraction`, hidden by the wall and seen on it
instead (oblique views); points over a tree crown land on the crown; the rest is ground, some
with grass on it. Foliage points lie within `leaf_depth_m` under the envelope surface, then
every point gets SfM noise. So the total count is density x extent area, and the canopy is
sampled on its top and both walls, as in real vineyard clouds.

The ground truth (`GroundTruth`): per row the axis polyline, end points, length, spacing to
the next row, canopy volume (the union of the plant boxes: the "true canopy envelope"), and
per point a label (ground, grass, canopy, post, tree, outlier); plus the parcel boundaries.
All in the output CRS (UTM 32N, EPSG:32632, by default; or "local" aeqd metres without a CRS).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS

from companion.mapping.cloud_io import PointCloud, check_cloud_suffix, write_cloud
from companion.mapping.geo import crs_label, parse_crs, to_lonlat, transformer
from companion.mapping.lines import length_m, mean_separation_m
from mission_io.atomic import replacing

#: Parcel F, the paper's validation scenario (§3, docs/paper.md), Barolo (Piedmont)
PARCEL_F_LAT_DEG = (44.6150, 44.6157)
PARCEL_F_LON_DEG = (7.9244, 7.9262)
PARCEL_F_CENTRE_LAT_DEG = 0.5 * (PARCEL_F_LAT_DEG[0] + PARCEL_F_LAT_DEG[1])
PARCEL_F_CENTRE_LON_DEG = 0.5 * (PARCEL_F_LON_DEG[0] + PARCEL_F_LON_DEG[1])

# point labels of the ground truth
GROUND, GRASS, CANOPY, POST, TREE, OUTLIER = range(6)
LABEL_NAMES = ("ground", "grass", "canopy", "post", "tree", "outlier")

FloatArray = NDArray[np.float64]


def parcel_f_frame() -> CRS:
    """The hillside's frame: azimuthal equidistant about Parcel F's centre, WGS-84, metres."""
    return CRS.from_proj4(
        f"+proj=aeqd +lat_0={PARCEL_F_CENTRE_LAT_DEG!r} +lon_0={PARCEL_F_CENTRE_LON_DEG!r} "
        "+ellps=WGS84 +units=m +no_defs"
    )


def parcel_f_ground_m(east_m: NDArray[np.floating] | float,
                      north_m: NDArray[np.floating] | float) -> FloatArray:
    """Ground height (m AMSL) of the Parcel F hillside at frame coordinates (module doc)."""
    x = np.asarray(east_m, float)
    y = np.asarray(north_m, float)
    result: FloatArray = 270.0 + 0.07 * x + 0.25 * y - 0.5e-4 * (x * x + y * y)
    return result


def parcel_f_extent_m() -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of Parcel F's lat/lon box in the hillside frame."""
    tr = transformer(CRS.from_epsg(4326), parcel_f_frame())
    xs, ys = tr.transform(
        [PARCEL_F_LON_DEG[0], PARCEL_F_LON_DEG[1], PARCEL_F_LON_DEG[0], PARCEL_F_LON_DEG[1]],
        [PARCEL_F_LAT_DEG[0], PARCEL_F_LAT_DEG[0], PARCEL_F_LAT_DEG[1], PARCEL_F_LAT_DEG[1]],
    )
    # the largest frame rectangle inside the lat/lon box
    return (max(xs[0], xs[2]), max(ys[0], ys[1]), min(xs[1], xs[3]), min(ys[2], ys[3]))


# --------------------------------------------------------------------------------------------
# Layout


def _check_positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{owner}.{name} must be finite and > 0, got {value!r}")


def _check_range(owner: str, name: str, pair: tuple[float, float]) -> None:
    lo, hi = pair
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
        raise ValueError(f"{owner}.{name} must be (lo, hi) with 0 <= lo <= hi, got {pair!r}")


@dataclass(frozen=True)
class CanopyParams:
    """Per-plant canopy boxes (uniform draws in the ranges) and how SfM samples them."""

    half_width_m: tuple[float, float] = (0.22, 0.28)
    bottom_m: tuple[float, float] = (0.45, 0.55)
    top_m: tuple[float, float] = (1.80, 2.00)
    #: foliage points lie within this depth under the envelope surface
    leaf_depth_m: float = 0.05
    #: ground beside a wall whose points the wall hides (seen on the wall instead)
    side_band_m: float = 0.5
    side_fraction: float = 0.6
    #: of the points over a canopy: inside it, and on the ground below it
    interior_fraction: float = 0.15
    under_fraction: float = 0.06

    def __post_init__(self) -> None:
        for name in ("half_width_m", "bottom_m", "top_m"):
            _check_range("CanopyParams", name, getattr(self, name))
        if self.bottom_m[1] >= self.top_m[0]:
            raise ValueError("CanopyParams: the canopy bottom must be below its top")
        _check_positive("CanopyParams", leaf_depth_m=self.leaf_depth_m,
                        side_band_m=self.side_band_m)
        for name in ("side_fraction", "interior_fraction", "under_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"CanopyParams.{name} must be in [0, 1], got {value!r}")
        if self.interior_fraction + self.under_fraction > 1.0:
            raise ValueError("CanopyParams: interior_fraction + under_fraction > 1")


@dataclass(frozen=True)
class BlockLayout:
    """One block of parallel rows, in the hillside frame.

    `azimuth_deg`: the rows' direction, degrees clockwise from north (0: north-south rows,
    90: east-west). Row i (0 .. n_rows-1) lies `(i - (n_rows-1)/2) * spacing_m` to the left of
    the block centre line (left of the azimuth direction), is centred along it at
    `(i - (n_rows-1)/2) * end_shift_m` and is `length` long, varying linearly from
    `length_first_m` to `length_last_m` (rounded to whole plants). `sagitta_m` bows every row
    into a parabola (the offset at the block's middle). The parcel boundary is the block's
    outline grown by `headland_m` beyond the row ends and `side_margin_m` beside the outer
    rows.
    """

    n_rows: int = 16
    spacing_m: float = 2.5
    azimuth_deg: float = 104.0
    centre_east_m: float = 0.0
    centre_north_m: float = 0.0
    length_first_m: float = 114.0
    length_last_m: float = 122.0
    plant_spacing_m: float = 0.9
    missing_fraction: float = 0.05
    sagitta_m: float = 0.0
    end_shift_m: float = 0.0
    headland_m: float = 6.0
    side_margin_m: float = 3.0
    post_every: int = 6
    post_height_m: float = 2.0

    def __post_init__(self) -> None:
        if self.n_rows < 1:
            raise ValueError(f"BlockLayout.n_rows must be >= 1, got {self.n_rows}")
        _check_positive("BlockLayout", spacing_m=self.spacing_m,
                        length_first_m=self.length_first_m, length_last_m=self.length_last_m,
                        plant_spacing_m=self.plant_spacing_m, headland_m=self.headland_m,
                        side_margin_m=self.side_margin_m, post_height_m=self.post_height_m)
        if not 0.0 <= self.missing_fraction < 1.0:
            raise ValueError("BlockLayout.missing_fraction must be in [0, 1)")
        if self.post_every < 1:
            raise ValueError("BlockLayout.post_every must be >= 1")
        for name in ("azimuth_deg", "centre_east_m", "centre_north_m", "sagitta_m",
                     "end_shift_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"BlockLayout.{name} must be finite")

    @property
    def direction(self) -> FloatArray:
        az = math.radians(self.azimuth_deg)
        return np.array([math.sin(az), math.cos(az)])

    @property
    def normal(self) -> FloatArray:
        d = self.direction
        return np.array([-d[1], d[0]])

    @property
    def centre(self) -> FloatArray:
        return np.array([self.centre_east_m, self.centre_north_m])

    def row_offsets_m(self) -> FloatArray:
        return (np.arange(self.n_rows, dtype=np.float64) - 0.5 * (self.n_rows - 1)) * self.spacing_m

    def plant_counts(self) -> NDArray[np.int64]:
        lengths = np.linspace(self.length_first_m, self.length_last_m, self.n_rows)
        return np.maximum(np.rint(lengths / self.plant_spacing_m).astype(np.int64), 5)

    def row_starts_m(self) -> FloatArray:
        """Along-row coordinate u of each row's canopy start."""
        centres = (np.arange(self.n_rows) - 0.5 * (self.n_rows - 1)) * self.end_shift_m
        return centres - 0.5 * self.plant_counts() * self.plant_spacing_m

    def bow_m(self, u: FloatArray) -> FloatArray:
        """Lateral offset of the rows at along-row coordinate u (the parabolic bow)."""
        if self.sagitta_m == 0.0:
            return np.zeros_like(u)
        half = 0.5 * float(self.plant_counts().max()) * self.plant_spacing_m
        result: FloatArray = self.sagitta_m * (1.0 - (u / half) ** 2)
        return result

    def to_frame(self, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        d, m, c = self.direction, self.normal, self.centre
        return c[0] + u * d[0] + v * m[0], c[1] + u * d[1] + v * m[1]

    def from_frame(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        d, m, c = self.direction, self.normal, self.centre
        dx, dy = x - c[0], y - c[1]
        return dx * d[0] + dy * d[1], dx * m[0] + dy * m[1]

    def boundary_frame(self, step_m: float = 2.0) -> FloatArray:
        """The parcel outline (closed ring, counter-clockwise) in the hillside frame."""
        starts = self.row_starts_m()
        ends = starts + self.plant_counts() * self.plant_spacing_m
        offsets = self.row_offsets_m()
        h, s = self.headland_m, self.side_margin_m
        u_lo = np.linspace(starts[0] - h, ends[0] + h,
                           max(int((ends[0] - starts[0] + 2 * h) / step_m), 2))
        u_hi = np.linspace(ends[-1] + h, starts[-1] - h,
                           max(int((ends[-1] - starts[-1] + 2 * h) / step_m), 2))
        ring_u = np.concatenate([u_lo, ends + h, u_hi, starts[::-1] - h])
        ring_v = np.concatenate([
            offsets[0] - s + self.bow_m(u_lo),
            offsets + self.bow_m(ends + h),
            offsets[-1] + s + self.bow_m(u_hi),
            offsets[::-1] + self.bow_m(starts[::-1] - h),
        ])
        ring_v[len(u_lo)] -= s  # the corners sit beside the outer rows
        ring_v[len(u_lo) + self.n_rows - 1] += s
        ring_v[len(u_lo) + self.n_rows + len(u_hi)] += s
        ring_v[-1] -= s
        x, y = self.to_frame(ring_u, ring_v)
        ring = np.column_stack([x, y])
        return np.vstack([ring, ring[:1]])


@dataclass(frozen=True)
class TreeLayout:
    """A tree: crown a sphere of `crown_radius_m` centred `crown_centre_m` above the ground."""

    east_m: float
    north_m: float
    crown_radius_m: float = 2.5
    crown_centre_m: float = 4.5

    def __post_init__(self) -> None:
        _check_positive("TreeLayout", crown_radius_m=self.crown_radius_m,
                        crown_centre_m=self.crown_centre_m)


@dataclass(frozen=True)
class VineyardLayout:
    """Blocks and trees on the Parcel F hillside; the cloud covers `extent_m` (hillside
    frame: xmin, ymin, xmax, ymax), by default the blocks' boundaries plus `margin_m`."""

    blocks: tuple[BlockLayout, ...]
    trees: tuple[TreeLayout, ...] = ()
    extent_m: tuple[float, float, float, float] | None = None
    margin_m: float = 4.0
    name: str = "custom"

    def __post_init__(self) -> None:
        if not self.blocks:
            raise ValueError("VineyardLayout needs at least one block")
        if self.extent_m is not None:
            xmin, ymin, xmax, ymax = self.extent_m
            if not (xmin < xmax and ymin < ymax):
                raise ValueError(f"VineyardLayout.extent_m is empty: {self.extent_m!r}")

    def extent(self) -> tuple[float, float, float, float]:
        if self.extent_m is not None:
            return self.extent_m
        rings = np.vstack([b.boundary_frame() for b in self.blocks])
        lo = rings.min(axis=0) - self.margin_m
        hi = rings.max(axis=0) + self.margin_m
        for tree in self.trees:
            r = tree.crown_radius_m + 1.0
            lo = np.minimum(lo, [tree.east_m - r, tree.north_m - r])
            hi = np.maximum(hi, [tree.east_m + r, tree.north_m + r])
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def parcel_f_layout() -> VineyardLayout:
    """Parcel F (docs/paper.md): 16 rows, mean length 118 m (114-122 m), 2.5 m apart, plants every
    0.9 m, along azimuth 104 deg (about the slope's contour, ESE), on the hillside, the cloud
    covering the parcel's lat/lon box (~143 x 78 m: ~17 M points at 1500 per m^2)."""
    trees = (TreeLayout(55.0, 30.0, 2.5, 4.5), TreeLayout(-55.0, -30.0, 3.0, 5.0),
             TreeLayout(10.0, 34.0, 2.0, 4.0), TreeLayout(-30.0, -34.0, 2.5, 4.5))
    return VineyardLayout(blocks=(BlockLayout(),), trees=trees, extent_m=parcel_f_extent_m(),
                          name="F")


def grid_layout(
    n_rows: int = 8,
    spacing_m: float = 2.5,
    azimuth_deg: float = 104.0,
    length_m: float = 30.0,
    missing_fraction: float = 0.05,
    sagitta_m: float = 0.0,
    centre_m: tuple[float, float] = (0.0, 0.0),
    trees: bool = True,
    name: str = "grid",
) -> VineyardLayout:
    """A small block for tests (one row length), optionally with two trees outside it."""
    block = BlockLayout(n_rows=n_rows, spacing_m=spacing_m, azimuth_deg=azimuth_deg,
                        centre_east_m=centre_m[0], centre_north_m=centre_m[1],
                        length_first_m=length_m, length_last_m=length_m,
                        missing_fraction=missing_fraction, sagitta_m=sagitta_m,
                        headland_m=5.0, side_margin_m=2.5)
    placed: tuple[TreeLayout, ...] = ()
    if trees:
        outer = 0.5 * (n_rows - 1) * spacing_m + block.side_margin_m + 4.0 + abs(sagitta_m)
        xs, ys = block.to_frame(np.array([0.25 * length_m, -0.25 * length_m]),
                                np.array([outer, -outer]))
        placed = (TreeLayout(float(xs[0]), float(ys[0]), 2.0, 4.0),
                  TreeLayout(float(xs[1]), float(ys[1]), 2.5, 4.5))
    return VineyardLayout(blocks=(block,), trees=placed, name=name)


# --------------------------------------------------------------------------------------------
# Settings and truth


@dataclass(frozen=True)
class SynthSettings:
    """How the cloud is sampled; `crs` is the output CRS ("local": the hillside frame's metres
    without a CRS)."""

    density_per_m2: float = 1500.0
    ground_noise_m: float = 0.015
    canopy_noise_m: float = 0.01
    grass_fraction: float = 0.4
    grass_height_m: float = 0.12
    outlier_fraction: float = 5e-4
    canopy: CanopyParams = field(default_factory=CanopyParams)
    crs: str = "EPSG:32632"
    chunk_points: int = 1_000_000

    def __post_init__(self) -> None:
        _check_positive("SynthSettings", density_per_m2=self.density_per_m2,
                        ground_noise_m=self.ground_noise_m, canopy_noise_m=self.canopy_noise_m,
                        grass_height_m=self.grass_height_m)
        for name in ("grass_fraction", "outlier_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SynthSettings.{name} must be in [0, 1]")
        if self.chunk_points < 1000:
            raise ValueError("SynthSettings.chunk_points must be >= 1000")
        if self.crs != "local":
            parse_crs(self.crs)

    def output_crs(self) -> CRS | None:
        return None if self.crs == "local" else parse_crs(self.crs)


@dataclass(frozen=True)
class TruthRow:
    """One planted row in the output CRS. `axis` is sampled every 0.5 m."""

    block: int
    index: int
    axis: tuple[tuple[float, float], ...]
    start: tuple[float, float]
    end: tuple[float, float]
    length_m: float
    spacing_m: float | None  # to the next row of the block
    plants: int
    missing: int
    canopy_volume_m3: float
    azimuth_deg: float

    def axis_array(self) -> FloatArray:
        return np.asarray(self.axis, float)


@dataclass(frozen=True)
class GroundTruth:
    """What the synthetic cloud really contains (module docstring)."""

    layout: str
    crs: str
    density_per_m2: float
    n_points: int
    label_counts: dict[str, int]
    rows: tuple[TruthRow, ...]
    boundaries: tuple[tuple[tuple[float, float], ...], ...]
    canopy_volume_m3: float

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["schema"] = "companion.mapping.truth/1"
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> GroundTruth:
        rows = tuple(
            TruthRow(**{**r, "axis": tuple(tuple(p) for p in r["axis"]),
                        "start": tuple(r["start"]), "end": tuple(r["end"])})
            for r in data["rows"]
        )
        boundaries = tuple(tuple(tuple(p) for p in ring) for ring in data["boundaries"])
        return cls(layout=data["layout"], crs=data["crs"],
                   density_per_m2=float(data["density_per_m2"]), n_points=int(data["n_points"]),
                   label_counts=dict(data["label_counts"]), rows=rows, boundaries=boundaries,
                   canopy_volume_m3=float(data["canopy_volume_m3"]))


@dataclass(frozen=True, eq=False)
class Synthetic:
    """An in-memory synthetic cloud, its per-point labels and its ground truth."""

    cloud: PointCloud
    labels: NDArray[np.uint8]
    truth: GroundTruth

    def ground_height_m(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """The true ground height at output-CRS coordinates (absolute, not origin-relative)."""
        return ground_height_at(self.cloud.crs, x, y)


def ground_height_at(crs: CRS | None, x: FloatArray, y: FloatArray) -> FloatArray:
    """The hillside's height at points given in `crs` (None: the hillside frame itself)."""
    if crs is None:
        return parcel_f_ground_m(x, y)
    fx, fy = transformer(crs, parcel_f_frame()).transform(np.asarray(x, float),
                                                          np.asarray(y, float))
    return parcel_f_ground_m(np.asarray(fx), np.asarray(fy))


# --------------------------------------------------------------------------------------------
# Generation


@dataclass(frozen=True, eq=False)
class _BlockPlants:
    """Per-plant draws of one block: arrays (n_rows, max_plants)."""

    present: NDArray[np.bool_]
    half_width: FloatArray
    bottom: FloatArray
    top: FloatArray
    counts: NDArray[np.int64]
    starts: FloatArray
    offsets: FloatArray


def _draw_plants(block: BlockLayout, canopy: CanopyParams, rng: np.random.Generator
                 ) -> _BlockPlants:
    counts = block.plant_counts()
    shape = (block.n_rows, int(counts.max()))
    present = rng.random(shape) >= block.missing_fraction
    columns = np.arange(shape[1])[None, :]
    keep = (columns < 2) | (columns >= counts[:, None] - 2)
    present = (present | keep) & (columns < counts[:, None])
    return _BlockPlants(
        present=present,
        half_width=rng.uniform(*canopy.half_width_m, size=shape),
        bottom=rng.uniform(*canopy.bottom_m, size=shape),
        top=rng.uniform(*canopy.top_m, size=shape),
        counts=counts,
        starts=block.row_starts_m(),
        offsets=block.row_offsets_m(),
    )


class _Generator:
    """Generates the cloud strip by strip (module docstring)."""

    POST_RADIUS_M = 0.04
    POST_ZONE_M = 0.10

    def __init__(self, layout: VineyardLayout, settings: SynthSettings,
                 rng: np.random.Generator) -> None:
        self.layout = layout
        self.settings = settings
        self.plants = [_draw_plants(b, settings.canopy, rng) for b in layout.blocks]
        xmin, ymin, xmax, ymax = layout.extent()
        self.extent = (xmin, ymin, xmax, ymax)
        area = (xmax - xmin) * (ymax - ymin)
        total = round(settings.density_per_m2 * area)
        n_strips = max(1, math.ceil(total / settings.chunk_points))
        edges = np.linspace(ymin, ymax, n_strips + 1)
        self.strips = [(float(edges[k]), float(edges[k + 1])) for k in range(n_strips)]
        self.counts = [round(settings.density_per_m2 * (xmax - xmin) * (b - a))
                       for a, b in self.strips]
        self.rngs = rng.spawn(n_strips)
        self.out_crs = settings.output_crs()
        self._to_out = (transformer(parcel_f_frame(), self.out_crs)
                        if self.out_crs is not None else None)

    @property
    def n_points(self) -> int:
        return sum(self.counts)

    def strips_local(self) -> Iterator[tuple[FloatArray, NDArray[np.uint8]]]:
        for k, (y0, y1) in enumerate(self.strips):
            yield self._strip(self.rngs[k], y0, y1, self.counts[k])

    def strips_out(self) -> Iterator[tuple[FloatArray, NDArray[np.uint8]]]:
        for xyz, labels in self.strips_local():
            if self._to_out is not None:
                x, y = self._to_out.transform(xyz[:, 0], xyz[:, 1])
                xyz[:, 0] = x
                xyz[:, 1] = y
            yield xyz, labels

    def _strip(self, rng: np.random.Generator, y0: float, y1: float, n: int
               ) -> tuple[FloatArray, NDArray[np.uint8]]:
        s = self.settings
        xmin, _, xmax, _ = self.extent
        x = rng.uniform(xmin, xmax, n)
        y = rng.uniform(y0, y1, n)
        z = np.zeros(n)
        labels = np.full(n, GROUND, np.uint8)
        free = np.ones(n, bool)
        for block, plants in zip(self.layout.blocks, self.plants, strict=True):
            self._block_points(rng, block, plants, x, y, z, labels, free)
        for tree in self.layout.trees:
            self._tree_points(rng, tree, x, y, z, labels, free)
        # the rest is ground, some of it under grass
        ground = free
        k = int(ground.sum())
        z[ground] = parcel_f_ground_m(x[ground], y[ground]) + rng.normal(0.0, s.ground_noise_m,
                                                                         k)
        grass = ground & (rng.random(n) < s.grass_fraction)
        z[grass] += rng.uniform(0.0, s.grass_height_m, int(grass.sum()))
        labels[grass] = GRASS
        # outliers anywhere: SfM's floating and sunken points
        out = rng.random(n) < s.outlier_fraction
        m = int(out.sum())
        z[out] = parcel_f_ground_m(x[out], y[out]) + rng.uniform(-2.0, 6.0, m)
        labels[out] = OUTLIER
        return np.column_stack([x, y, z]), labels

    def _block_points(
        self, rng: np.random.Generator, block: BlockLayout, plants: _BlockPlants,
        x: FloatArray, y: FloatArray, z: FloatArray, labels: NDArray[np.uint8],
        free: NDArray[np.bool_],
    ) -> None:
        canopy = self.settings.canopy
        p = block.plant_spacing_m
        u, v = block.from_frame(x, y)
        straight = v - block.bow_m(u)
        row_f = (straight - plants.offsets[0]) / block.spacing_m
        row = np.rint(row_f).astype(np.int64)
        row_c = np.clip(row, 0, block.n_rows - 1)
        w = straight - plants.offsets[row_c]
        along = u - plants.starts[row_c]
        length = plants.counts[row_c] * p
        on_row = (row == row_c) & free & (along > -0.5) & (along < length + 0.5)
        # posts: every post_every plants and at both ends
        period = block.post_every * p
        k = np.clip(np.rint(along / period), 0, np.floor(length / period))
        d_post = np.minimum(np.abs(along - k * period), np.abs(along - length))
        post = on_row & (np.hypot(d_post, w) < self.POST_ZONE_M)
        u_post = np.where(np.abs(along - k * period) <= np.abs(along - length),
                          k * period, length) + plants.starts[row_c]
        idx = np.flatnonzero(post)
        if idx.size:
            angle = rng.uniform(0.0, 2.0 * math.pi, idx.size)
            pu = u_post[idx] + self.POST_RADIUS_M * np.cos(angle)
            pw = self.POST_RADIUS_M * np.sin(angle)
            ph = block.post_height_m * np.sqrt(rng.random(idx.size))
            self._place(block, plants, row_c[idx], pu, pw, ph, x, y, z, idx)
            labels[idx] = POST
            free[idx] = False
        # canopy
        plant = np.floor(along / p).astype(np.int64)
        valid = on_row & ~post & (plant >= 0) & (plant < plants.counts[row_c])
        plant_c = np.clip(plant, 0, plants.present.shape[1] - 1)
        valid &= plants.present[row_c, plant_c]
        half = plants.half_width[row_c, plant_c]
        aw = np.abs(w)
        over = valid & (aw <= half)
        beside = (valid & (aw > half) & (aw <= half + canopy.side_band_m)
                  & (rng.random(len(x)) < canopy.side_fraction))
        noise = self.settings.canopy_noise_m
        # over the canopy: under-canopy ground stays ground, else interior or top foliage
        idx = np.flatnonzero(over)
        if idx.size:
            r = rng.random(idx.size)
            seen = r >= canopy.under_fraction
            idx, r = idx[seen], r[seen]
            rr, pp = row_c[idx], plant_c[idx]
            bottom, top = plants.bottom[rr, pp], plants.top[rr, pp]
            interior = r < canopy.under_fraction + canopy.interior_fraction
            h = np.where(interior, rng.uniform(bottom, top),
                         top - rng.uniform(0.0, canopy.leaf_depth_m, idx.size))
            cu = u[idx] + rng.normal(0.0, noise, idx.size)
            cw = w[idx] + rng.normal(0.0, noise, idx.size)
            h = h + rng.normal(0.0, noise, idx.size)
            self._place(block, plants, rr, cu, cw, h, x, y, z, idx)
            labels[idx] = CANOPY
            free[idx] = False
        # beside a wall: seen on the wall, more often high than low
        idx = np.flatnonzero(beside)
        if idx.size:
            rr, pp = row_c[idx], plant_c[idx]
            bottom, top = plants.bottom[rr, pp], plants.top[rr, pp]
            depth = rng.uniform(0.0, canopy.leaf_depth_m, idx.size)
            cw = np.sign(w[idx]) * (half[idx] - depth) + rng.normal(0.0, noise, idx.size)
            h = bottom + (top - bottom) * np.sqrt(rng.random(idx.size))
            h = h + rng.normal(0.0, noise, idx.size)
            cu = u[idx] + rng.normal(0.0, noise, idx.size)
            self._place(block, plants, rr, cu, cw, h, x, y, z, idx)
            labels[idx] = CANOPY
            free[idx] = False

    @staticmethod
    def _place(
        block: BlockLayout, plants: _BlockPlants, rows: NDArray[np.int64], u: FloatArray,
        w: FloatArray, h: FloatArray, x: FloatArray, y: FloatArray, z: FloatArray,
        idx: NDArray[np.intp],
    ) -> None:
        """Put points at (u, offset w from row axis, height h above the ground at the axis)."""
        axis_v = plants.offsets[rows] + block.bow_m(u)
        ax, ay = block.to_frame(u, axis_v)
        px, py = block.to_frame(u, axis_v + w)
        x[idx] = px
        y[idx] = py
        z[idx] = parcel_f_ground_m(ax, ay) + h

    @staticmethod
    def _tree_points(
        rng: np.random.Generator, tree: TreeLayout, x: FloatArray, y: FloatArray,
        z: FloatArray, labels: NDArray[np.uint8], free: NDArray[np.bool_],
    ) -> None:
        d = np.hypot(x - tree.east_m, y - tree.north_m)
        idx = np.flatnonzero(free & (d < tree.crown_radius_m))
        if not idx.size:
            return
        base = float(parcel_f_ground_m(tree.east_m, tree.north_m))
        reach = np.sqrt(tree.crown_radius_m ** 2 - d[idx] ** 2)
        upper = rng.random(idx.size) < 0.8
        h = np.where(upper, tree.crown_centre_m + reach * rng.uniform(0.9, 1.0, idx.size),
                     tree.crown_centre_m - reach * rng.uniform(0.5, 1.0, idx.size))
        trunk = (d[idx] < 0.3) & (rng.random(idx.size) < 0.5)
        h = np.where(trunk, rng.uniform(0.0, tree.crown_centre_m, idx.size), h)
        z[idx] = base + h
        labels[idx] = TREE
        free[idx] = False

    # ---- truth

    def truth(self, label_counts: dict[str, int]) -> GroundTruth:
        out = self.out_crs
        rows: list[TruthRow] = []
        boundaries: list[tuple[tuple[float, float], ...]] = []
        total_volume = 0.0
        for b, (block, plants) in enumerate(zip(self.layout.blocks, self.plants, strict=True)):
            axes: list[FloatArray] = []
            volumes: list[float] = []
            for i in range(block.n_rows):
                n_plants = int(plants.counts[i])
                u0 = float(plants.starts[i])
                u1 = u0 + n_plants * block.plant_spacing_m
                u = np.linspace(u0, u1, max(math.ceil((u1 - u0) / 0.5), 1) + 1)
                fx, fy = block.to_frame(u, plants.offsets[i] + block.bow_m(u))
                axes.append(self._out_xy(fx, fy))
                mask = plants.present[i, :n_plants]
                box = (2.0 * plants.half_width[i, :n_plants]
                       * (plants.top[i, :n_plants] - plants.bottom[i, :n_plants])
                       * block.plant_spacing_m)
                volumes.append(float(box[mask].sum()))
            for i, axis in enumerate(axes):
                spacing = (mean_separation_m(axis, axes[i + 1])
                           if i + 1 < len(axes) else None)
                mask = plants.present[i, :int(plants.counts[i])]
                rows.append(TruthRow(
                    block=b, index=i, axis=tuple((float(px), float(py)) for px, py in axis),
                    start=(float(axis[0, 0]), float(axis[0, 1])),
                    end=(float(axis[-1, 0]), float(axis[-1, 1])),
                    length_m=length_m(axis), spacing_m=spacing, plants=int(mask.sum()),
                    missing=int((~mask).sum()), canopy_volume_m3=volumes[i],
                    azimuth_deg=block.azimuth_deg,
                ))
                total_volume += volumes[i]
            ring = block.boundary_frame()
            ring_out = self._out_xy(ring[:, 0], ring[:, 1])
            boundaries.append(tuple((float(px), float(py)) for px, py in ring_out))
        return GroundTruth(
            layout=self.layout.name, crs=crs_label(out),
            density_per_m2=self.settings.density_per_m2, n_points=self.n_points,
            label_counts=label_counts, rows=tuple(rows), boundaries=tuple(boundaries),
            canopy_volume_m3=total_volume,
        )

    def _out_xy(self, fx: FloatArray, fy: FloatArray) -> FloatArray:
        if self._to_out is None:
            return np.column_stack([fx, fy])
        ox, oy = self._to_out.transform(fx, fy)
        return np.column_stack([ox, oy])


def _label_counts(labels: NDArray[np.uint8]) -> dict[str, int]:
    counts = np.bincount(labels, minlength=len(LABEL_NAMES))
    return {name: int(c) for name, c in zip(LABEL_NAMES, counts, strict=True)}


def generate(
    layout: VineyardLayout | None = None,
    settings: SynthSettings | None = None,
    rng: np.random.Generator | None = None,
) -> Synthetic:
    """The synthetic cloud in memory (float32 around an origin, as `read_cloud` gives it),
    with its labels and truth. Defaults: Parcel F, `SynthSettings()`, seed 1."""
    layout = layout if layout is not None else parcel_f_layout()
    settings = settings if settings is not None else SynthSettings()
    rng = rng if rng is not None else np.random.default_rng(1)
    gen = _Generator(layout, settings, rng)
    n = gen.n_points
    xyz = np.empty((n, 3), np.float32)
    labels = np.empty(n, np.uint8)
    origin: tuple[float, float, float] | None = None
    filled = 0
    for chunk, lab in gen.strips_out():
        if origin is None:
            origin = (math.floor(chunk[0, 0] / 100.0) * 100.0,
                      math.floor(chunk[0, 1] / 100.0) * 100.0, 0.0)
        m = len(chunk)
        np.subtract(chunk, np.asarray(origin), out=xyz[filled:filled + m], casting="same_kind")
        labels[filled:filled + m] = lab
        filled += m
    assert origin is not None and filled == n
    cloud = PointCloud(xyz, origin, gen.out_crs, f"<synthetic {layout.name}>",
                       "file" if gen.out_crs is not None else "none")
    return Synthetic(cloud, labels, gen.truth(_label_counts(labels)))


def truth_path(cloud_path: str | Path) -> Path:
    p = Path(cloud_path)
    return p.with_name(p.stem + ".truth.json")


def boundary_path(cloud_path: str | Path) -> Path:
    p = Path(cloud_path)
    return p.with_name(p.stem + ".boundary.geojson")


def write_synthetic(
    path: str | Path,
    layout: VineyardLayout | None = None,
    settings: SynthSettings | None = None,
    rng: np.random.Generator | None = None,
) -> GroundTruth:
    """Stream the synthetic cloud to `path` (LAS/LAZ/PLY/XYZ by suffix) strip by strip, and
    write its truth (``<stem>.truth.json``) and parcel boundary (``<stem>.boundary.geojson``,
    WGS-84, for ``map build --boundary``) beside it."""
    layout = layout if layout is not None else parcel_f_layout()
    settings = settings if settings is not None else SynthSettings()
    rng = rng if rng is not None else np.random.default_rng(1)
    check_cloud_suffix(path)  # before a temp file of that name exists
    gen = _Generator(layout, settings, rng)
    counts = np.zeros(len(LABEL_NAMES), np.int64)
    Path(path).parent.mkdir(parents=True, exist_ok=True)

    def chunks() -> Iterator[FloatArray]:
        for xyz, labels in gen.strips_out():
            counts[:] += np.bincount(labels, minlength=len(LABEL_NAMES))
            yield xyz

    # Each file is written beside its final name and renamed into place only when all three
    # are complete: a kill mid-write (an 88 MB cloud takes a while) leaves the old files or
    # none, never a cloud with no points. The renames run cloud last, truth first.
    with (replacing(path) as cloud_tmp, replacing(boundary_path(path)) as boundary_tmp,
          replacing(truth_path(path)) as truth_tmp):
        write_cloud(cloud_tmp, chunks(), gen.n_points, gen.out_crs)
        truth = gen.truth({name: int(c) for name, c in zip(LABEL_NAMES, counts, strict=True)})
        Path(truth_tmp).write_text(json.dumps(truth.to_json(), indent=1) + "\n")
        Path(boundary_tmp).write_text(json.dumps(boundary_geojson(truth, gen.out_crs)) + "\n")
    return truth


def boundary_geojson(truth: GroundTruth, crs: CRS | None) -> dict[str, Any]:
    """The truth's parcel boundaries as a GeoJSON FeatureCollection (WGS-84 lon/lat)."""
    features = []
    for k, ring in enumerate(truth.boundaries):
        arr = np.asarray(ring, float)
        lon, lat = to_lonlat(crs, arr[:, 0], arr[:, 1])
        features.append({
            "type": "Feature",
            "properties": {"kind": "boundary", "parcel": k},
            "geometry": {"type": "Polygon",
                         "coordinates": [[[float(a), float(b)] for a, b in
                                          zip(lon, lat, strict=True)]]},
        })
    return {"type": "FeatureCollection", "features": features}
