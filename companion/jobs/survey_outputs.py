"""The plane job's part of `companion run --out`: the survey's section of metrics.json, the
control columns of telemetry.csv, and the pictures (`survey_plots`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.jobs.plane_survey import SurveyReport
from companion.jobs.survey_control import StepRecord
from companion.jobs.survey_metrics import StepArrays, bounds, rounded, survey_metrics
from companion.jobs.survey_plots import write_all
from mission_io.terrain import Terrain

CONTROL_COLUMNS = ("h_ref_m", "yaw_ref_rad", "speed_ref_m_s", "airspeed_m_s",
                   "wind_north_m_s", "wind_east_m_s", "throttle", "elevator_rad",
                   "aileron_rad", "trim_throttle", "trim_elevator_rad", "trim_aileron_rad",
                   "phase", "target", "cross_track_m", "lon_plan", "lat_plan", "solve_time_s")


def control_row(r: StepRecord) -> tuple[Any, ...]:
    return (r.height_ref_m, r.yaw_ref_rad, r.speed_ref_m_s, r.airspeed_m_s,
            r.wind_ned_m_s[0], r.wind_ned_m_s[1], *r.inputs.tolist(), *r.trim_inputs.tolist(),
            r.phase, r.target, r.cross_track_m, r.plans[0], r.plans[1], r.solve_time_s)


def survey_section(report: SurveyReport) -> dict[str, Any]:
    """metrics.json's "survey" object."""
    plan = report.plan
    lane_seqs = [(plan.route[lane.first].seq, plan.route[lane.last].seq) for lane in plan.lanes]
    out: dict[str, Any] = {
        "controller": report.controller, "command_path": report.path,
        "height_above_terrain_m": plan.height_above_terrain_m,
        "route_seqs": [p.seq for p in plan.route], "land_start_seq": plan.land_start_seq,
        "lanes_planned": len(plan.lanes),
        "takeover_s": report.takeover_s, "takeover_route_index": report.takeover_target,
        "handback_s": report.handback_s,
        "ended_s": report.ended_s, "controlled_steps": len(report.records),
        "fallbacks": report.fallbacks, "limited_steps": report.limited_steps,
        "wind_estimator": report.wind_fused, "reached": report.reached,
        "rc_mapping": report.rc_mapping,
        "camera_commands": [{"time_s": t, "distance_m": d} for t, d in report.camera_commands],
    }
    if report.takeover_s is not None and report.started_s is not None:
        out["durations"] = {
            "takeoff_s": report.takeover_s - report.started_s,
            "survey_s": (report.handback_s - report.takeover_s
                         if report.handback_s is not None else None),
            "landing_s": (report.ended_s - report.handback_s
                          if report.ended_s is not None and report.handback_s is not None
                          else None)}
    if report.controller_model is not None:
        out.update(survey_metrics(report.records, plan.lanes, report.controller_model,
                                  lane_seqs))
    return rounded(out)


def write_pictures(out: Path, report: SurveyReport, track: np.ndarray,
                   terrain: Terrain | None) -> list[str]:
    """track_3d.png, references.png, inputs.png (`track`: time, north, east, altitude AMSL
    of every state)."""
    if report.controller_model is None or report.home is None or not report.records:
        return []
    arrays = StepArrays(report.records)
    xb, ub = bounds(report.controller_model)
    masks = [arrays.on_lane(lane) for lane in report.plan.lanes]
    return write_all(out, track, arrays, masks, report.plan.local_waypoints, report.home,
                     report.home_ned_m, terrain, xb, ub)


__all__ = ["CONTROL_COLUMNS", "control_row", "survey_section", "write_pictures"]
