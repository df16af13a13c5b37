"""`companion demo`: the paper's cooperative mission against the SITL, in one command.

    companion demo [--out DIR] [--seed N] [--realtime] [--phases survey,map,field]
                   [--cloud-density N]

Starts `sitl clock-group` and one `sitl` per vehicle the phases need (the plane; the rover and
the quadrotor), each its own process and system id on loopback UDP, lockstep by default, each
recording its own .tlog; then runs the phases — 1 `survey`: the plane's terrain-following
survey of Parcel F under the TRMPC (`companion run --vehicle plane`); 2 `map`: the synthetic
Parcel F cloud kept where the survey's photos saw the ground, and its map (`companion map
synth`, `companion map from-survey --build`); 3 `field`: the rover and the quadrotor share the
lanes (`companion field`) — and writes DIR/metrics.json (companion.metrics/1) and
DIR/report.html. A progress bar per phase on stderr. `--realtime` runs the SITLs in real time
and prints the ports a ground station can connect to. `--phases` runs some of them (a later
phase reads what an earlier run left in DIR). How it works: docs/demo.md.

Exit status: 0 when every phase ran and passed its bounds; 1 when a phase failed (its process,
or a bound: metrics.json says which) or the demo was stopped (SIGINT/SIGTERM); 2 for bad
input (one line). Every process it started is stopped before it exits.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from companion.demo.errors import DemoInputError, ProcessError
from companion.demo.layout import OutLayout
from companion.demo.metrics import (
    PhaseResult,
    field_phase,
    map_demo_phase,
    survey_phase,
)
from companion.demo.phases import Demo
from companion.demo.procs import Supervisor
from companion.demo.settings import PHASES, DemoSettings, parse_phases
from mission_io.atomic import write_text_atomic

PROG = "companion demo"


def add_demo_command(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "demo", help="the cooperative mission against the SITL: survey, map, field work",
        description=__doc__.splitlines()[0])
    p.add_argument("--out", default="demo-out", metavar="DIR",
                   help="the output folder (default demo-out/)")
    p.add_argument("--seed", type=int, default=1, metavar="N",
                   help="every random seed of the run (default 1)")
    p.add_argument("--realtime", action="store_true",
                   help="run the SITLs in real time (to watch in a ground station)")
    p.add_argument("--phases", default=",".join(PHASES), metavar="LIST",
                   help=f"which phases, in order (default {','.join(PHASES)})")
    p.add_argument("--cloud-density", type=float, default=1500.0, metavar="N",
                   help="the synthetic cloud's points per m² (default 1500, the paper's; "
                        "lower is quicker, with coarser meshes)")
    return p


def settings_from_args(args: argparse.Namespace) -> DemoSettings:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DemoInputError(f"--out {args.out}: exists and is not a directory")
    settings = DemoSettings(out=out, seed=args.seed, realtime=args.realtime,
                            phases=parse_phases(args.phases),
                            cloud_density=args.cloud_density)
    layout = OutLayout(out)
    if settings.runs("map") and not settings.runs("survey") \
            and not layout.tlog("plane").is_file():
        raise DemoInputError(f"--phases {args.phases}: the map needs the survey's recording "
                             f"{layout.tlog('plane')} (add the survey phase)")
    if settings.runs("field") and not settings.runs("map") \
            and not (layout.map / "rows.geojson").is_file():
        raise DemoInputError(f"--phases {args.phases}: the field phase needs the map "
                             f"{layout.map} (add the map phase)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DemoInputError(f"--out {args.out}: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise DemoInputError(f"--out {args.out}: not writable")
    return settings


def _log(line: str) -> None:
    print(f"{PROG}: {line}", file=sys.stderr, flush=True)


async def _run(settings: DemoSettings) -> tuple[Demo, str]:
    """Start the vehicles, run the phases until one fails; stop everything whatever happens.
    Returns the demo and how it ended ("" when every phase ran)."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    stopped_by: list[str] = []
    closing: list[bool] = []

    def stop(name: str) -> None:
        if closing:
            _log(f"{name}: already stopping every process")
        elif not stopped_by:
            stopped_by.append(name)
            _log(f"{name}: stopping every process")
            task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop, sig.name)
    sup = Supervisor(OutLayout(settings.out).logs)
    demo = Demo(settings, sup, _log)
    ended = ""
    try:
        try:
            await demo.start_vehicles()
        except ProcessError as exc:
            ended = f"the vehicles did not start: {exc}"
            _log(ended)
            return demo, ended
        for name in settings.phases:
            result: PhaseResult = await getattr(demo, name)()
            if not result.completed:
                ended = f"{name}: {result.error}"
                _log(ended)
                break
    except asyncio.CancelledError:
        if not stopped_by:
            raise
        ended = f"stopped by {stopped_by[0]}"
        if demo.results and not demo.results[-1].completed:
            demo.results[-1].error = ended
    finally:
        closing.append(True)  # a signal now must not cut the shutdown short
        await sup.close(settings.deadlines.stop_s)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    return demo, ended


def _write_outputs(demo: Demo, ended: str, wall_s: float) -> bool:
    """metrics.json, report.html and demo.json; whether every phase passed."""
    from companion.report.html import write_report
    from companion.report.metrics import Metrics, write_metrics

    layout, settings = demo.layout, demo.settings
    builders = {"survey": lambda r: survey_phase(layout, settings, r),
                "map": lambda r: map_demo_phase(layout, settings, r),
                "field": lambda r: field_phase(layout, r)}
    phases = [builders[r.name](r) for r in demo.results]
    ran = {r.name for r in demo.results}
    for name in settings.phases:  # the phases never reached fail as not run
        if name not in ran:
            phases.append(builders[name](PhaseResult(name, error=f"not run ({ended})")))
    metrics = Metrics("Cooperative vineyard mission (companion demo)", tuple(phases))
    write_metrics(layout.metrics, metrics)
    write_report(layout.metrics, layout.report)
    record = {"command": "companion demo", "seed": settings.seed,
              "realtime": settings.realtime, "phases": list(settings.phases),
              "ended": ended or "every phase ran", "wall_s": round(wall_s, 3),
              "results": [r.as_json() for r in demo.results],
              "processes": [p.as_json() for p in demo.sup.records()],
              "demo_cpu_s": round(time.process_time(), 3),
              "pass": metrics.passed}
    write_text_atomic(layout.record, json.dumps(record, indent=2) + "\n")
    for phase in metrics.phases:
        failed = [m.name for m in phase.metrics if m.passed is False]
        verdict = "PASS" if phase.passed else "FAIL (" + ", ".join(failed) + ")"
        print(f"{PROG}: {phase.name}: {verdict}", flush=True)
    print(f"{PROG}: wrote {layout.metrics} and {layout.report}", flush=True)
    return metrics.passed


def run_demo_command(args: argparse.Namespace) -> int:
    try:
        settings = settings_from_args(args)
    except DemoInputError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    start = time.monotonic()
    try:
        demo, ended = asyncio.run(_run(settings))
    except KeyboardInterrupt:  # a signal before the handlers were in place
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 1
    passed = _write_outputs(demo, ended, time.monotonic() - start)
    return 0 if passed and not ended else 1


__all__ = ["add_demo_command", "run_demo_command", "settings_from_args"]
