"""The lanes as the rover drives them: the corridor's centre line carried straight on, along
its end tangents, out of the rows to a "mouth" in each headland, where the turns begin and end.

Inside the rows the line is the map's mid-line moved sideways by the offset that gives the
footprint the most clearance (`centre_in_gap`), so that a 1 m vehicle keeps its distance from
both canopies in a 1.8 m row spacing too. A mouth lies beyond the farther of the lane's two
row ends (projected on the lane's axis) by the obstacle reading's row-end keep-out, half the
vehicle's length and `mouth_extra_m`: there the whole footprint has left the rows and their
keep-outs, so a turn planned from it can steer at
once. Inside the lanes the reference is the centre line itself (straight where the rows are);
the planners (RRT*, DWA) work only from mouth to mouth.

The map's centre lines have a vertex every ~0.5 m and ~1 cm of noise across (the canopy's
edge as the cloud shows it): taken as they are, their curvature (the second difference over
0.5 m) is +-0.05-0.25 1/m of noise on straight rows, which the steering's feed-forward would
follow (+-5-8 deg of steering at 1.2 m/s, measured in the closed loop). So the line is smoothed
first (`smooth_line`): resampled every 0.5 m of arc length and fitted by a local quadratic over
`smooth_window_m` (6 m; Savitzky & Golay, Anal. Chem. 36 (1964) 1627), which keeps a curved
row's bend (a 2 m sagitta over 45 m is a 0.008 1/m curve, a parabola over 6 m to 1e-6 m) and
leaves ~0.005 1/m of curvature noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from companion.planning.errors import RouteError
from companion.planning.mapdata import MapLane, VineyardMap
from companion.planning.vehicle import RoverGeometry

FloatArray = NDArray[np.float64]
SIDES = ("start", "end")


@dataclass(frozen=True, eq=False)
class LanePass:
    """One lane, driven from its start-side mouth to its end-side mouth (`line`, local frame).
    `key` = (parcel, lane)."""

    parcel: int
    lane: int
    rows: tuple[int, ...]
    line: FloatArray
    spacing_m: float
    width_m: float
    min_clearance_m: float

    @property
    def key(self) -> tuple[int, int]:
        return (self.parcel, self.lane)

    @property
    def length_m(self) -> float:
        return float(np.hypot(*np.diff(self.line, axis=0).T).sum())

    def mouth(self, side: str) -> FloatArray:
        return self.line[0] if side == "start" else self.line[-1]

    def outward_rad(self, side: str) -> float:
        """Heading out of the lane at `side`'s mouth."""
        d = self.line[0] - self.line[1] if side == "start" else self.line[-1] - self.line[-2]
        return math.atan2(d[1], d[0])

    def exit_pose(self, side: str) -> FloatArray:
        m = self.mouth(side)
        return np.array([m[0], m[1], self.outward_rad(side)])

    def entry_pose(self, side: str) -> FloatArray:
        m = self.mouth(side)
        return np.array([m[0], m[1], self.outward_rad(side) + math.pi])

    def driven(self, from_side: str) -> FloatArray:
        """The line in driving order when entered at `from_side`."""
        return self.line if from_side == "start" else self.line[::-1]


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / max(float(np.hypot(*v)), 1e-12), float)


def _end_tangent(c: FloatArray, at_start: bool, fit_m: float = 3.0) -> FloatArray:
    """Unit tangent pointing out of the line at one end, from a straight fit over its last
    `fit_m` (the map's points are a few cm noisy)."""
    pts = c if not at_start else c[::-1]
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts[::-1], axis=0).T))])
    tail = pts[::-1][d <= fit_m]
    if len(tail) < 2:
        tail = pts[-2:][::-1]
    centred = tail - tail.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    t = vt[0]
    if np.dot(t, pts[-1] - pts[0]) < 0:
        t = -t
    return _unit(t)


def smooth_line(c: FloatArray, window_m: float = 6.0, spacing_m: float = 0.5) -> FloatArray:
    """The polyline resampled every `spacing_m` of arc length and smoothed by a local
    quadratic fit over `window_m` (module docstring); its ends stay where they were."""
    d = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
    total = float(d[-1])
    n = max(2, math.ceil(total / spacing_m) + 1)
    window = 2 * int(window_m / spacing_m / 2.0) + 1  # odd
    if window < 5 or n < window:
        return c  # too short to smooth, or no smoothing asked for
    s = np.linspace(0.0, total, n)
    x = savgol_filter(np.interp(s, d, c[:, 0]), window, 2, mode="interp")
    y = savgol_filter(np.interp(s, d, c[:, 1]), window, 2, mode="interp")
    return np.column_stack([x, y])


def centre_in_gap(m: VineyardMap, geometry: RoverGeometry, c: FloatArray,
                  reach_m: float = 0.15) -> FloatArray:
    """The lane line moved sideways by the constant offset (within +-reach_m, 1 cm steps) that
    gives the footprint the most clearance along it: canopies are not symmetric about their
    axes, and in a 1.8 m spacing a few centimetres matter."""
    if len(c) < 3:
        return c
    t = np.gradient(c, axis=0)
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
    n = np.column_stack([-t[:, 1], t[:, 0]])
    th = np.arctan2(t[:, 1], t[:, 0])
    offs = np.arange(-reach_m, reach_m + 1e-9, 0.01)
    px = c[:, 0][None, :] + offs[:, None] * n[:, 0][None, :]
    py = c[:, 1][None, :] + offs[:, None] * n[:, 1][None, :]
    score = m.field.disc_clearance(px, py, np.broadcast_to(th, px.shape), geometry).min(axis=1)
    best = float(offs[int(np.argmax(score))])
    return np.asarray(c + best * n, float)


def lane_passes(m: VineyardMap, geometry: RoverGeometry, mouth_extra_m: float = 0.2,
                step_m: float = 0.5, centre_reach_m: float = 0.15,
                smooth_window_m: float = 6.0) -> list[LanePass]:
    """Every corridor of the map as a LanePass (module docstring); RouteError when the vehicle
    does not fit a lane or no mouth fits in the headland. `centre_reach_m`: how far
    `centre_in_gap` may move the line sideways (0: the mid-line of the row axes, as the
    quadrotor flies it, farthest from both axes)."""
    rows = {r.id: r for r in m.rows}
    out = []
    reach = m.reading.row_end_keepout_m + 0.5 * geometry.length_m + mouth_extra_m
    for lane in m.lanes:
        if len(lane.centre) < 2:
            continue
        line = smooth_line(np.asarray(lane.centre, float), smooth_window_m)
        c = centre_in_gap(m, geometry, line, centre_reach_m) if centre_reach_m > 0 else line
        ext = []
        for side in SIDES:
            if side == "start":
                p, t = c[0], _end_tangent(c, True)
                ends = [rows[r].axis[0] for r in lane.rows if r in rows]
            else:
                p, t = c[-1], _end_tangent(c, False)
                ends = [rows[r].axis[-1] for r in lane.rows if r in rows]
            beyond = max([float(np.dot(e - p, t)) for e in ends] + [0.0])
            dist = beyond + reach
            n = max(2, math.ceil(dist / step_m) + 1)
            ext.append(p + np.linspace(0.0, dist, n)[1:, None] * t)
        line = np.vstack([ext[0][::-1], c, ext[1]])
        out.append(_checked(m, geometry, lane, line))
    return out


def _checked(m: VineyardMap, geometry: RoverGeometry, lane: MapLane, line: FloatArray
             ) -> LanePass:
    # footprint along the line every 10 cm, heading along it
    seg = np.diff(line, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    keep = lengths > 1e-9
    seg, lengths, starts = seg[keep], lengths[keep], line[:-1][keep]
    pts, heads = [], []
    for p, d, ln in zip(starts, seg, lengths, strict=True):
        n = max(1, math.ceil(ln / 0.1))
        f = np.arange(n) / n
        pts.append(p + f[:, None] * d)
        heads.append(np.full(n, math.atan2(d[1], d[0])))
    xy = np.vstack([*pts, line[-1:]])
    th = np.concatenate([*heads, heads[-1][-1:]])
    clear = m.field.footprint_clearance(xy[:, 0], xy[:, 1], th, geometry)
    worst = float(clear.min())
    if worst <= 0.0:
        i = int(np.argmin(clear))
        where = "inside the rows" if 0 < i < len(xy) - 1 else "at its mouth"
        raise RouteError(f"lane {lane.lane} of parcel {lane.parcel} (rows {lane.rows[0]}-"
                         f"{lane.rows[1]}): the {geometry.width_m:g} m wide vehicle does not fit "
                         f"{where} (footprint {-worst:.2f} m into an obstacle; free width "
                         f"{lane.width_m:.2f} m)")
    return LanePass(lane.parcel, lane.lane, lane.rows, line, lane.spacing_m, lane.width_m, worst)
