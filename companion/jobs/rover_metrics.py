"""What a rover drive measured: metrics.json's rover part and the track in the map's frame.

Measured on the track the vehicle reported (its ODOMETRY, ACTUATOR_OUTPUT_STATUS and slip
figures, one row per control step), in the map's CRS, against the map and the route:

- cross-track error per lane and per turn: the CoG's distance from the route's reference
  polyline, RMS and max, over the steps whose projection lies on that segment;
- clearance: the smallest distance of the 1.5 x 1.0 m footprint (its outline every 5 cm,
  `companion.planning.clearance`) from a row's canopy (the grid's row cells) and from outside
  the parcel (its outside cells), each on its own: negative would be an overlap;
- slip: the vehicle's own per-wheel slip ratio (NAMED_VALUE_FLOAT SLIP_FL..RR, when it sends
  them), overall and where the steering had stood still (within `settled_tol_rad` over the
  `settled_window_s` before), against the QP's tolerance eps;
- steering and wheels against their limits (angle, rate, speed), measured and commanded;
- the controller's step time (CPU and wall, µs; the QP included) and the durations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from companion.jobs.rover import RoverReport
from companion.jobs.rover_link import STEP_COLUMNS
from companion.planning.clearance import ClearanceField
from companion.planning.mapdata import VineyardMap
from companion.rover4ws import RoverGeometry

FloatArray = NDArray[np.float64]


def col(log: FloatArray, name: str) -> FloatArray:
    return np.asarray(log[:, STEP_COLUMNS.index(name)], float)


@dataclass(frozen=True, eq=False)
class MapTrack:
    """The logged steps in the map's CRS: x, y (m) and theta (counter-clockwise from grid
    east), and the route's reference point at each step's projection (x_ref, y_ref)."""

    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    theta_rad: FloatArray
    lat_deg: FloatArray
    lon_deg: FloatArray


def map_track(report: RoverReport) -> MapTrack:
    log = report.log
    f = report.frames
    e, n, th = col(log, "east_m"), col(log, "north_m"), col(log, "theta_rad")
    x, y = f.map_from_local(e, n)
    theta = f.map_heading(e, n, th)
    lat = np.empty(len(e))
    lon = np.empty(len(e))
    for i, (north, east) in enumerate(zip(n, e, strict=True)):
        lat[i], lon[i] = f.frame.to_geodetic(float(north), float(east))
    return MapTrack(col(log, "time_s"), x, y, theta, lat, lon)


def distance_to_polyline(px: FloatArray, py: FloatArray, lx: FloatArray, ly: FloatArray,
                         chunk: int = 256) -> FloatArray:
    """Each point's distance from the polyline (lx, ly)."""
    ax, ay = lx[:-1], ly[:-1]
    dx, dy = np.diff(lx), np.diff(ly)
    ll = np.maximum(dx * dx + dy * dy, 1e-18)
    out = np.empty(len(px))
    for i in range(0, len(px), chunk):
        qx, qy = px[i:i + chunk, None], py[i:i + chunk, None]
        f = np.clip(((qx - ax) * dx + (qy - ay) * dy) / ll, 0.0, 1.0)
        d2 = (qx - ax - f * dx) ** 2 + (qy - ay - f * dy) ** 2
        out[i:i + chunk] = np.sqrt(d2.min(axis=1))
    return out


def steering_settled(t_s: FloatArray, delta_front: FloatArray, delta_rear: FloatArray,
                     window_s: float, tol_rad: float) -> NDArray[np.bool_]:
    """True where both axles stayed within `tol_rad` (max - min) over the `window_s` before
    (trailing window over the samples; samples are at a steady rate)."""
    if len(t_s) < 2:
        return np.zeros(len(t_s), bool)
    dt = float(np.median(np.diff(t_s)))
    n = max(1, round(window_s / dt))
    ok = np.ones(len(t_s), bool)
    for d in (delta_front, delta_rear):
        d = np.nan_to_num(d, nan=0.0)
        # trailing window: origin shifts the centred filter to cover [k - n + 1, k]
        hi = ndimage.maximum_filter1d(d, n, origin=(n - 1) // 2, mode="nearest")
        lo = ndimage.minimum_filter1d(d, n, origin=(n - 1) // 2, mode="nearest")
        ok &= (hi - lo) <= tol_rad
    ok[: n - 1] = False
    return ok


def _stats(values: FloatArray) -> dict[str, float | None]:
    if values.size == 0:
        return {"rms": None, "max": None}
    return {"rms": round(float(np.sqrt(np.mean(values ** 2))), 4),
            "max": round(float(np.abs(values).max()), 4)}


def _q(values: FloatArray, q: float) -> float | None:
    return None if values.size == 0 else round(float(np.percentile(values, q)), 2)


def clearances(vmap: VineyardMap, geometry: RoverGeometry, track: MapTrack
               ) -> dict[str, Any]:
    """The footprint's smallest clearance from the rows' canopy and from outside the parcel."""
    v = vmap.values
    lx = track.x_m - vmap.origin_xy[0]
    ly = track.y_m - vmap.origin_xy[1]
    out: dict[str, Any] = {"footprint_m": [geometry.length_m, geometry.width_m]}
    for name, mask in (("rows", vmap.grid == v["row"]), ("boundary", vmap.grid == v["outside"])):
        if not mask.any() or not len(lx):
            out[name] = None
            continue
        field = ClearanceField(np.asarray(mask), vmap.resolution_m)
        clear = field.footprint_clearance(lx, ly, track.theta_rad, geometry)
        i = int(np.argmin(clear))
        out[name] = {"min_clearance_m": round(float(clear[i]), 3),
                     "at_time_s": round(float(track.t_s[i]), 2),
                     "at_lat_deg": round(float(track.lat_deg[i]), 8),
                     "at_lon_deg": round(float(track.lon_deg[i]), 8),
                     "touched": bool(clear[i] <= 0.0)}
    return out


def rover_metrics(report: RoverReport, vmap: VineyardMap, geometry: RoverGeometry,
                  slip_tolerance: float, settled_window_s: float = 0.5,
                  settled_tol_rad: float = math.radians(0.5), track: MapTrack | None = None
                  ) -> dict[str, Any]:
    """metrics.json's rover part (module docstring); `track`: `map_track(report)` if known."""
    log = report.log
    route = report.route
    track = track if track is not None else map_track(report)
    s = col(log, "s_m")
    segments: list[dict[str, Any]] = []
    lane_errors: list[FloatArray] = []
    for seg in route.segments:
        s0, s1 = float(report.local_s_m[seg.i0]), float(report.local_s_m[seg.i1])
        inside = (s >= s0) & (s <= s1)
        lx, ly = route.x_m[seg.i0:seg.i1 + 1], route.y_m[seg.i0:seg.i1 + 1]
        err = distance_to_polyline(track.x_m[inside], track.y_m[inside], lx, ly)
        t_in = track.t_s[inside]
        entry: dict[str, Any] = {"segment": seg.index, "kind": seg.kind, "label": seg.label,
                                 "cross_track_m": _stats(err),
                                 "duration_s": round(float(np.ptp(t_in)), 2) if t_in.size
                                 else 0.0, "length_m": round(s1 - s0, 2)}
        if seg.kind == "lane":
            lane_errors.append(err)
            result = next((ln for ln in report.lanes if ln.lane == seg.lane), None)
            entry.update(lane=seg.lane, parcel=seg.parcel,
                         driven=None if result is None else result.driven)
        segments.append(entry)
    lanes_err = np.concatenate(lane_errors) if lane_errors else np.zeros(0)
    out: dict[str, Any] = {
        "route": {
            "source": route.source, "planned_here": report.planned,
            "planning_s": None if report.planning_s is None else round(report.planning_s, 3),
            "planned_from": {"x_m": round(report.planned_from[0], 3),
                             "y_m": round(report.planned_from[1], 3),
                             "theta_rad": round(report.planned_from[2], 4),
                             "crs": route.crs.to_string()},
            "length_m": round(route.length_m, 2),
            "planned_duration_s": round(route.duration_s, 2),
            "lanes": [seg.lane for seg in route.lanes],
            "truncated_to_lanes": route.summary.get("truncated_to_lanes"),
        },
        "lanes": {"driven": report.lanes_driven, "of": len(report.lanes),
                  "results": [{"lane": ln.lane, "parcel": ln.parcel, "driven": ln.driven,
                               "reason": ln.reason} for ln in report.lanes]},
        "cross_track_m": {"lanes": _stats(lanes_err), "segments": segments},
        "clearance": clearances(vmap, geometry, track),
        "steering": _steering(log, geometry),
        "wheels": _wheels(log, geometry),
        "slip": _slip(report, slip_tolerance, settled_window_s, settled_tol_rad),
        "controller_step_us": {
            "cpu": {"median": _q(col(log, "step_cpu_us"), 50),
                    "p99": _q(col(log, "step_cpu_us"), 99),
                    "max": _q(col(log, "step_cpu_us"), 100)},
            "wall": {"median": _q(col(log, "step_wall_us"), 50),
                     "p99": _q(col(log, "step_wall_us"), 99),
                     "max": _q(col(log, "step_wall_us"), 100)},
            "steps": len(log)},
        "qp": {"max_spread": round(float(col(log, "qp_spread").max()), 5) if len(log) else None,
               "fallbacks": int(col(log, "qp_fallback").sum()),
               "slip_tolerance": slip_tolerance},
    }
    job = report.job
    if job is not None:
        out["job"] = {"path": job.path, "mode": job.mode, "handback": job.handback,
                      "handed_back": job.handed_back, "commanded_states": job.commanded_states,
                      "started_s": job.started_s, "commanding_s": job.commanding_s,
                      "ended_s": job.ended_s,
                      "driving_s": None if job.ended_s is None or job.commanding_s is None
                      else round(job.ended_s - job.commanding_s, 2)}
    return out


def _steering(log: FloatArray, g: RoverGeometry) -> dict[str, Any]:
    t = col(log, "time_s")
    out: dict[str, Any] = {"limit_deg": round(math.degrees(g.max_steer_rad), 3),
                           "rate_limit_rad_s": g.max_steer_rate_rad_s}
    # "measured": ACTUATOR_OUTPUT_STATUS carried to each state's time (rover_link)
    for name, suffix in (("commanded", "cmd"), ("measured", "meas")):
        d = np.column_stack([col(log, f"delta_front_{suffix}_rad"),
                             col(log, f"delta_rear_{suffix}_rad")])
        ok = np.all(np.isfinite(d), axis=1)
        d, tt = d[ok], t[ok]
        rate = (np.abs(np.diff(d, axis=0)) / np.maximum(np.diff(tt), 1e-9)[:, None]
                if len(d) > 1 else np.zeros((0, 2)))
        out[name] = {"max_deg": round(float(np.degrees(np.abs(d).max())), 3) if len(d) else None,
                     "max_rate_rad_s": round(float(rate.max()), 3) if rate.size else None}
    out["saturated_steps"] = int(col(log, "steer_saturated").sum())
    out["rate_limited_steps"] = int(col(log, "steer_rate_limited").sum())
    return out


def _wheels(log: FloatArray, g: RoverGeometry) -> dict[str, Any]:
    names = ("fl", "fr", "rl", "rr")
    cmd = np.column_stack([col(log, f"wheel_{w}_cmd_rad_s") for w in names])
    meas = np.column_stack([col(log, f"wheel_{w}_rad_s") for w in names])
    dist = np.column_stack([col(log, f"dist_{w}_m") for w in names])
    return {"limit_rad_s": g.max_wheel_speed_rad_s,
            "max_commanded_rad_s": round(float(np.abs(cmd).max()), 3) if len(cmd) else None,
            "max_measured_rad_s": round(float(np.abs(meas).max()), 3) if len(meas) else None,
            "distance_m": {w: round(float(dist[-1, i] - dist[0, i]), 3) if len(dist) else None
                           for i, w in enumerate(names)}}


def _slip(report: RoverReport, eps: float, window_s: float, tol_rad: float) -> dict[str, Any]:
    slip = report.slip
    if not len(slip):
        return {"source": None, "note": "the vehicle sent no SLIP_FL..SLIP_RR "
                "NAMED_VALUE_FLOAT: its slip is not known here"}
    log = report.log
    t = col(log, "time_s")
    settled = steering_settled(t, col(log, "delta_front_meas_rad"),
                               col(log, "delta_rear_meas_rad"), window_s, tol_rad)
    moving = np.abs(col(log, "speed_m_s")) > 0.05
    k = np.clip(np.searchsorted(t, slip[:, 0], side="right") - 1, 0, max(len(t) - 1, 0))
    ok = settled[k] & moving[k] & (slip[:, 0] >= t[0]) if len(t) else np.zeros(len(slip), bool)
    worst = np.abs(slip[:, 1:]).max(axis=1)
    return {"source": "NAMED_VALUE_FLOAT SLIP_FL..SLIP_RR (the vehicle's own slip ratio)",
            "samples": len(slip), "epsilon": eps,
            "max_abs": round(float(worst.max()), 5),
            "p99_abs": round(float(np.percentile(worst, 99)), 5),
            "steering_settled": {
                "window_s": window_s, "tolerance_deg": round(math.degrees(tol_rad), 3),
                "samples": int(ok.sum()),
                "max_abs": round(float(worst[ok].max()), 5) if ok.any() else None,
                "median_abs": round(float(np.median(worst[ok])), 5) if ok.any() else None,
                "fraction_above_epsilon": round(float(np.mean(worst[ok] > eps)), 4)
                if ok.any() else None}}


__all__ = ["MapTrack", "clearances", "col", "distance_to_polyline", "map_track",
           "rover_metrics", "steering_settled"]
