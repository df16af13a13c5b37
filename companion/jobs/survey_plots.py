"""Pictures of a flown survey, like the paper's Figs 9-11 (Mammarella et al. 2022, §2.3):

- `track_3d.png` (Fig. 9): the flight in 3D over the terrain, the survey part (the companion's)
  in colour, take-off and landing (the autopilot's) in grey, the route's waypoints;
- `references.png` (Fig. 10): altitude, heading and bank against their references, with the
  controller's ±10 % constraint band; the lanes shaded;
- `inputs.png` (Fig. 11): throttle, elevator and aileron against their trims and the ±20 %
  limits; the lanes shaded.

matplotlib's Agg backend, each figure rendered in memory and written atomically.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from companion.guidance import Waypoint
from companion.jobs.survey_metrics import StepArrays
from mission_io.atomic import replacing
from mission_io.geo import GeoPoint, LocalFrame
from mission_io.terrain import Terrain


def _figure(size: tuple[float, float]) -> object:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=110)


def _write(fig: object, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")  # type: ignore[attr-defined]
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(buffer.getvalue())


def _shade_lanes(ax: object, spans: Sequence[tuple[float, float]]) -> None:
    for i, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color="tab:blue", alpha=0.08,  # type: ignore[attr-defined]
                   label="lanes" if i == 0 else None)


def lane_spans(a: StepArrays, masks: Sequence[np.ndarray]) -> list[tuple[float, float]]:
    spans = []
    for mask in masks:
        if mask.any():
            t = a.time_s[mask]
            spans.append((float(t[0]), float(t[-1])))
    return spans


def track_3d(path: Path, track: np.ndarray, survey: StepArrays, waypoints: Sequence[Waypoint],
             home: GeoPoint, home_ned_m: tuple[float, float, float],
             terrain: Terrain | None) -> None:
    """`track`: (n, 4) time_s, north_m, east_m, altitude AMSL of every state."""
    fig = _figure((9.0, 7.0))
    ax = fig.add_subplot(1, 1, 1, projection="3d")  # type: ignore[attr-defined]
    north = np.concatenate([track[:, 1], [w.north_m for w in waypoints]])
    east = np.concatenate([track[:, 2], [w.east_m for w in waypoints]])
    n0, n1 = float(north.min()) - 30, float(north.max()) + 30
    e0, e1 = float(east.min()) - 30, float(east.max()) + 30
    gn, ge = np.meshgrid(np.linspace(n0, n1, 40), np.linspace(e0, e1, 40), indexing="ij")
    ground = np.full(gn.shape, home.alt_m)
    if terrain is not None:
        frame = LocalFrame.at(home)
        lat = np.empty(gn.shape)
        lon = np.empty(gn.shape)
        for idx in np.ndindex(gn.shape):
            lat[idx], lon[idx] = frame.to_geodetic(float(gn[idx]) - home_ned_m[0],
                                                   float(ge[idx]) - home_ned_m[1])
        try:
            ground = terrain.heights_m(lat, lon)
        except ValueError:  # the picture is wider than the DEM: flat at home
            ground = np.full(gn.shape, home.alt_m)
    ax.plot_surface(ge, gn, ground, cmap="YlGn", alpha=0.5, linewidth=0)
    ax.plot(track[:, 2], track[:, 1], track[:, 3], color="0.55", lw=0.8,
            label="autopilot (take-off, landing)")
    if survey.size:
        ax.plot(survey.x[:, 1], survey.x[:, 0], survey.x[:, 2], color="tab:red", lw=1.4,
                label="companion (TRMPC)")
    ax.scatter([w.east_m for w in waypoints], [w.north_m for w in waypoints],
               [w.height_m for w in waypoints], color="k", s=12, label="route waypoints")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("altitude AMSL (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("flight over the terrain")
    _write(fig, path)


def references(path: Path, a: StepArrays, state_bounds: np.ndarray,
               spans: Sequence[tuple[float, float]]) -> None:
    fig = _figure((10.0, 8.0))
    axes = [fig.add_subplot(3, 1, i + 1) for i in range(3)]  # type: ignore[attr-defined]
    t = a.time_s
    h_bound = float(state_bounds[4])
    psi_bound = float(state_bounds[9])
    phi_bound = float(state_bounds[8])
    yaw_err = (a.x[:, 8] - a.yaw_ref_rad + math.pi) % (2 * math.pi) - math.pi
    rows = (
        ("altitude AMSL (m)", a.x[:, 2], a.height_ref_m, h_bound),
        ("heading (deg)", np.degrees(a.yaw_ref_rad + yaw_err), np.degrees(a.yaw_ref_rad),
         math.degrees(psi_bound)),
        ("bank (deg)", np.degrees(a.x[:, 6]), np.degrees(a.x_ref[:, 6]),
         math.degrees(phi_bound)),
    )
    for ax, (label, actual, ref, bound) in zip(axes, rows, strict=True):
        _shade_lanes(ax, spans)
        ax.fill_between(t, ref - bound, ref + bound, color="tab:orange", alpha=0.15,
                        label="±10 % constraint")
        ax.plot(t, ref, color="tab:orange", lw=1.0, label="reference")
        ax.plot(t, actual, color="tab:red", lw=1.0, label="flown")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("vehicle time (s)")
    axes[0].set_title("states against their references (the companion's survey)")
    _write(fig, path)


def inputs(path: Path, a: StepArrays, input_bounds: np.ndarray,
           spans: Sequence[tuple[float, float]]) -> None:
    fig = _figure((10.0, 8.0))
    axes = [fig.add_subplot(3, 1, i + 1) for i in range(3)]  # type: ignore[attr-defined]
    t = a.time_s
    rows = (("throttle", a.inputs[:, 0], a.trim_inputs[:, 0], float(input_bounds[0]), 1.0),
            ("elevator (deg)", a.inputs[:, 1], a.trim_inputs[:, 1], float(input_bounds[1]),
             180 / math.pi),
            ("aileron (deg)", a.inputs[:, 2], a.trim_inputs[:, 2], float(input_bounds[2]),
             180 / math.pi))
    for ax, (label, u, trim, bound, scale) in zip(axes, rows, strict=True):
        _shade_lanes(ax, spans)
        ax.fill_between(t, (trim - bound) * scale, (trim + bound) * scale, color="tab:orange",
                        alpha=0.15, label="±20 % limit")
        ax.plot(t, trim * scale, color="tab:orange", lw=1.0, label="trim")
        ax.plot(t, u * scale, color="tab:red", lw=0.8, label="commanded")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("vehicle time (s)")
    axes[0].set_title("inputs against their limits (the companion's survey)")
    _write(fig, path)


def write_all(out: Path, track: np.ndarray, survey: StepArrays, masks: Sequence[np.ndarray],
              waypoints: Sequence[Waypoint], home: GeoPoint,
              home_ned_m: tuple[float, float, float], terrain: Terrain | None,
              state_bounds: np.ndarray, input_bounds: np.ndarray) -> list[str]:
    """All three pictures into `out`; returns their names (none without a survey step)."""
    if survey.size == 0:
        return []
    spans = lane_spans(survey, masks)
    track_3d(out / "track_3d.png", track, survey, waypoints, home, home_ned_m, terrain)
    references(out / "references.png", survey, state_bounds, spans)
    inputs(out / "inputs.png", survey, input_bounds, spans)
    return ["track_3d.png", "references.png", "inputs.png"]


__all__ = ["inputs", "lane_spans", "references", "track_3d", "write_all"]

