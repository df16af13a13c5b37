"""The campaign's table: one row per scenario, from the result files, judged by the bounds.

`results.parquet` is written with pyarrow (Apache Arrow's own Parquet implementation, what
pandas, Polars, DuckDB and Spark read and write Parquet with; the table is built from plain
records, so pandas would add nothing but weight). Pass/fail is computed here from the stored
metrics and the spec's [bounds], so changing a bound re-judges a campaign without rerunning it.

A bound applies where its metric does: the fixed wing's state bounds (course, roll, airspeed,
throttle) to the plane, the lane gap to a survey's lanes, the photos to a planned camera, the
touchdown to a mission that ends in NAV_LAND; elsewhere its column is null. A scenario passes
when its job ran to its end (outcome ``done``) without a crash and no applicable bound failed.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from companion.campaign.spec import PATH_KEYS, SCENARIO_KEYS, Bounds, Scenario, label
from mission_io.atomic import replacing

#: each bound's metric (the largest value over the judged legs)
BOUND_METRICS: dict[str, str] = {
    "height_fraction": "height_fraction_max",
    "airspeed_fraction": "airspeed_fraction_max",
    "course_deg": "course_dev_max_deg",
    "roll_deg": "roll_max_deg",
    "cross_track_rms_m": "cross_track_rms_m",
    "throttle_deviation": "throttle_dev_max",
    "lane_gap_fraction": "lane_gap_fraction_max",
    "photos_missing_fraction": "photos_missing_fraction",
    "touchdown_m": "touchdown_m",
}
METRIC_COLUMNS: tuple[tuple[str, pa.DataType], ...] = (
    ("duration_s", pa.float64()), ("flight_s", pa.float64()), ("crashed", pa.bool_()),
    ("crash", pa.string()), ("lanes", pa.int64()), ("legs", pa.int64()),
    ("legs_flown", pa.int64()), ("items", pa.int64()), ("items_reached", pa.int64()),
    ("cross_track_rms_m", pa.float64()), ("cross_track_max_m", pa.float64()),
    ("height_dev_max_m", pa.float64()), ("height_fraction_max", pa.float64()),
    ("course_dev_max_deg", pa.float64()), ("roll_max_deg", pa.float64()),
    ("airspeed_fraction_max", pa.float64()), ("throttle_dev_max", pa.float64()),
    ("lane_gap_fraction_max", pa.float64()), ("agl_min_m", pa.float64()),
    ("photos_taken", pa.int64()), ("photos_planned", pa.int64()),
    ("photos_missing_fraction", pa.float64()), ("touchdown_m", pa.float64()),
)
_INPUT_TYPES: dict[str, pa.DataType] = {
    "seed": pa.int64(), "vehicle": pa.string(), "controller": pa.string(),
    "autopilot": pa.string(), "parcel": pa.string(), "terrain": pa.string(),
    "mission": pa.string(), "map": pa.string(), "route": pa.string(),
}
#: columns that measure the machine, not the scenario (left out when comparing two runs): the
#: QP solve times a job reports are wall-clock too
WALL_CLOCK_COLUMNS = ("wall_s", "children_cpu_s", "solve_median_s", "solve_p99_s",
                      "solve_max_s")


def schema() -> pa.Schema:
    cols: list[pa.Field] = [pa.field("key", pa.string())]
    cols += [pa.field(k, _INPUT_TYPES.get(k, pa.float64())) for k in SCENARIO_KEYS]
    cols += [pa.field("outcome", pa.string()), pa.field("reason", pa.string()),
             pa.field("passed", pa.bool_()), pa.field("failed_bounds", pa.string()),
             pa.field("worst_usage", pa.float64())]
    cols += [pa.field(f"ok_{b}", pa.bool_()) for b in BOUND_METRICS]
    cols += [pa.field(name, kind) for name, kind in METRIC_COLUMNS]
    cols += [pa.field(name, pa.int64()) for name in ("states_missed", "datagrams_dropped")]
    cols += [pa.field(name, pa.float64()) for name in WALL_CLOCK_COLUMNS]
    cols += [pa.field(name, pa.string()) for name in (
        "folder", "sitl_tlog", "companion_out", "mission_file")]
    return pa.schema(cols)


def _applies(bound: str, scenario: Scenario, metrics: Mapping[str, Any]) -> bool:
    if bound == "lane_gap_fraction":
        return bool(metrics.get("legs_are_lanes"))
    if bound in ("course_deg", "roll_deg", "airspeed_fraction", "throttle_deviation"):
        return scenario.vehicle == "plane"
    return True


def _usage(value: float, bound: float) -> float:
    if bound > 0:
        return value / bound
    return 0.0 if value <= 0 else math.inf


def solve_times(companion: Mapping[str, Any] | None) -> dict[str, float | None]:
    """median, p99 and max of a `solve_time_s` object ({"median": s, "p99": s, "max": s})
    anywhere in the companion's metrics.json: how a job that solves QPs reports them."""
    out: dict[str, float | None] = {"median": None, "p99": None, "max": None}

    def find(node: Any) -> Mapping[str, Any] | None:
        if isinstance(node, Mapping):
            found = node.get("solve_time_s")
            if isinstance(found, Mapping):
                return found
            for value in node.values():
                hit = find(value)
                if hit is not None:
                    return hit
        return None

    found = find(companion) if companion is not None else None
    if found is not None:
        for q in out:
            value = found.get(q)
            out[q] = float(value) if isinstance(value, int | float) else None
    return out


def row(scenario: Scenario, result: Mapping[str, Any], bounds: Bounds) -> dict[str, Any]:
    """One table row: the scenario's inputs, its outcome, pass/fail per bound, its metrics."""
    metrics: dict[str, Any] = dict(result.get("metrics") or {})
    planned, taken = metrics.get("photos_planned"), metrics.get("photos_taken")
    if isinstance(planned, int) and planned > 0 and isinstance(taken, int):
        metrics["photos_missing_fraction"] = max(0, planned - taken) / planned
    out: dict[str, Any] = {"key": result.get("key")}
    inputs = result.get("inputs") or {}
    out.update({k: inputs.get(k, getattr(scenario, k)) for k in SCENARIO_KEYS})
    failed: list[str] = []
    usage: list[float] = []
    for bound, metric in BOUND_METRICS.items():
        value = metrics.get(metric)
        ok = None
        if value is not None and _applies(bound, scenario, metrics):
            limit = getattr(bounds, bound)
            ok = bool(value <= limit)
            usage.append(_usage(float(value), limit))
            if not ok:
                failed.append(bound)
        out[f"ok_{bound}"] = ok
    outcome = result.get("outcome")
    out.update(outcome=outcome, reason=result.get("reason"),
               passed=bool(outcome == "done" and not metrics.get("crashed") and not failed
                           and metrics),
               failed_bounds=",".join(failed), worst_usage=max(usage) if usage else None)
    for name, _ in METRIC_COLUMNS:
        out[name] = metrics.get(name)
    companion = result.get("companion") or {}
    # the states the companion's runner did not answer (superseded, or lost); how many it
    # received in all depends on when it was stopped, so that is only in result.json
    misses = companion.get("misses") or {}
    out["states_missed"] = (sum(v for v in misses.values() if isinstance(v, int))
                            if misses else None)
    relay = result.get("relay")
    out["datagrams_dropped"] = (sum(d.get("dropped", 0) for d in relay.values())
                                if relay else None)
    for q, value in solve_times(companion).items():
        out[f"solve_{q}_s"] = value
    for name in ("wall_s", "children_cpu_s"):
        out[name] = result.get(name)
    paths = result.get("paths") or {}
    out.update(folder=paths.get("folder"), sitl_tlog=paths.get("sitl_tlog"),
               companion_out=paths.get("companion_out"), mission_file=paths.get("mission"))
    return out


def build_table(scenarios: Sequence[Scenario], results: Sequence[Mapping[str, Any]],
                bounds: Bounds) -> pa.Table:
    """The table, one row per scenario in the spec's order."""
    rows = [row(s, r, bounds) for s, r in zip(scenarios, results, strict=True)]
    return pa.Table.from_pylist(rows, schema=schema())


def write_parquet(table: pa.Table, path: str | os.PathLike[str]) -> None:
    """Atomically: a reader sees the previous table or the new one, never half of one."""
    with replacing(path) as tmp:
        pq.write_table(table, tmp)


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "inf" if math.isinf(value) else f"{value:.{digits}f}"
    return str(value)


def summary(table: pa.Table, scenarios: Sequence[Scenario], varying: Sequence[str],
            bounds: Bounds) -> str:
    """The summary printed on stdout: a line per scenario, then the totals."""
    keys = [k for k in varying if k not in PATH_KEYS] or ["vehicle"]
    data = table.to_pylist()
    header = ["#", "scenario", "outcome", "pass", "worst", "xtrack_rms_m", "h_dev_%",
              "gap_%", "failed bounds / reason"]
    lines = []
    for i, (r, s) in enumerate(zip(data, scenarios, strict=True), start=1):
        why = (r["failed_bounds"] if r["outcome"] == "done" else
               f"{r['reason'] or ''}" + (f" [{r['failed_bounds']}]" if r["failed_bounds"]
                                         else ""))
        h = r["height_fraction_max"]
        gap = r["lane_gap_fraction_max"]
        lines.append([str(i), label(s, keys), str(r["outcome"]), _fmt(r["passed"]),
                      _fmt(r["worst_usage"]), _fmt(r["cross_track_rms_m"]),
                      _fmt(None if h is None else 100 * h, 1),
                      _fmt(None if gap is None else 100 * gap, 1), why[:70]])
    widths = [max(len(c) for c in col) for col in zip(header, *lines, strict=True)]
    text = ["  ".join(c.ljust(w) for c, w in zip(header, widths, strict=True)).rstrip()]
    text += ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip()
             for line in lines]
    outcomes: dict[str, int] = {}
    for r in data:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    passed = sum(1 for r in data if r["passed"])
    text.append(f"{len(data)} scenarios: {passed} passed every bound, "
                + ", ".join(f"{n} {o}" for o, n in sorted(outcomes.items()))
                + " (worst = the largest metric/bound ratio; bounds: "
                + ", ".join(f"{f.name} {getattr(bounds, f.name):g}" for f in fields(bounds))
                + ")")
    return "\n".join(text)


__all__ = ["BOUND_METRICS", "WALL_CLOCK_COLUMNS", "build_table", "row", "schema",
           "solve_times", "summary", "write_parquet"]
