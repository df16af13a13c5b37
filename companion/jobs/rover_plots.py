"""The rover run's pictures, like the paper's Figs 18-19 (Mammarella et al. 2022, §4.1.2):

- track.png: the route's reference and the driven track over the occupancy map, and the first
  headland turn zoomed with the footprint drawn every second (Fig. 18);
- states.png: x, y and heading against time, driven and the reference at the rover's
  projection on it (Fig. 19, top);
- steering.png: front and rear axle angles, commanded and measured (Fig. 19, middle);
- wheels.png: the four wheel speeds, commanded and measured (Fig. 19, bottom).

Map coordinates are metres from the map's north-west corner (as `route.png`'s), headings in
degrees counter-clockwise from grid east, steering positive left. PNG bytes, Agg backend.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from companion.jobs.rover import RoverReport
from companion.jobs.rover_metrics import MapTrack, col
from companion.planning.mapdata import VineyardMap
from companion.planning.pictures import GRID_COLOURS, KIND_COLOURS
from companion.rover4ws import RoverGeometry

FloatArray = NDArray[np.float64]
WHEELS = ("fl", "fr", "rl", "rr")


def _png(fig: plt.Figure) -> bytes:
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _map_axes(ax: plt.Axes, vmap: VineyardMap, report: RoverReport, track: MapTrack,
              zoom: tuple[float, float, float, float] | None, geometry: RoverGeometry) -> None:
    h, w = vmap.grid.shape
    res = vmap.resolution_m
    ox, oy = vmap.origin_xy
    ax.imshow(vmap.grid, cmap=GRID_COLOURS, vmin=-0.5, vmax=4.5,
              extent=(0.0, w * res, -h * res, 0.0), interpolation="nearest", origin="upper")
    route = report.route
    for seg in route.segments:
        sl = slice(seg.i0, seg.i1 + 1)
        ax.plot(route.x_m[sl] - ox, route.y_m[sl] - oy, color=KIND_COLOURS.get(seg.kind, "k"),
                lw=0.9 if zoom is None else 1.4, ls="--", label=None)
    ax.plot(track.x_m - ox, track.y_m - oy, color="k", lw=0.6 if zoom is None else 1.0)
    ax.plot(track.x_m[:1] - ox, track.y_m[:1] - oy, "o", color="#43a047", mec="k", ms=6)
    if zoom is not None:
        ax.set_xlim(zoom[0], zoom[1])
        ax.set_ylim(zoom[2], zoom[3])
        body = np.array([[0.5 * geometry.length_m, 0.5 * geometry.width_m],
                         [-0.5 * geometry.length_m, 0.5 * geometry.width_m],
                         [-0.5 * geometry.length_m, -0.5 * geometry.width_m],
                         [0.5 * geometry.length_m, -0.5 * geometry.width_m],
                         [0.5 * geometry.length_m, 0.5 * geometry.width_m]])
        t = track.t_s
        if len(t):
            for i in np.searchsorted(t, np.arange(t[0], t[-1], 1.0)):
                x, y, th = track.x_m[i] - ox, track.y_m[i] - oy, track.theta_rad[i]
                if not (zoom[0] <= x <= zoom[1] and zoom[2] <= y <= zoom[3]):
                    continue
                c, s = np.cos(th), np.sin(th)
                ax.plot(x + c * body[:, 0] - s * body[:, 1], y + s * body[:, 0] + c * body[:, 1],
                        color="#455a64", lw=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, from the map's west edge)")
    ax.set_ylabel("y (m, from the map's north edge)")


def track_picture(report: RoverReport, vmap: VineyardMap, track: MapTrack,
                  geometry: RoverGeometry) -> bytes:
    fig, axes = plt.subplots(1, 2, figsize=(15, 6.5), gridspec_kw={"width_ratios": [2, 1]})
    _map_axes(axes[0], vmap, report, track, None, geometry)
    axes[0].set_title(f"reference (dashed: lanes blue, turns orange, transits purple) and the "
                      f"driven track (black): {report.lanes_driven}/{len(report.lanes)} lanes")
    route = report.route
    turn = next((s for s in route.segments if s.kind == "turn"), None)
    if turn is None:
        turn = next((s for s in route.segments if s.kind == "transit"), None)
    if turn is not None:
        ox, oy = vmap.origin_xy
        x = route.x_m[turn.i0:turn.i1 + 1] - ox
        y = route.y_m[turn.i0:turn.i1 + 1] - oy
        r = max(float(np.ptp(x)), float(np.ptp(y))) * 0.5 + 4.0
        cx, cy = float(x.mean()), float(y.mean())
        _map_axes(axes[1], vmap, report, track, (cx - r, cx + r, cy - r, cy + r), geometry)
        axes[1].set_title(f"{turn.label}: footprint every 1 s")
    else:
        axes[1].axis("off")
    return _png(fig)


def _reference_at(report: RoverReport) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The reference (map CRS) at each step's projection (arc length s)."""
    s = col(report.log, "s_m")
    route = report.route
    ls = report.local_s_m
    keep = np.concatenate([[True], np.diff(ls) > 1e-9])
    ls, x, y, th = ls[keep], route.x_m[keep], route.y_m[keep], np.unwrap(route.theta_rad[keep])
    return np.interp(s, ls, x), np.interp(s, ls, y), np.interp(s, ls, th)


def states_picture(report: RoverReport, vmap: VineyardMap, track: MapTrack) -> bytes:
    xr, yr, thr = _reference_at(report)
    ox, oy = vmap.origin_xy
    t = track.t_s - (track.t_s[0] if len(track.t_s) else 0.0)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for ax, actual, ref, label in (
            (axes[0], track.x_m - ox, xr - ox, "x (m)"),
            (axes[1], track.y_m - oy, yr - oy, "y (m)"),
            (axes[2], np.degrees(np.unwrap(track.theta_rad)), np.degrees(thr),
             "heading (deg, CCW from east)")):
        ax.plot(t, ref, color="#1565c0", ls="--", lw=1.0, label="reference")
        ax.plot(t, actual, color="k", lw=0.8, label="driven")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("time since the job started (s)")
    return _png(fig)


def steering_picture(report: RoverReport) -> bytes:
    log = report.log
    t = col(log, "time_s")
    t = t - (t[0] if len(t) else 0.0)
    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for ax, axle in zip(axes, ("front", "rear"), strict=True):
        ax.plot(t, np.degrees(col(log, f"delta_{axle}_cmd_rad")), color="#ef6c00", lw=1.0,
                label="commanded")
        ax.plot(t, np.degrees(col(log, f"delta_{axle}_meas_rad")), color="k", lw=0.7,
                ls="--", label="measured")
        ax.set_ylabel(f"{axle} axle (deg, + left)")
        ax.axhline(23.0, color="#c62828", lw=0.5)
        ax.axhline(-23.0, color="#c62828", lw=0.5)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("time since the job started (s)")
    return _png(fig)


def wheels_picture(report: RoverReport) -> bytes:
    log = report.log
    t = col(log, "time_s")
    t = t - (t[0] if len(t) else 0.0)
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    for ax, w in zip(axes, WHEELS, strict=True):
        ax.plot(t, col(log, f"wheel_{w}_cmd_rad_s"), color="#ef6c00", lw=1.0, label="commanded")
        ax.plot(t, col(log, f"wheel_{w}_rad_s"), color="k", lw=0.7, ls="--", label="measured")
        ax.set_ylabel(f"{w} (rad/s)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("time since the job started (s)")
    return _png(fig)


def pictures(report: RoverReport, vmap: VineyardMap, track: MapTrack,
             geometry: RoverGeometry) -> dict[str, bytes]:
    """{file name: PNG bytes} (module docstring)."""
    if not len(report.log):
        return {}
    return {"track.png": track_picture(report, vmap, track, geometry),
            "states.png": states_picture(report, vmap, track),
            "steering.png": steering_picture(report),
            "wheels.png": wheels_picture(report)}


__all__ = ["pictures", "states_picture", "steering_picture", "track_picture",
           "wheels_picture"]
