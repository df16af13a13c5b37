"""Pictures of a quadrotor flight, like the paper's Figs 20-21 (Mammarella et al. 2022,
§4.2.2): the track in 2D over the rows' canopy with the first headland turn zoomed and in 3D
over the canopy and the ground; the reference against the flown states; the thrust and
torques with their limits, the turns shaded (where the effort is).

Inputs are what the job recorded (`CopterPlan`, and per commanded step: time, 12-state,
wrench, reference sample); PNG bytes out, written by the caller atomically.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from companion.control.copter_mpc import CopterDesign
from companion.guidance.copter_reference import CopterPhase
from companion.jobs.copter_plan import CopterPlan


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def _rows_2d(ax: Axes, plan: CopterPlan) -> None:
    for row in plan.rows:
        axis = row.axis_ne_m
        ax.plot(axis[:, 1], axis[:, 0], color="#2e7d32", lw=0.8)
        d = np.gradient(axis, axis=0)
        normal = np.column_stack([-d[:, 1], d[:, 0]])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
        left, right = axis + row.half_width_m * normal, axis - row.half_width_m * normal
        outline = np.vstack([left, right[::-1], left[:1]])
        ax.fill(outline[:, 1], outline[:, 0], color="#81c784", alpha=0.5, lw=0)


def _turn_window(plan: CopterPlan, index: np.ndarray) -> np.ndarray | None:
    """The steps of the first headland turn (TURN phase between two lanes)."""
    phase = plan.reference.phase[index]
    turn = np.flatnonzero(phase == int(CopterPhase.TURN))
    lane = np.flatnonzero(phase == int(CopterPhase.LANE))
    if turn.size == 0 or lane.size == 0:
        return None
    after = turn[turn > lane[0]]
    if after.size == 0:
        return None
    start = int(after[0])
    end = start
    while end + 1 < phase.size and phase[end + 1] != int(CopterPhase.LANE):
        end += 1
    return np.arange(max(0, start - 100), min(phase.size, end + 100))


def track_png(plan: CopterPlan, states: np.ndarray, index: np.ndarray) -> bytes:
    """Fig. 20 (2D): reference and flown track over the canopy, the first turn zoomed."""
    ref = plan.reference.trajectory.position_ned_m
    window = _turn_window(plan, index)
    fig, axes = plt.subplots(1, 2 if window is not None else 1, figsize=(13, 6),
                             squeeze=False)
    ax = axes[0, 0]
    _rows_2d(ax, plan)
    ax.plot(ref[:, 1], ref[:, 0], "k--", lw=0.8, label="reference")
    ax.plot(states[:, 1], states[:, 0], color="#1565c0", lw=1.0, label="flown")
    ax.plot([0], [0], "r^", ms=8, label="home")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("track over the rows' canopy")
    ax.legend(loc="best", fontsize=8)
    if window is not None:
        zoom = axes[0, 1]
        _rows_2d(zoom, plan)
        k = index[window]
        zoom.plot(ref[k, 1], ref[k, 0], "k--", lw=1.0, label="reference")
        zoom.plot(states[window, 1], states[window, 0], color="#1565c0", lw=1.4,
                  label="flown")
        pad = 1.5
        zoom.set_xlim(states[window, 1].min() - pad, states[window, 1].max() + pad)
        zoom.set_ylim(states[window, 0].min() - pad, states[window, 0].max() + pad)
        zoom.set_aspect("equal")
        zoom.set_title("the first headland turn")
        zoom.set_xlabel("east (m)")
    fig.tight_layout()
    return _png(fig)


def track_3d_png(plan: CopterPlan, states: np.ndarray) -> bytes:
    """Fig. 20 (3D): the track over the canopy (ground to canopy top along each row) and
    the terrain under the flight."""
    fig = plt.figure(figsize=(11, 7))
    ax = fig.add_subplot(projection="3d")
    origin = plan.reference.origin_alt_m
    for row in plan.rows:
        axis = row.axis_ne_m
        ground = plan.ground(axis[:, 0], axis[:, 1])
        top = ground + np.asarray(row.top_agl_m)
        n = np.vstack([axis[:, 0], axis[:, 0]])
        e = np.vstack([axis[:, 1], axis[:, 1]])
        z = np.vstack([ground, top]) - origin
        ax.plot_surface(e, n, z, color="#66bb6a", alpha=0.6, linewidth=0)
    pad = 5.0
    n_grid = np.linspace(states[:, 0].min() - pad, states[:, 0].max() + pad, 40)
    e_grid = np.linspace(states[:, 1].min() - pad, states[:, 1].max() + pad, 40)
    nn, ee = np.meshgrid(n_grid, e_grid, indexing="ij")
    try:
        gg = plan.ground(nn, ee) - origin
        ax.plot_surface(ee, nn, gg, color="#a1887f", alpha=0.25, linewidth=0)
    except ValueError:  # the grid reaches off the DEM: leave the terrain out
        pass
    ref = plan.reference.trajectory.position_ned_m
    ax.plot(ref[:, 1], ref[:, 0], -ref[:, 2], "k--", lw=0.7, label="reference")
    ax.plot(states[:, 1], states[:, 0], -states[:, 2], color="#1565c0", lw=1.2,
            label="flown")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("up from home (m)")
    ax.set_title("track over the canopy and the terrain")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _shade_turns(ax: Axes, t: np.ndarray, phase: np.ndarray) -> None:
    turn = phase == int(CopterPhase.TURN)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], turn.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a], t[min(b, t.size - 1)], color="#ffcc80", alpha=0.4, lw=0)


def states_png(plan: CopterPlan, times_s: np.ndarray, states: np.ndarray,
               index: np.ndarray) -> bytes:
    """Reference against flown: north, east, height above the terrain, speed, roll/pitch,
    yaw (turns shaded)."""
    tr = plan.reference.trajectory
    t = times_s - times_s[0]
    phase = plan.reference.phase[index]
    agl = plan.reference.origin_alt_m - states[:, 2] - plan.ground(states[:, 0], states[:, 1])
    panels = [
        ("north (m)", tr.position_ned_m[index, 0], states[:, 0]),
        ("east (m)", tr.position_ned_m[index, 1], states[:, 1]),
        ("height above terrain (m)", tr.height_agl_m[index], agl),
        ("speed (m/s)", np.linalg.norm(tr.velocity_ned_m_s[index], axis=1),
         np.linalg.norm(states[:, 3:6], axis=1)),
        ("roll, pitch (deg)", None, np.degrees(states[:, 6:8])),
        ("yaw (deg)", np.degrees(np.unwrap(tr.yaw_rad[index])),
         np.degrees(np.unwrap(states[:, 8]))),
    ]
    fig, axes = plt.subplots(len(panels), 1, figsize=(11, 13), sharex=True)
    for ax, (label, reference, flown) in zip(axes, panels, strict=True):
        _shade_turns(ax, t, phase)
        if reference is not None:
            ax.plot(t, reference, "k--", lw=0.8, label="reference")
        ax.plot(t, flown, lw=0.9, label="flown")
        ax.set_ylabel(label)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s); turns shaded")
    fig.tight_layout()
    return _png(fig)


def inputs_png(plan: CopterPlan, design: CopterDesign, times_s: np.ndarray,
               inputs: np.ndarray, index: np.ndarray) -> bytes:
    """Fig. 21: thrust and torques with their limits, the turns shaded."""
    t = times_s - times_s[0]
    phase = plan.reference.phase[index]
    names = ("thrust F_z (N)", "roll torque (N m)", "pitch torque (N m)", "yaw torque (N m)")
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for j, (ax, name) in enumerate(zip(axes, names, strict=True)):
        _shade_turns(ax, t, phase)
        ax.plot(t, inputs[:, j], lw=0.8)
        for limit in (design.input_lower[j], design.input_upper[j]):
            ax.axhline(limit, color="r", ls=":", lw=0.8)
        ax.set_ylabel(name)
    axes[-1].set_xlabel("time (s); turns shaded, limits dotted")
    fig.tight_layout()
    return _png(fig)


__all__ = ["inputs_png", "states_png", "track_3d_png", "track_png"]
