"""The demo's metrics.json (`companion.report.metrics`, schema companion.metrics/1): one phase
per phase run, each with what its own tools measured — the plane job's metrics.json, the map
build's coverage.json and report.json, the field command's field.json — judged against the
paper's bounds, plus the phase's wall time, simulated time, their ratio and the CPU of every
process that ran during it. A phase that could not run or finish says why in its summary and
fails its `completed` metric."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.demo.layout import OutLayout
from companion.demo.settings import DemoSettings
from companion.mapping.errors import MappingError
from companion.mapping.survey_map import map_phase
from companion.report.metrics import Bound, Image, Metric, Phase

PAPER = "Mammarella et al. 2022 (docs/paper.md)"
ISSUE = "docs/control.md §10 (the plane job's criterion)"
TITLES = {"survey": "Phase 1: terrain-following survey (plane, TRMPC)",
          "map": "Phase 2: the map from the survey's photos",
          "field": "Phase 3: rover and quadrotor in the rows"}


@dataclass
class PhaseResult:
    """How a phase went, as the demo saw it (wall clock, the group's time, processes)."""

    name: str
    completed: bool = False
    error: str = ""
    wall_s: float = 0.0
    sim_s: float | None = None
    cpu_s: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        return {"name": self.name, "completed": self.completed, "error": self.error,
                "wall_s": round(self.wall_s, 3),
                "sim_s": None if self.sim_s is None else round(self.sim_s, 3),
                "cpu_s": {k: round(v, 3) for k, v in self.cpu_s.items()}}


def _num(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else math.nan


def _get(data: Any, *path: str) -> Any:
    for key in path:
        if not isinstance(data, Mapping):
            return None
        data = data.get(key)
    return data


def _completed(result: PhaseResult) -> Metric:
    return Metric("completed", 1.0 if result.completed else 0.0, "", "phase ran to its end",
                  Bound("==", 1.0, "the demo"))


def _timing(result: PhaseResult) -> list[Metric]:
    out = [Metric("wall_s", result.wall_s, "s", "wall time")]
    if result.sim_s is not None:
        out.append(Metric("sim_s", result.sim_s, "s", "simulated time (the clock group's)"))
        ratio = result.sim_s / result.wall_s if result.wall_s > 0 else math.nan
        out.append(Metric("sim_to_wall", ratio, "", "simulated / wall time"))
    for name, cpu in sorted(result.cpu_s.items()):
        out.append(Metric(f"cpu_s.{name}", cpu, "s", f"CPU of {name} in this phase"))
    return out


def _images(layout: OutLayout, files: Iterable[tuple[Path, str]]) -> tuple[Image, ...]:
    return tuple(Image(os.path.relpath(path, layout.root), caption)
                 for path, caption in files if path.is_file())


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def survey_phase(layout: OutLayout, settings: DemoSettings, result: PhaseResult) -> Phase:
    """From the plane companion's own metrics.json (`companion run --out`): per lane tracking
    errors, constraint use, solve times; bounds: the paper's ±10 % of the references on the
    lanes (h, V, ψ) and the plane job's cross-track criterion."""
    job = _read_json(layout.survey / "metrics.json")
    s = settings.survey
    metrics = [_completed(result)]
    if job is not None:
        lanes = _get(job, "survey", "all_lanes") or {}
        track = lanes.get("tracking", {})
        v = lanes.get("violations", {})
        metrics += [
            Metric("job_done", 1.0 if job.get("outcome") == "done" else 0.0, "",
                   f"the plane's job: {job.get('reason', '')}", Bound("==", 1.0, "the job")),
            Metric("lanes_planned", _num(_get(job, "survey", "lanes_planned")), "",
                   "survey lanes"),
            Metric("height_error_max_m", _num(_get(track, "height_m", "max_abs")), "m",
                   "height above terrain error, worst, on the lanes",
                   Bound("<=", 0.1 * s.height_m, f"±10 % of {s.height_m:g} m, {PAPER}")),
            Metric("airspeed_error_max_m_s", _num(_get(track, "airspeed_m_s", "max_abs")),
                   "m/s", "airspeed error, worst, on the lanes",
                   Bound("<=", 0.1 * s.speed_m_s, f"±10 % of {s.speed_m_s:g} m/s, {PAPER}")),
            Metric("heading_error_max_rad", _num(_get(track, "heading_rad", "max_abs")), "rad",
                   "heading error, worst, on the lanes",
                   Bound("<=", 0.1 * math.pi, f"±10 % of a half turn, {PAPER}")),
            Metric("cross_track_rms_m", _num(_get(track, "cross_track_m", "rms")), "m",
                   "cross-track error, RMS, on the lanes", Bound("<", 5.0, ISSUE)),
            Metric("cross_track_max_m", _num(_get(track, "cross_track_m", "max_abs")), "m",
                   "cross-track error, worst, on the lanes"),
            Metric("state_bound_steps", float(sum(v.get("state_steps", {}).values())), "",
                   "lane steps with a state outside the TRMPC's ±10 % bounds",
                   Bound("==", 0.0, f"±10 % of the references, {PAPER}")),
            Metric("input_bound_steps", float(sum(v.get("input_steps", {}).values())), "",
                   "lane steps with an input outside ±20 % of trim",
                   Bound("==", 0.0, f"±20 % of trim, {PAPER}")),
            Metric("solve_time_p99_ms", 1e3 * _num(_get(lanes, "solve_time_s", "p99")), "ms",
                   "QP solve time, 99th percentile"),
            Metric("solve_time_max_ms", 1e3 * _num(_get(lanes, "solve_time_s", "max")), "ms",
                   "QP solve time, worst"),
            Metric("fallback_steps", _num(lanes.get("fallback_steps")), "",
                   "lane steps on the fallback (no feasible QP)"),
            Metric("survey_s", _num(_get(job, "survey", "durations", "survey_s")), "s",
                   "vehicle time under the companion's control"),
        ]
    metrics += _timing(result)
    summary = result.error or (f"{s.camera} at {s.height_m:g} m, {s.speed_m_s:g} m/s, "
                               f"{s.controller}; " + "; ".join(result.notes))
    images = _images(layout, ((layout.mission_png, "the survey mission over the parcel"),
                              (layout.survey / "track_3d.png", "the track over the terrain"),
                              (layout.survey / "references.png", "h, ψ, φ and references"),
                              (layout.survey / "inputs.png", "inputs against their limits")))
    return Phase("survey", TITLES["survey"], summary, tuple(metrics), images)


def map_demo_phase(layout: OutLayout, settings: DemoSettings, result: PhaseResult) -> Phase:
    """`companion.mapping.survey_map.map_phase` (what the survey saw, the map's rows and mesh
    reduction against the paper's), with the phase's timing."""
    metrics = [_completed(result)]
    metrics.append(Metric("cloud_density_per_m2", settings.cloud_density, "1/m²",
                          "synthetic cloud density (the paper's ~1500)"))
    summary = result.error
    images: tuple[Image, ...] = ()
    if result.completed:
        try:
            built = map_phase(layout.seen, layout.root)
        except MappingError as exc:
            summary = str(exc)
            metrics[0] = Metric("completed", 0.0, "", "phase ran to its end",
                                Bound("==", 1.0, "the demo"))
        else:
            metrics += list(built.metrics)
            summary = built.summary
            images = built.images
    metrics += _timing(result)
    return Phase("map", TITLES["map"], summary, tuple(metrics), images)


def _flatten(prefix: str, data: Any, out: list[Metric]) -> None:
    """Every number of field.json as an information metric (dotted names); every `pass`
    flag as a metric that must be 1."""
    if isinstance(data, Mapping):
        for key, value in data.items():
            name = f"{prefix}.{key}" if prefix else str(key)
            if key == "pass" and isinstance(value, bool):
                out.append(Metric(name, 1.0 if value else 0.0, "", f"{prefix or 'field'}: "
                                  "pass", Bound("==", 1.0, "companion field")))
            else:
                _flatten(name, value, out)
    elif isinstance(data, list):
        if data and all(isinstance(x, Mapping) for x in data):
            for i, item in enumerate(data):
                _flatten(f"{prefix}[{i}]", item, out)
        else:
            out.append(Metric(f"{prefix}.count", float(len(data)), "", f"{prefix}: entries"))
    elif isinstance(data, bool):
        out.append(Metric(prefix, 1.0 if data else 0.0))
    elif isinstance(data, int | float) and math.isfinite(float(data)):
        out.append(Metric(prefix, float(data)))


def field_phase(layout: OutLayout, result: PhaseResult) -> Phase:
    """`companion field`'s field.json folded in: its numbers as information, its pass flags
    as bounds, its co-occupancy intervals counted (must be none), its pictures."""
    metrics = [_completed(result)]
    data = _read_json(layout.field / "field.json")
    if isinstance(data, Mapping):
        folded: list[Metric] = []
        _flatten("", data, folded)
        timing = _timing(result)
        seen = {m.name for m in metrics + timing}
        metrics += [m for m in folded if m.name not in seen] + timing
    else:
        if result.completed:
            metrics[0] = Metric("completed", 0.0, "", "field.json missing or not JSON",
                                Bound("==", 1.0, "the demo"))
        metrics += _timing(result)
    pictures = sorted(layout.field.rglob("*.png")) if layout.field.is_dir() else []
    images = _images(layout, ((p, os.path.relpath(p, layout.field)) for p in pictures))
    return Phase("field", TITLES["field"], result.error or "; ".join(result.notes),
                 tuple(metrics), images)


__all__ = ["PhaseResult", "field_phase", "map_demo_phase", "survey_phase"]
