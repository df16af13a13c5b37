"""What a flown survey did, from the companion's record of every controlled step: per lane
and over the whole survey, the tracking errors of h, V and psi against the references, the
cross-track error, the constraint violations of the states (the controller's ±10 % boxes about
the reference's trim) and of the inputs (±20 % of full travel about the trim), the QP solve
times, the fallbacks and the durations. Written to metrics.json by `companion run`.

A step is on lane k when guidance flies one of the lane's legs (its target is one of the lane's
waypoints after the first). The closed-loop tests do not judge these numbers: they judge the
SITL's own recording (tests/plane_support.py); these are what the companion saw.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from companion.control import FlyingWingController
from companion.control.linearize import (
    LATERAL_INPUTS,
    LATERAL_STATES,
    LONGITUDINAL_INPUTS,
    LONGITUDINAL_STATES,
)
from companion.guidance.route import Lane
from companion.jobs.survey_control import SHIFTED, StepRecord

STATE_NAMES = ("u", "w", "q", "theta", "h", "v", "p", "r", "phi", "psi")
INPUT_NAMES = ("throttle", "elevator", "aileron")
_X = np.array(LONGITUDINAL_STATES + LATERAL_STATES)
_U = np.array(LONGITUDINAL_INPUTS + LATERAL_INPUTS)
_YAW_COLUMN = STATE_NAMES.index("psi")


def bounds(controller: FlyingWingController) -> tuple[np.ndarray, np.ndarray]:
    """(state half-widths in STATE_NAMES order, input half-widths in INPUT_NAMES order)."""
    lon, lat = controller.design.longitudinal, controller.design.lateral
    return (np.concatenate([lon.state_bounds, lat.state_bounds]),
            np.concatenate([lon.input_bounds, lat.input_bounds]))


def _wrap(a: np.ndarray) -> np.ndarray:
    out: np.ndarray = (a + np.pi) % (2 * np.pi) - np.pi
    return out


def _stats(values: np.ndarray) -> dict[str, float | None]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {"rms": None, "max_abs": None, "mean": None}
    return {"rms": float(np.sqrt(np.mean(v * v))), "max_abs": float(np.max(np.abs(v))),
            "mean": float(np.mean(v))}


def _quantiles(values: np.ndarray) -> dict[str, float | None]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {"median": None, "p99": None, "max": None}
    return {"median": float(np.median(v)), "p99": float(np.quantile(v, 0.99)),
            "max": float(np.max(v))}


class StepArrays:
    """The records as arrays (one row per controlled step)."""

    def __init__(self, records: Sequence[StepRecord]) -> None:
        n = len(records)
        self.size = n
        self.time_s = np.array([r.time_s for r in records])
        self.x = np.array([r.x for r in records]).reshape(n, 12)
        self.x_air = np.array([r.x_air for r in records]).reshape(n, 12)
        self.x_ref = np.array([r.reference_state for r in records]).reshape(n, 12)
        self.inputs = np.array([r.inputs for r in records]).reshape(n, 3)
        self.trim_inputs = np.array([r.trim_inputs for r in records]).reshape(n, 3)
        self.airspeed_m_s = np.array([r.airspeed_m_s for r in records])
        self.speed_ref_m_s = np.array([r.speed_ref_m_s for r in records])
        self.height_ref_m = np.array([r.height_ref_m for r in records])
        self.yaw_ref_rad = np.array([r.yaw_ref_rad for r in records])
        self.cross_track_m = np.array([r.cross_track_m for r in records])
        self.target = np.array([r.target for r in records], dtype=int)
        self.phase = np.array([r.phase for r in records])
        self.wind = np.array([r.wind_ned_m_s for r in records]).reshape(n, 2)
        self.fallback = np.array([SHIFTED in r.plans for r in records], dtype=bool)
        self.governed = np.array([r.reference_governed for r in records], dtype=bool)
        self.solve_time_s = np.array([r.solve_time_s for r in records])
        self.step_s = np.array([r.step_s for r in records])
        self.limited = np.array([r.limited for r in records], dtype=bool)
        dev = (self.x_air - self.x_ref)[:, _X] if n else np.zeros((0, _X.size))
        if n:
            dev[:, _YAW_COLUMN] = _wrap(dev[:, _YAW_COLUMN])
        self.state_deviation = dev
        self.input_deviation = (self.inputs - self.trim_inputs)[:, _U] if n else np.zeros(
            (0, 3))
        va = self.airspeed_m_s.copy()
        measured = np.isfinite(va)
        # where VFR_HUD gave none, the controller's air-relative speed
        va[~measured] = np.linalg.norm(self.x_air[~measured, 3:6], axis=1) if n else va[
            ~measured]
        self.speed_m_s = va

    def on_lane(self, lane: Lane) -> np.ndarray:
        on = (self.target > lane.first) & (self.target <= lane.last)
        return on & np.isin(self.phase, ("turn", "straight"))


def _segment(a: StepArrays, mask: np.ndarray, xb: np.ndarray, ub: np.ndarray,
             dt_s: float) -> dict[str, Any]:
    steps = int(mask.sum())
    out: dict[str, Any] = {"steps": steps, "duration_s": steps * dt_s}
    if steps == 0:
        return out
    state_ratio = np.abs(a.state_deviation[mask]) / xb
    input_ratio = np.abs(a.input_deviation[mask]) / ub
    out["tracking"] = {
        "height_m": _stats(a.x[mask, 2] - a.height_ref_m[mask]),
        "airspeed_m_s": _stats(a.speed_m_s[mask] - a.speed_ref_m_s[mask]),
        "heading_rad": _stats(_wrap(a.x[mask, 8] - a.yaw_ref_rad[mask])),
        "cross_track_m": _stats(a.cross_track_m[mask]),
    }
    out["violations"] = {
        "state_steps": {n: int(np.sum(state_ratio[:, i] > 1.0))
                        for i, n in enumerate(STATE_NAMES)},
        "input_steps": {n: int(np.sum(input_ratio[:, i] > 1.0 + 1e-9))
                        for i, n in enumerate(INPUT_NAMES)},
        "worst_state_ratio": {n: float(state_ratio[:, i].max())
                              for i, n in enumerate(STATE_NAMES)},
        "worst_input_ratio": {n: float(input_ratio[:, i].max())
                              for i, n in enumerate(INPUT_NAMES)},
    }
    out["solve_time_s"] = _quantiles(a.solve_time_s[mask])
    out["step_time_s"] = _quantiles(a.step_s[mask])
    out["fallback_steps"] = int(a.fallback[mask].sum())
    out["governed_steps"] = int(a.governed[mask].sum())
    out["limited_steps"] = int(a.limited[mask].sum())
    return out


def survey_metrics(records: Sequence[StepRecord], lanes: Sequence[Lane],
                   controller: FlyingWingController,
                   lane_seqs: Sequence[tuple[int, int]]) -> dict[str, Any]:
    """The metrics of the module docstring; `lane_seqs` are each lane's (first, last)
    mission seqs, for the reader."""
    a = StepArrays(records)
    xb, ub = bounds(controller)
    dt = controller.design.model.settings.dt_s
    per_lane = []
    covered = np.zeros(a.size, dtype=bool)
    for lane, seqs in zip(lanes, lane_seqs, strict=True):
        mask = a.on_lane(lane)
        covered |= mask
        entry = {"index": lane.index, "first_seq": seqs[0], "last_seq": seqs[1]}
        entry.update(_segment(a, mask, xb, ub, dt))
        per_lane.append(entry)
    everything = np.ones(a.size, dtype=bool)
    return {
        "constraints": {"state_bounds": dict(zip(STATE_NAMES, xb.tolist(), strict=True)),
                        "input_bounds": dict(zip(INPUT_NAMES, ub.tolist(), strict=True))},
        "lanes": per_lane,
        "all_lanes": _segment(a, covered, xb, ub, dt),
        "whole_survey": _segment(a, everything, xb, ub, dt),
        "wind_estimate_m_s": ({"north": float(a.wind[-1, 0]), "east": float(a.wind[-1, 1])}
                              if a.size else None),
    }


def rounded(value: Any, digits: int = 6) -> Any:
    """JSON-friendly: floats rounded, NaN/inf as None, numpy scalars as Python's."""
    if isinstance(value, dict):
        return {k: rounded(v, digits) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [rounded(v, digits) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return round(value, digits) if math.isfinite(value) else None
    return value


__all__ = ["INPUT_NAMES", "STATE_NAMES", "StepArrays", "bounds", "rounded", "survey_metrics"]
