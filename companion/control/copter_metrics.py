"""How a quadrotor flight went against its reference and the rows: the figures the issue's
closed loops are judged on (height above the terrain and speed on the lanes, distance from
the row axes, the return leg's clearance over the canopy, landing at home, the inputs
against their limits, and the control effort by phase — the paper's Fig. 21 shows more
effort in the turns).

Inputs are arrays, whoever recorded them: a closed loop on the own model
(`companion.control.copter_loop`) or a SITL's telemetry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.copter_mpc import CopterDesign
from companion.guidance.clearance import CanopyRow, Ground
from companion.guidance.copter_reference import CopterPhase, CopterReference


@dataclass(frozen=True, slots=True)
class Effort:
    """Control effort over some steps: the torques' RMS over their full scales (τ_φ, τ_θ,
    τ_ψ together) and the RMS rate of change of the collective (N/s)."""

    torque_rms: float
    thrust_rate_rms_n_s: float
    steps: int


@dataclass(frozen=True, slots=True)
class CopterFlightMetrics:
    lane_steps: int  # steps on a lane between the rows' ends
    lane_height_error_max_m: float  # |height above the terrain − the reference's| there
    lane_speed_min_m_s: float
    lane_speed_max_m_s: float
    lane_cross_track_max_m: float  # horizontal distance from the reference position there
    min_row_distance_m: float  # from any row axis, wherever below canopy top + 1 m
    return_min_clearance_m: float | None  # over the canopy (or the ground) on the return
    landing_distance_m: float  # horizontal, from home at the end
    final_height_agl_m: float
    input_limit_ratio_max: float  # the worst |input − limit centre| / half range (≤ 1: in)
    motor_thrust_min_n: float  # of the commanded wrench's allocation
    motor_thrust_max_n: float
    effort_lanes: Effort
    effort_turns: Effort


def _effort(inputs: np.ndarray, full_scale: np.ndarray, dt_s: float, mask: np.ndarray
            ) -> Effort:
    torque = inputs[:, 1:] / full_scale[1:]
    rate = np.concatenate([[0.0], np.diff(inputs[:, 0]) / dt_s])
    if not np.any(mask):
        return Effort(0.0, 0.0, 0)
    return Effort(float(np.sqrt(np.mean(np.sum(torque[mask] ** 2, axis=1)))),
                  float(np.sqrt(np.mean(rate[mask] ** 2))), int(np.count_nonzero(mask)))


def flight_metrics(states: np.ndarray, inputs: np.ndarray, reference_index: np.ndarray,
                   reference: CopterReference, rows: Sequence[CanopyRow], ground: Ground,
                   design: CopterDesign, canopy_margin_m: float = 1.0) -> CopterFlightMetrics:
    """`states` (K × 12, `quadrotor` order) and `inputs` (K × 4) per step, the reference
    sample each step tracked; `rows` and `ground` the vineyard's."""
    tr = reference.trajectory
    k = np.clip(np.asarray(reference_index, dtype=int), 0, tr.samples - 1)
    n, e = states[:, 0], states[:, 1]
    height = reference.origin_alt_m - states[:, 2]
    agl = height - np.asarray(ground(n, e), dtype=float)
    dist = np.full(n.size, np.inf)
    beside_any = np.zeros(n.size, dtype=bool)
    top = np.zeros(n.size)
    for row in rows:
        d, t, beside = row.project(n, e)
        closer = d < dist
        dist = np.where(closer, d, dist)
        top = np.where(closer, t, top)
        beside_any |= beside & (d <= 1.5 * max(1.0, row.half_width_m))
    phase = reference.phase[k]
    lane = (phase == int(CopterPhase.LANE)) & beside_any
    speed = np.linalg.norm(states[:, 3:6], axis=1)
    ref_pos = tr.position_ned_m[k]
    cross = np.linalg.norm(states[:, :2] - ref_pos[:, :2], axis=1)
    low = agl < top + canopy_margin_m
    near = low & beside_any
    ret = phase == int(CopterPhase.RETURN)
    clearance = None
    if np.any(ret):
        over = agl[ret].copy()
        for row in rows:
            covered, t = row.canopy_cover(n[ret], e[ret])
            over = np.where(covered, np.minimum(over, agl[ret] - t), over)
        clearance = float(np.min(over))
    lower, upper = design.input_lower, design.input_upper
    centre, half = (upper + lower) / 2, (upper - lower) / 2
    motors = inputs @ design.mixer_inverse.T
    home = np.asarray(reference.home_ne_m)
    full_scale = np.maximum(np.abs(lower), np.abs(upper))
    turns = phase == int(CopterPhase.TURN)
    return CopterFlightMetrics(
        int(np.count_nonzero(lane)),
        float(np.max(np.abs(agl[lane] - tr.height_agl_m[k[lane]]))) if np.any(lane) else 0.0,
        float(np.min(speed[lane])) if np.any(lane) else 0.0,
        float(np.max(speed[lane])) if np.any(lane) else 0.0,
        float(np.max(cross[lane])) if np.any(lane) else 0.0,
        float(np.min(dist[near])) if np.any(near) else float("inf"),
        clearance,
        float(np.linalg.norm(states[-1, :2] - home)),
        float(agl[-1]),
        float(np.max(np.abs(inputs - centre) / half)),
        float(np.min(motors)), float(np.max(motors)),
        _effort(inputs, full_scale, tr.dt_s, lane),
        _effort(inputs, full_scale, tr.dt_s, turns))
