"""A whole campaign: spec -> missions -> Dask tasks (the ones not done yet) -> table, plots.

The folder it writes (``--out DIR``):

    spec.toml              the spec as run (a copy)
    missions/              the planned surveys (.waypoints, .png, .json summary)
    scenarios/KEY/         one scenario: run.tlog (the SITL's recording), sitl.log,
                           companion/ (companion run --out: run.tlog, telemetry.csv,
                           metrics.json), companion.log, result.json
    results.parquet        one row per scenario (companion.campaign.results)
    plots/                 constraints_vs_wind.png, controllers.png, mismatch.png

KEY is `spec.scenario_key`, a hash of the scenario's inputs: a rerun with the same spec and
folder finds the result.json of every scenario already run and skips it (except those whose
outcome is ``error``, which run again).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa

from companion.campaign import jobs
from companion.campaign.errors import SpecError
from companion.campaign.missions import prepare_flights
from companion.campaign.plots import draw
from companion.campaign.results import build_table, summary, write_parquet
from companion.campaign.runner import RESULT_NAME, RETRIED, Task
from companion.campaign.spec import CampaignSpec, iter_keys, label, load_spec
from mission_io.atomic import write_bytes_atomic


@dataclass(frozen=True)
class CampaignReport:
    spec: CampaignSpec
    table: pa.Table
    summary: str
    plots: tuple[str, ...]
    ran: int
    skipped: int


def check(spec: CampaignSpec) -> None:
    """Every scenario's pair has a job that this build's `companion run` takes, and the
    scenario has what the job needs; else a SpecError. (The surveys are not planned yet: a
    plane's command line is checked here without its mission, and again with it in
    `plan_tasks`.)"""
    unknown = jobs.unknown(spec.scenarios)
    if unknown is not None:
        raise SpecError(spec.path, None, unknown)
    for number, scenario in enumerate(spec.scenarios, start=1):
        problem = jobs.requirement(scenario)
        if problem is not None:
            raise SpecError(spec.path, None, f"scenario {number} "
                            f"({label(scenario, spec.varying or ('vehicle',))}): {problem}")
    refused = jobs.refused_commands(
        (s.pair, tuple(jobs.companion_args(s, s.mission))) for s in spec.scenarios)
    if refused is not None:
        raise SpecError(spec.path, None, refused)


def load_result(folder: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((folder / RESULT_NAME).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def plan_tasks(spec: CampaignSpec, out: Path) -> tuple[list[Task], list[dict[str, Any] | None]]:
    """A task per scenario (in order) and its result where one is on disk already."""
    keys = spec.varying or ("vehicle",)
    flights = prepare_flights(spec.path, list(spec.scenarios), out / "missions",
                              [label(s, keys) for s in spec.scenarios])
    tasks: list[Task] = []
    done: list[dict[str, Any] | None] = []
    for (key, scenario), flight in zip(iter_keys(spec.scenarios), flights, strict=True):
        task = Task(key=key, scenario=scenario, campaign_dir=os.fspath(out.resolve()),
                    mission=flight.mission, home=flight.home,
                    companion_args=tuple(jobs.companion_args(scenario, flight.mission)),
                    planned_photos=flight.planned_photos, deadline_s=spec.run.deadline_s,
                    max_time_s=spec.run.max_time_s)
        tasks.append(task)
    refused = jobs.refused_commands((t.scenario.pair, t.companion_args) for t in tasks)
    if refused is not None:  # e.g. a planned survey that the plane's job does not take
        raise SpecError(spec.path, None, refused)
    for task in tasks:
        result = load_result(task.folder)
        done.append(result if result is not None and result.get("outcome") not in RETRIED
                    else None)
    return tasks, done


def run_campaign(spec_path: str | os.PathLike[str], out: str | os.PathLike[str], *,
                 scheduler: str | None = None, workers: int = 2,
                 on_start: Callable[[int, int], None] | None = None,
                 on_result: Callable[[Task, dict[str, Any], str], None] | None = None
                 ) -> CampaignReport:
    """Load, check, run what is not done yet, and write the table and plots (module
    docstring). SpecError for a spec that cannot run (nothing is started then)."""
    spec = load_spec(spec_path)
    check(spec)
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise SpecError(os.fspath(folder), None, "--out exists and is not a directory")
    folder.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(folder / "spec.toml", Path(spec_path).read_bytes())
    tasks, done = plan_tasks(spec, folder)
    keys = spec.varying or ("vehicle",)
    pending = [t for t, d in zip(tasks, done, strict=True) if d is None]
    if on_start is not None:
        on_start(len(tasks), len(tasks) - len(pending))
    if pending:
        from companion.campaign.cluster import run_tasks  # deferred: Dask only to run

        def report(task: Task, result: dict[str, Any], text: str) -> None:
            if on_result is not None:
                on_result(task, result, text)

        fresh = run_tasks(pending, [label(t.scenario, keys) for t in pending],
                          scheduler=scheduler, workers=workers, on_result=report)
        by_key = {r["key"]: r for r in fresh}
        done = [d if d is not None else by_key[t.key] for t, d in zip(tasks, done,
                                                                          strict=True)]
    results = [d for d in done if d is not None]
    table = build_table(spec.scenarios, results, spec.bounds)
    write_parquet(table, folder / "results.parquet")
    plots = tuple(draw(table.to_pylist(), folder / "plots"))
    return CampaignReport(spec, table, summary(table, spec.scenarios, spec.varying,
                                               spec.bounds), plots, len(pending),
                          len(tasks) - len(pending))


__all__ = ["CampaignReport", "check", "load_result", "plan_tasks", "run_campaign"]
