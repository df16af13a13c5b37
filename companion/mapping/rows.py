"""Unsupervised vine-row detection from canopy points, in the spirit of Comba et al. (2018),
"Unsupervised detection of vineyards by 3D point-cloud UAV photogrammetry for precision
agriculture", Computers and Electronics in Agriculture 155, 84-95: local row orientation and
inter-row spacing from the canopy's spatial layout, robust to missing plants, grassing, steep
slopes and curvilinear rows. The steps here are grid based (no per-point Python loops, no
global KD-tree):

1. Occupancy: the canopy points are binned in `cell_m` cells; one representative point per
   occupied cell (its first point, so no lattice artefacts) makes the detection independent
   of the point density.
2. Direction: the projection profile of the representatives on the rows' normal is sharpest
   when the projection runs along the rows. The score is the energy of the profile's detail
   (the histogram minus its 1 m Gaussian smoothing: row-scale peaks, not the block's overall
   shape, which would favour the block's long side) — a discrete Radon/Hough-transform
   energy — over directions 0-180 deg in `angle_step_deg` steps, then refined to 0.05 deg.
3. Rows across: in blocks of `block_m` along the rows, the 1D density profile across them
   (bins `bin_m`, Gaussian smoothing) has one peak per row; peaks must be filled over at least
   `min_fill` of the block and stand out (prominence at least half their height). The
   profile is taken across the block's local row direction (the sharpest of the sheared
   profiles with slopes below 0.4), so a curved row's end, which crosses its block at a
   slope, is one sharp peak and not a smear; a block sharpest at the range's end holds
   another parcel's rows and is left to a later pass. The inter-row spacing is the median
   distance between neighbouring peaks.
4. Tracking: peaks of consecutive blocks are linked into tracks (nearest prediction within
   0.3 spacing; the prediction integrates the blocks' local slopes, so curved rows are
   followed); a track may skip up to `max_gap_m` of blocks (gaps of missing plants).
5. Axis: each track's points (within `corridor_fraction` x spacing of it) are cut into
   `slice_m` slices along the row; a slice's axis point is the centroid of its points
   (twice, the second time within a narrower corridor). Slices with few points are gaps; runs
   of slices joined across gaps up to `max_gap_m` and at least `min_row_length_m` long are
   rows. An end point e_i is where the end slices' points stop being contiguous along the
   row (no step over 0.3 m), so isolated outliers beyond the canopy do not stretch it.
6. Several parcels: the detected rows' points are removed and steps 2-5 repeat on what is
   left (up to `max_parcels`), so a second block with another row direction in the same
   cloud is found too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, signal

from companion.mapping.canopy import CanopyPoints
from companion.mapping.errors import NoRowsError
from companion.mapping.lines import length_m, mean_separation_m
from companion.mapping.progress import Progress

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.int64]


@dataclass(frozen=True)
class RowSettings:
    """Row detection (module docstring); lengths in metres."""

    cell_m: float = 0.1
    min_spacing_m: float = 1.2
    max_spacing_m: float = 4.5
    block_m: float = 5.0
    bin_m: float = 0.05
    min_fill: float = 0.25
    min_row_length_m: float = 8.0
    max_gap_m: float = 6.0
    slice_m: float = 1.0
    corridor_fraction: float = 0.4
    max_parcels: int = 4
    angle_step_deg: float = 1.0

    def __post_init__(self) -> None:
        for name in ("cell_m", "min_spacing_m", "max_spacing_m", "block_m", "bin_m",
                     "min_fill", "min_row_length_m", "max_gap_m", "slice_m",
                     "corridor_fraction", "angle_step_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"RowSettings.{name} must be finite and > 0, got {value!r}")
        if self.min_spacing_m >= self.max_spacing_m:
            raise ValueError("RowSettings: min_spacing_m must be < max_spacing_m")
        if not self.corridor_fraction < 0.5:
            raise ValueError("RowSettings.corridor_fraction must be < 0.5")
        if self.max_parcels < 1:
            raise ValueError("RowSettings.max_parcels must be >= 1")


@dataclass(frozen=True)
class ParcelFrame:
    """Rows' frame of one parcel: u along the rows (angle `angle_rad` from +x, i.e. east,
    counter-clockwise), v across them (u rotated +90 deg)."""

    angle_rad: float

    @property
    def direction(self) -> FloatArray:
        return np.array([math.cos(self.angle_rad), math.sin(self.angle_rad)])

    def uv(self, x: NDArray[np.floating], y: NDArray[np.floating]
           ) -> tuple[FloatArray, FloatArray]:
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        xf = np.asarray(x, np.float64)
        yf = np.asarray(y, np.float64)
        return xf * c + yf * s, -xf * s + yf * c

    def xy(self, u: NDArray[np.floating], v: NDArray[np.floating]
           ) -> tuple[FloatArray, FloatArray]:
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        uf = np.asarray(u, np.float64)
        vf = np.asarray(v, np.float64)
        return uf * c - vf * s, uf * s + vf * c

    @property
    def azimuth_deg(self) -> float:
        """The rows' direction as a compass azimuth (clockwise from north), 0-180."""
        return (90.0 - math.degrees(self.angle_rad)) % 180.0


@dataclass(frozen=True, eq=False)
class Row:
    """A detected row, origin-relative. `u`, `v`: the axis in the parcel frame (increasing u,
    from the start end point to the end one); `axis`: the same in x, y."""

    index: int
    parcel: int
    frame: ParcelFrame
    u: FloatArray
    v: FloatArray
    axis: FloatArray
    length_m: float
    spacing_m: float | None
    point_indices: IndexArray = field(repr=False)

    @property
    def start(self) -> FloatArray:
        return self.axis[0]

    @property
    def end(self) -> FloatArray:
        return self.axis[-1]

    def v_at(self, u: NDArray[np.floating]) -> FloatArray:
        """The axis' across coordinate at along coordinates (constant past the ends)."""
        return np.interp(np.asarray(u, float), self.u, self.v)


@dataclass(frozen=True, eq=False)
class Parcel:
    """A group of parallel rows with one frame and spacing."""

    index: int
    frame: ParcelFrame
    spacing_m: float
    rows: tuple[Row, ...]


@dataclass(frozen=True, eq=False)
class RowDetection:
    parcels: tuple[Parcel, ...]

    @property
    def rows(self) -> tuple[Row, ...]:
        return tuple(r for p in self.parcels for r in p.rows)


# --------------------------------------------------------------------------------------------


def occupancy_representatives(xy: NDArray[np.floating], cell_m: float) -> IndexArray:
    """Indices of one point per occupied `cell_m` cell (the first one in the cell)."""
    if len(xy) == 0:
        return np.empty(0, np.int64)
    ix = np.floor(xy[:, 0] / cell_m).astype(np.int64)
    iy = np.floor(xy[:, 1] / cell_m).astype(np.int64)
    ix -= ix.min()
    iy -= iy.min()
    key = iy * (int(ix.max()) + 1) + ix
    _, first = np.unique(key, return_index=True)
    return first.astype(np.int64)


def dominant_direction(xy: NDArray[np.floating], settings: RowSettings) -> float:
    """The rows' direction (radians from +x, in [0, pi)) maximising the projection profile's
    energy (module docstring, step 2)."""
    pts = np.asarray(xy, np.float64)
    if len(pts) > 200_000:  # a fixed stride keeps the result deterministic
        pts = pts[:: len(pts) // 200_000 + 1]
    pts = pts - pts.mean(axis=0)
    bin_m = max(settings.cell_m, 0.1)

    def score(theta: float) -> float:
        proj = -pts[:, 0] * math.sin(theta) + pts[:, 1] * math.cos(theta)
        idx = np.floor((proj - proj.min()) / bin_m).astype(np.int64)
        counts = np.bincount(idx).astype(np.float64)
        detail = counts - ndimage.gaussian_filter1d(counts, 1.0 / bin_m, mode="constant")
        return float((detail * detail).sum())

    coarse = np.arange(0.0, 180.0, settings.angle_step_deg)
    scores = np.array([score(math.radians(a)) for a in coarse])
    best = float(coarse[int(np.argmax(scores))])
    fine = best + np.arange(-1.5 * settings.angle_step_deg, 1.5 * settings.angle_step_deg,
                            0.05)
    fine_scores = np.array([score(math.radians(a)) for a in fine])
    return math.radians(float(fine[int(np.argmax(fine_scores))]) % 180.0)


#: the steepest a row may run against its parcel's direction (dv/du, ~22 deg): the shear
#: search of a block's profile. A 3 m bow over 45 m ends at 0.27, and the parcel's direction
#: (the sharpest over the whole block) may lean ~4 deg (0.07) to one of the bow's halves;
#: rows of another parcel 30 deg or more off (0.58) stay outside
_MAX_SLOPE = 0.4


@dataclass
class _Track:
    us: list[float]
    vs: list[float]
    #: the local slope dv/du of the row at the track's last block (`_BlockPeaks.slope`)
    slope: float = 0.0

    def predict(self, u: float, slope_at_u: float) -> float:
        """The row's v at `u`, a block whose local slope is `slope_at_u`: the trapezoid
        integral of the slope from the last block (exact for a parabolic bow). A row of
        another direction misses this prediction, also where its rows alias into the same v
        block after block."""
        return self.vs[-1] + 0.5 * (self.slope + slope_at_u) * (u - self.us[-1])


@dataclass(frozen=True)
class _BlockPeaks:
    """One block's rows: its centre u, the local slope dv/du of its rows and the rows' v at
    the centre."""

    u: float
    slope: float
    v: FloatArray


def _block_slopes(settings: RowSettings) -> FloatArray:
    """The sheared profiles tried per block: slopes within `_MAX_SLOPE`, in steps that leave
    at most one bin of residual blur across the block (step x block / 2 <= bin), nearest 0
    first (a block without a row structure keeps the unsheared profile: ties go to the
    first)."""
    step = 2.0 * settings.bin_m / settings.block_m
    n = math.ceil(_MAX_SLOPE / step)
    k = np.arange(-n, n + 1, dtype=np.float64)
    return k[np.argsort(np.abs(k), kind="stable")] * step


def _block_peaks(u: FloatArray, v: FloatArray, settings: RowSettings
                 ) -> list[_BlockPeaks]:
    """The peaks of each block along u (step 3). A curved row crosses a block at a slope: its
    profile across the block is smeared by slope x block (at the end of a 2 m bow over 45 m,
    ~1 m in a 5 m block: below the fill threshold or split). So the profile is taken across
    the block's local row direction: of the shears v - slope (u - centre) with |slope| <=
    `_MAX_SLOPE`, the sharpest (largest sum of squares of the smoothed profile, which is
    largest when the points pile into narrow peaks); the peaks are the rows' v at the
    block's centre. A block sharpest at the range's end is skipped: its rows run steeper
    than this parcel's may bend (another parcel's, found in a later pass)."""
    if len(u) == 0:
        return []
    u0 = float(u.min())
    n_blocks = int((float(u.max()) - u0) // settings.block_m) + 1
    block = np.floor((u - u0) / settings.block_m).astype(np.int64)
    order = np.argsort(block, kind="stable")
    bounds = np.searchsorted(block[order], np.arange(n_blocks + 1))
    # a shear moves points by at most _MAX_SLOPE x half a block: keep them inside the bins
    pad = 1.0 + _MAX_SLOPE * 0.5 * settings.block_m
    v_lo = float(v.min()) - pad
    n_bins = int((float(v.max()) + pad - v_lo) / settings.bin_m) + 1
    # a block's row is `block_m / cell` representatives long and `bin / cell` wide per bin
    per_bin_full = (settings.block_m / settings.cell_m) * (settings.bin_m / settings.cell_m)
    threshold = settings.min_fill * per_bin_full
    sigma_bins = max(0.1 / settings.bin_m, 1.0)
    distance = max(int(0.6 * settings.min_spacing_m / settings.bin_m), 1)
    half = max(int(0.25 * settings.min_spacing_m / settings.bin_m), 1)
    slopes = _block_slopes(settings)
    out: list[_BlockPeaks] = []
    for b in range(n_blocks):
        sel = order[bounds[b]:bounds[b + 1]]
        if len(sel) < threshold:
            continue
        u_c = u0 + (b + 0.5) * settings.block_m
        du = u[sel] - u_c
        best_score = -1.0
        best_slope = 0.0
        profile = np.empty(0)
        for slope in slopes:  # a few dozen bincounts of the block's representatives
            idx = ((v[sel] - slope * du - v_lo) / settings.bin_m).astype(np.int64)
            trial = ndimage.gaussian_filter1d(
                np.bincount(idx, minlength=n_bins).astype(float), sigma_bins, mode="constant")
            score = float((trial * trial).sum())
            if score > best_score:
                best_score, best_slope, profile = score, float(slope), trial
        if abs(best_slope) >= _MAX_SLOPE:
            # sharpest at the range's end: the block's rows run steeper than the parcel's
            # rows may bend (another parcel's rows, found in another pass)
            continue
        # a row stands out of the lanes beside it: prominence, not just height (a plateau
        # of another parcel's rows crossing the block has noise peaks, but no prominent one)
        peaks, props = signal.find_peaks(profile, height=threshold, distance=distance,
                                         prominence=threshold)
        peaks = peaks[props["prominences"] >= 0.5 * props["peak_heights"]]
        if not len(peaks):
            continue
        refined = np.empty(len(peaks))
        for k, p in enumerate(peaks):  # a handful of peaks per block
            lo, hi = max(p - half, 0), min(p + half + 1, n_bins)
            w = profile[lo:hi]
            refined[k] = v_lo + settings.bin_m * (
                float((np.arange(lo, hi) * w).sum() / w.sum()) + 0.5)
        out.append(_BlockPeaks(u_c, best_slope, refined))
    return out


def _estimate_spacing(peaks: list[_BlockPeaks], settings: RowSettings) -> float:
    diffs = np.concatenate([np.diff(np.sort(p.v)) for p in peaks if len(p.v) > 1] or
                           [np.empty(0)])
    diffs = diffs[(diffs >= settings.min_spacing_m) & (diffs <= settings.max_spacing_m)]
    if not len(diffs):
        return float("nan")
    return float(np.median(diffs))


def _link(peaks: list[_BlockPeaks], spacing_m: float, settings: RowSettings
          ) -> list[_Track]:
    """Step 4: greedy nearest-prediction linking of block peaks into tracks."""
    gate = 0.3 * spacing_m
    max_skip = settings.max_gap_m + settings.block_m
    active: list[_Track] = []
    done: list[_Track] = []
    for block in peaks:
        u_b, vs = block.u, block.v
        still: list[_Track] = []
        for t in active:
            (still if u_b - t.us[-1] <= max_skip + 1e-9 else done).append(t)
        active = still
        pairs = sorted(
            (abs(t.predict(u_b, block.slope) - float(v)), ti, vi)
            for ti, t in enumerate(active) for vi, v in enumerate(vs)
            if abs(t.predict(u_b, block.slope) - float(v)) <= gate
        )
        used_t: set[int] = set()
        used_v: set[int] = set()
        for _, ti, vi in pairs:
            if ti in used_t or vi in used_v:
                continue
            used_t.add(ti)
            used_v.add(vi)
            active[ti].us.append(u_b)
            active[ti].vs.append(float(vs[vi]))
            active[ti].slope = block.slope
        for vi, v in enumerate(vs):
            if vi not in used_v:
                active.append(_Track([u_b], [float(v)], block.slope))
    return done + active


def _slice_means(u: FloatArray, v: FloatArray, u0: float, n_slices: int, slice_m: float
                 ) -> tuple[NDArray[np.int64], FloatArray, FloatArray, IndexArray]:
    k = np.clip(np.floor((u - u0) / slice_m).astype(np.int64), 0, n_slices - 1)
    counts = np.bincount(k, minlength=n_slices)
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = np.bincount(k, weights=u, minlength=n_slices) / counts
        mv = np.bincount(k, weights=v, minlength=n_slices) / counts
    return counts, mu, mv, k


def _runs(occupied: NDArray[np.bool_], max_gap_slices: int) -> list[tuple[int, int]]:
    """(first, last) occupied slice of each run, joining gaps of up to `max_gap_slices`."""
    idx = np.flatnonzero(occupied)
    if not len(idx):
        return []
    breaks = np.flatnonzero(np.diff(idx) > max_gap_slices + 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


#: points further apart than this along the row end the canopy (isolated outliers beyond)
_END_GAP_M = 0.3


def contiguous_end(u: FloatArray, gap_m: float) -> float:
    """The largest u reached from the median of `u` by steps no longer than `gap_m` (nor
    than 25 times the median step, at least 5 cm: a gap relative to the point density): the
    canopy's end, ignoring isolated points beyond it."""
    ordered = np.sort(u)
    start = len(ordered) // 2
    steps = np.diff(ordered[start:])
    if len(steps):
        gap_m = min(gap_m, max(0.05, 25.0 * float(np.median(steps))))
    jumps = np.flatnonzero(steps > gap_m)
    return float(ordered[start + jumps[0]] if len(jumps) else ordered[-1])


@dataclass(frozen=True, eq=False)
class _RowCandidate:
    u: FloatArray
    v: FloatArray
    indices: IndexArray


def _refine_track(
    track: _Track, cu: FloatArray, cv: FloatArray, order_v: IndexArray, sorted_v: FloatArray,
    free: NDArray[np.bool_], spacing_m: float, settings: RowSettings,
) -> list[_RowCandidate]:
    """Step 5 for one track: its points, slices, runs, end points."""
    corridor = settings.corridor_fraction * spacing_m
    tu = np.asarray(track.us)
    tv = np.asarray(track.vs)
    lo = int(np.searchsorted(sorted_v, tv.min() - corridor))
    hi = int(np.searchsorted(sorted_v, tv.max() + corridor, side="right"))
    cand = order_v[lo:hi]
    cand = cand[free[cand]]
    u_lo = tu.min() - settings.block_m
    u_hi = tu.max() + settings.block_m
    cu_c = cu[cand]
    in_u = (cu_c >= u_lo) & (cu_c <= u_hi)
    cand, cu_c = cand[in_u], cu_c[in_u]
    cv_c = cv[cand]
    keep = np.abs(cv_c - np.interp(cu_c, tu, tv)) <= corridor
    cand, cu_c, cv_c = cand[keep], cu_c[keep], cv_c[keep]
    if len(cand) < 10:
        return []
    n_slices = int((u_hi - u_lo) // settings.slice_m) + 1
    # pass 1: slice centroids; pass 2: within a narrower corridor of the pass-1 axis
    counts, mu, mv, _ = _slice_means(cu_c, cv_c, u_lo, n_slices, settings.slice_m)
    ok = counts > 0
    if ok.sum() < 2:
        return []
    axis1 = np.interp(cu_c, mu[ok], mv[ok])
    keep = np.abs(cv_c - axis1) <= 0.75 * corridor
    cand, cu_c, cv_c = cand[keep], cu_c[keep], cv_c[keep]
    counts, mu, mv, k = _slice_means(cu_c, cv_c, u_lo, n_slices, settings.slice_m)
    nonzero = counts[counts > 0]
    if not len(nonzero):
        return []
    min_count = max(3.0, 0.15 * float(np.median(nonzero)))
    occupied = counts >= min_count
    max_gap_slices = int(settings.max_gap_m / settings.slice_m)
    out: list[_RowCandidate] = []
    for first, last in _runs(occupied, max_gap_slices):
        # the end points: 1 % quantiles of u in the end slices (and the ones before/after,
        # which may hold the first metre's few points)
        head = (k >= first - 1) & (k <= first)
        tail = (k >= last) & (k <= last + 1)
        u_start = -contiguous_end(-cu_c[head], _END_GAP_M)
        u_end = contiguous_end(cu_c[tail], _END_GAP_M)
        if u_end - u_start < settings.min_row_length_m:
            continue
        inside = np.flatnonzero(occupied[first:last + 1]) + first
        su, sv = mu[inside], mv[inside]
        inner = (su > u_start) & (su < u_end)
        su, sv = su[inner], sv[inner]
        if len(su) < 2:
            continue
        v_start = float(np.interp(u_start, su, sv))
        v_end = float(np.interp(u_end, su, sv))
        u_axis = np.concatenate([[u_start], su, [u_end]])
        v_axis = np.concatenate([[v_start], sv, [v_end]])
        members = (cu_c >= u_start - 0.5) & (cu_c <= u_end + 0.5)
        out.append(_RowCandidate(u_axis, v_axis, cand[members]))
    return out


def detect_rows(canopy: CanopyPoints, settings: RowSettings | None = None,
                progress: bool = False, source: str | None = None) -> RowDetection:
    """Rows of every parcel in the canopy points (module docstring). Raises `NoRowsError`
    when there are none."""
    s = settings if settings is not None else RowSettings()
    if canopy.n_points == 0:
        raise NoRowsError(source, "no vine rows found: no canopy points (nothing in the "
                                  "canopy band of heights above the ground)")
    xy = canopy.xyz[:, :2]
    reps = occupancy_representatives(xy, s.cell_m)
    rep_free = np.ones(len(reps), bool)
    point_free = np.ones(canopy.n_points, bool)
    parcels: list[Parcel] = []
    min_reps = 2.0 * s.min_row_length_m / s.cell_m
    with Progress(s.max_parcels, "rows", enabled=progress) as bar:
        for _ in range(s.max_parcels):
            if rep_free.sum() < min_reps:
                break
            rep_xy = xy[reps[rep_free]].astype(np.float64)
            frame = ParcelFrame(dominant_direction(rep_xy, s))
            ru, rv = frame.uv(rep_xy[:, 0], rep_xy[:, 1])
            peaks = _block_peaks(ru, rv, s)
            spacing = _estimate_spacing(peaks, s)
            if not math.isfinite(spacing):
                break
            tracks = _link(peaks, spacing, s)
            cu, cv = frame.uv(xy[:, 0], xy[:, 1])
            order_v = np.argsort(cv, kind="stable")
            sorted_v = cv[order_v]
            candidates: list[_RowCandidate] = []
            for track in tracks:
                span = track.us[-1] - track.us[0] + s.block_m
                if span < s.min_row_length_m:
                    continue
                for cand in _refine_track(track, cu, cv, order_v, sorted_v, point_free,
                                          spacing, s):
                    point_free[cand.indices] = False
                    candidates.append(cand)
            bar.advance(1)
            if not candidates:
                break
            parcel = _make_parcel(len(parcels), frame, spacing, candidates,
                                  sum(len(p.rows) for p in parcels))
            parcels.append(parcel)
            # remove the representatives these rows explain
            free_idx = np.flatnonzero(rep_free)
            corridor = s.corridor_fraction * spacing
            for row in parcel.rows:
                pu, pv = ru, rv
                near = ((pu >= row.u[0] - 0.5) & (pu <= row.u[-1] + 0.5)
                        & (np.abs(pv - row.v_at(pu)) <= corridor))
                rep_free[free_idx[near]] = False
    if not parcels:
        raise NoRowsError(source, f"no vine rows found among {canopy.n_points} canopy points "
                                  f"(rows must be >= {s.min_row_length_m:g} m long and "
                                  f"{s.min_spacing_m:g}-{s.max_spacing_m:g} m apart)")
    return RowDetection(tuple(parcels))


def _make_parcel(index: int, frame: ParcelFrame, spacing: float,
                 candidates: list[_RowCandidate], first_row: int) -> Parcel:
    order = sorted(range(len(candidates)), key=lambda k: float(np.mean(candidates[k].v)))
    axes = []
    for k in order:
        c = candidates[k]
        x, y = frame.xy(c.u, c.v)
        axes.append(np.column_stack([x, y]))
    rows = []
    for n, k in enumerate(order):
        c = candidates[k]
        spacing_next = (mean_separation_m(axes[n], axes[n + 1]) if n + 1 < len(order)
                        else None)
        if spacing_next is not None and not math.isfinite(spacing_next):
            spacing_next = None
        rows.append(Row(first_row + n, index, frame, c.u, c.v, axes[n], length_m(axes[n]),
                        spacing_next, c.indices))
    return Parcel(index, frame, spacing, tuple(rows))


def parcel_from_axes(index: int, frame: ParcelFrame, spacing_m: float,
                     axes_uv: list[tuple[FloatArray, FloatArray]], first_row: int) -> Parcel:
    """A parcel of rows given as axes (u increasing, v) in `frame`, ordered and indexed as
    `detect_rows` does (by mean v; spacing to the next row); the rows carry no point indices
    (the tiled build keeps a row's points on disk)."""
    empty = np.empty(0, np.int64)
    candidates = [_RowCandidate(np.asarray(u, float), np.asarray(v, float), empty)
                  for u, v in axes_uv]
    return _make_parcel(index, frame, spacing_m, candidates, first_row)
