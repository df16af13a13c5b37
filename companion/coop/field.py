"""`companion field`: the in-field phase of the cooperative mission (issue 11 §1.3) — the rover
and the quadrotor share the lanes and work at the same time, never in one headland at once.

    companion field --map DIR --rover URL --copter URL --out DIR [--seed N] [--timeout-s S]
                    [--connect-timeout-s S] [--rover-tlog FILE] [--copter-tlog FILE]

1. The split: `companion.planning.cooperative.plan_cooperative` on the map (its rule in
   plan.json); each vehicle's lanes written as a work order (`companion.coop.work`):
   OUT/rover.json, OUT/copter.json.
2. The headland gate served on 127.0.0.1 at a port the OS picks (`companion.coop.server`).
3. One companion per vehicle that has lanes, each its own process, as on the vehicle:
   ``companion run --vehicle rover4ws|copter --connect URL --map DIR --work FILE --headlands
   127.0.0.1:PORT --out OUT/rover|copter --timeout S`` (S: `--connect-timeout-s`); their
   output is relayed line by line, prefixed ``companion field: rover: `` (so a caller sees
   each one's ``listening on`` line), and kept in OUT/rover.log, OUT/copter.log. Both are
   waited for under `--timeout-s` (wall); when one fails the other is stopped cleanly
   (SIGINT: it hands its vehicle back), and so are both on SIGINT/SIGTERM or at the deadline
   (SIGKILL 15 s later if one has not ended).
4. The judge, on the recorded tracks (each companion's run.tlog, or the SITL's own .tlog
   given with --rover-tlog / --copter-tlog; GLOBAL_POSITION_INT, `companion.planning.
   cooccupancy`): which lanes each track worked (`lanes_on_track`), the headland
   co-occupancy intervals (must be none, on the headland polygons themselves), the makespan
   (from the first to the last motion of either vehicle: with the SITLs in one clock group,
   `time_boot_ms` is one simulated time for both), and from each job's own metrics.json its
   waits at the gate, tracking and clearance figures. OUT/field.json holds it all.

Exit status: 0 when everything passed (both jobs done, every lane worked once by the vehicle
it was given to, no co-occupancy over a common time > 0); 1 otherwise (the reasons in
field.json and one line on stderr); 2 for bad input (one line, no traceback).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from scipy.spatial import cKDTree
from shapely.geometry import LineString
from shapely.ops import unary_union

from companion.coop.server import GateServerError, serve_headlands
from companion.coop.work import work_orders, write_work_order
from companion.errors import CompanionError
from companion.planning.cooccupancy import Track, TrackError, report, track_from_tlog
from companion.planning.cooperative import (
    CooperativePlan,
    FloatArray,
    Headland,
    LaneWork,
    lane_works,
    read_headlands,
    split_work,
    starts_from,
)
from companion.planning.errors import PlanningError
from companion.planning.mapdata import VineyardMap, load_map
from mission_io.atomic import write_text_atomic
from mission_io.errors import LinkError
from mission_io.link import parse_url

PROG = "companion field"
SCHEMA = "companion.field/1"
#: companion run --vehicle for each vehicle of the split
RUN_VEHICLE = {"rover": "rover4ws", "copter": "copter"}
#: a lane counts as worked when the track passes within this of its line...
LANE_TOLERANCE_M = 0.5
#: ... along this fraction of its length between the headlands (the rover parks in its last
#: lane with its CoG 1.3 m short of the headland: `companion.jobs.rover_gate`)
LANE_COVERAGE = 0.9
STOP_GRACE_S = 15.0


class FieldInputError(CompanionError, ValueError):
    """Bad input to `companion field`: exit status 2, the message in one line."""


def add_field_command(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "field", help="the in-field phase: rover and quadrotor share the lanes, one headland "
                      "each at a time", description=__doc__.splitlines()[0])
    parser.add_argument("--map", required=True, metavar="DIR",
                        help="a `companion map build` folder")
    parser.add_argument("--rover", required=True, metavar="URL",
                        help="the rover's MAVLink connection (companion run --connect)")
    parser.add_argument("--copter", required=True, metavar="URL",
                        help="the quadrotor's MAVLink connection (companion run --connect)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="where the work orders, plan.json, field.json and each "
                             "companion's folder go")
    parser.add_argument("--seed", type=int, default=1, metavar="N",
                        help="the rover's planner seed (default 1)")
    parser.add_argument("--timeout-s", type=float, default=1800.0, metavar="S",
                        help="wall seconds the two jobs may take (default 1800)")
    parser.add_argument("--connect-timeout-s", type=float, default=60.0, metavar="S",
                        help="how long each companion waits for its vehicle's heartbeat "
                             "(companion run --timeout; default 60)")
    parser.add_argument("--rover-start", metavar="LAT,LON",
                        help="where the rover stands: its first lane is entered from the "
                             "headland nearest to it (default: either)")
    parser.add_argument("--copter-start", metavar="LAT,LON",
                        help="where the quadrotor stands (its home), likewise")
    parser.add_argument("--copter-return-agl-m", type=float, default=None, metavar="M",
                        help="the quadrotor's return height above the terrain (companion run "
                             "--return-agl-m; default: its own, the paper's 3 m)")
    parser.add_argument("--rover-tlog", metavar="FILE",
                        help="the rover SITL's own .tlog to judge (default: the companion's "
                             "run.tlog)")
    parser.add_argument("--copter-tlog", metavar="FILE",
                        help="the quadrotor SITL's own .tlog to judge (default: the "
                             "companion's run.tlog)")
    parser.set_defaults(handler=run_field_command)
    return parser


@dataclass(frozen=True, eq=False)
class FieldInputs:
    map_dir: str
    map: VineyardMap
    urls: dict[str, str]
    out: Path
    seed: int
    timeout_s: float
    tlogs: dict[str, Path | None]
    connect_timeout_s: float = 60.0
    #: where each vehicle stands, the map's local frame (those given)
    starts: dict[str, FloatArray] = dataclasses.field(default_factory=dict)
    copter_return_agl_m: float | None = None


def field_inputs(args: argparse.Namespace) -> FieldInputs:
    for name, url in (("--rover", args.rover), ("--copter", args.copter)):
        try:
            parse_url(url)
        except LinkError as exc:
            raise FieldInputError(f"{name}: {exc}") from None
    for name, value in (("--timeout-s", args.timeout_s),
                        ("--connect-timeout-s", args.connect_timeout_s),
                        ("--copter-return-agl-m", args.copter_return_agl_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise FieldInputError(f"{name} must be a number > 0, not {value!r}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise FieldInputError(f"--out {args.out}: exists and is not a directory")
    vmap = load_map(args.map)  # MapFolderError: path: what
    tlogs: dict[str, Path | None] = {}
    for v, given in (("rover", args.rover_tlog), ("copter", args.copter_tlog)):
        tlogs[v] = Path(given) if given is not None else None
    starts: dict[str, FloatArray] = {}
    for v, given in (("rover", args.rover_start), ("copter", args.copter_start)):
        if given is not None:
            starts[v] = _start(vmap, f"--{v}-start", given)
    return FieldInputs(args.map, vmap, {"rover": args.rover, "copter": args.copter}, out,
                       args.seed, args.timeout_s, tlogs, args.connect_timeout_s, starts,
                       args.copter_return_agl_m)


def _start(vmap: VineyardMap, name: str, text: str) -> FloatArray:
    """LAT,LON (degrees) in the map's local frame."""
    try:
        lat, lon = (float(part) for part in text.split(","))
    except ValueError:
        raise FieldInputError(f"{name}: expected LAT,LON in degrees, got {text!r}") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise FieldInputError(f"{name}: {text!r} is not a latitude,longitude")
    x, y = vmap.from_lonlat(np.array([lon]), np.array([lat]))
    return np.array([float(x[0]), float(y[0])])


# ------------------------------------------------------------------------------ the run


@dataclass
class VehicleRun:
    vehicle: str
    argv: list[str]
    status: int | None = None
    stopped: str | None = None  # why we stopped it (the other failed, SIGINT, deadline)
    last_line: str = ""


def companion_argv(vehicle: str, inputs: FieldInputs, work: Path, gate: str) -> list[str]:
    extra = ([] if vehicle != "copter" or inputs.copter_return_agl_m is None
             else ["--return-agl-m", f"{inputs.copter_return_agl_m!r}"])
    return [sys.executable, "-m", "companion", "run", "--vehicle", RUN_VEHICLE[vehicle],
            "--connect", inputs.urls[vehicle], "--map", inputs.map_dir, "--work", str(work),
            "--headlands", gate, "--out", str(inputs.out / vehicle), "--seed",
            str(inputs.seed), "--timeout", f"{inputs.connect_timeout_s:g}", *extra]


def _relay(run: VehicleRun, line: bytes, log: IO[str]) -> None:
    text = line.decode(errors="replace").rstrip("\n")
    run.last_line = text or run.last_line
    log.write(text + "\n")
    log.flush()
    print(f"{PROG}: {run.vehicle}: {text}", flush=True)


async def _pump(run: VehicleRun, stream: asyncio.StreamReader, log: IO[str]) -> None:
    while line := await stream.readline():
        _relay(run, line, log)


async def _drain(run: VehicleRun, stream: asyncio.StreamReader | None, log: IO[str]) -> None:
    """What a stopped companion said last (its pump was cancelled with the run)."""
    if stream is None:
        return
    with contextlib.suppress(TimeoutError, ValueError):
        async with asyncio.timeout(5.0):
            rest = await stream.read()
        for line in rest.splitlines(keepends=True):
            _relay(run, line, log)


async def _stop(proc: asyncio.subprocess.Process) -> None:
    """SIGINT (the companion hands its vehicle back), SIGKILL after STOP_GRACE_S."""
    if proc.returncode is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGINT)
    try:
        async with asyncio.timeout(STOP_GRACE_S):
            await proc.wait()
    except TimeoutError:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        await proc.wait()


async def run_companions(runs: dict[str, VehicleRun], logs: dict[str, IO[str]],
                         timeout_s: float) -> str:
    """Start every companion, wait for all; '' or why they were stopped early."""
    procs: dict[str, asyncio.subprocess.Process] = {}
    why = ""
    try:
        for v, r in runs.items():
            procs[v] = await asyncio.create_subprocess_exec(
                *r.argv, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
                start_new_session=True)  # our SIGINT is ours to pass on, not the terminal's
        try:
            async with asyncio.timeout(timeout_s), asyncio.TaskGroup() as tg:
                for v, proc in procs.items():
                    assert proc.stdout is not None
                    tg.create_task(_pump(runs[v], proc.stdout, logs[v]))
                waits = {tg.create_task(proc.wait()): v for v, proc in procs.items()}
                pending = set(waits)
                while pending:
                    done, pending = await asyncio.wait(pending,
                                                       return_when=asyncio.FIRST_COMPLETED)
                    for task in done:
                        v = waits[task]
                        runs[v].status = task.result()
                        if runs[v].status != 0 and not why:
                            why = f"the {v}'s companion failed (exit {runs[v].status})"
                            for other, proc in procs.items():
                                if proc.returncode is None:
                                    runs[other].stopped = why
                                    tg.create_task(_stop(proc))
        except TimeoutError:
            why = f"the jobs took longer than --timeout-s {timeout_s:g} s"
            for v in procs:
                if procs[v].returncode is None:
                    runs[v].stopped = why
    except asyncio.CancelledError:
        why = why or "stopped by a signal"
        for v in procs:
            if procs[v].returncode is None:
                runs[v].stopped = why
        raise
    finally:
        for proc in procs.values():
            await _stop(proc)
        for v, proc in procs.items():
            runs[v].status = proc.returncode
            await _drain(runs[v], proc.stdout, logs[v])
    return why


async def _serve_and_run(inputs: FieldInputs, orders: dict[str, Path],
                         runs: dict[str, VehicleRun], gate_log: list[dict[str, Any]],
                         logs: dict[str, IO[str]]) -> str:
    async with serve_headlands("127.0.0.1", 0) as server:
        host, port = server.address
        print(f"{PROG}: headland gate on 127.0.0.1:{port}", flush=True)
        for v, path in orders.items():
            runs[v] = VehicleRun(v, companion_argv(v, inputs, path, f"{host}:{port}"))
        try:
            return await run_companions(runs, logs, inputs.timeout_s)
        finally:
            gate_log.extend(e.to_dict() for e in server.events)


async def _until_signalled(inputs: FieldInputs, orders: dict[str, Path],
                           runs: dict[str, VehicleRun], gate_log: list[dict[str, Any]],
                           logs: dict[str, IO[str]]) -> str:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    signalled: list[str] = []

    def stop(name: str) -> None:
        signalled.append(name)
        task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop, sig.name)
    try:
        return await _serve_and_run(inputs, orders, runs, gate_log, logs)
    except asyncio.CancelledError:
        if not signalled:
            raise
        return f"stopped by {signalled[0]}"
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


# ------------------------------------------------------------------------------ the judge


def lanes_on_track(track: Track, lanes: Sequence[LaneWork], headlands: Sequence[Headland],
                   tolerance_m: float = LANE_TOLERANCE_M,
                   coverage: float = LANE_COVERAGE) -> list[tuple[int, int]]:
    """The lanes `track` worked: those whose line between the headlands has a track point
    within `tolerance_m` of each 0.25 m along at least `coverage` of it."""
    tree = cKDTree(np.column_stack([track.x_m, track.y_m]))
    fields = unary_union([h.area for h in headlands])
    out = []
    for lane in lanes:
        inner = LineString(lane.line).difference(fields)
        if inner.is_empty or inner.length < 1.0:
            continue
        pts = []
        for part in getattr(inner, "geoms", [inner]):
            for along in np.arange(0.0, part.length, 0.25):
                p = part.interpolate(along)
                pts.append((p.x, p.y))
        dist, _ = tree.query(np.asarray(pts))
        if float(np.mean(dist <= tolerance_m)) >= coverage:
            out.append(lane.key)
    return out


def motion_span(track: Track, moved_m: float = 0.5) -> tuple[float, float] | None:
    """From the first sample `moved_m` from where the track began to the last sample
    `moved_m / 5` from where it ended (None: it never moved)."""
    d0 = np.hypot(track.x_m - track.x_m[0], track.y_m - track.y_m[0])
    d1 = np.hypot(track.x_m - track.x_m[-1], track.y_m - track.y_m[-1])
    first = np.flatnonzero(d0 > moved_m)
    last = np.flatnonzero(d1 > moved_m / 5.0)
    if not first.size or not last.size:
        return None
    return float(track.t_s[first[0]]), float(track.t_s[min(last[-1] + 1, len(track.t_s) - 1)])


def _job_metrics(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


#: each job's own section of its metrics.json (the rover's `rover`, the quadrotor's map job's
#: `flight`) and what field.json takes of it: tracking errors and clearances
SECTIONS = {"rover": ("rover", ("lanes", "cross_track_m", "clearance")),
            "copter": ("flight", ("lanes", "lane_cross_track_max_m", "lane_height_error_max_m",
                                  "lane_speed_m_s", "min_row_distance_m",
                                  "return_min_clearance_m", "landing_distance_m"))}


def _vehicle_section(vehicle: str, metrics: dict[str, Any] | None) -> dict[str, Any]:
    """What field.json takes of a job's metrics.json: its outcome and, from its vehicle's
    section (`SECTIONS`), the gate's waits (`gate`), tracking errors and clearances."""
    if metrics is None:
        return {"metrics": None}
    name, keys = SECTIONS[vehicle]
    raw = metrics.get(name, metrics.get(vehicle))
    section: dict[str, Any] = raw if isinstance(raw, dict) else {}
    gate = section.get("gate") if isinstance(section.get("gate"), dict) else None
    out: dict[str, Any] = {"outcome": metrics.get("outcome"), "reason": metrics.get("reason"),
                           "vehicle_s": (metrics.get("durations") or {}).get("vehicle_s"),
                           "waits": None if gate is None else gate.get("waits"),
                           "wait_s": None if gate is None else gate.get("wait_s")}
    for key in keys:
        if key in section:
            value = section[key]
            if key == "cross_track_m" and isinstance(value, dict):
                value = {"lanes": value.get("lanes")}
            out[key] = value
    return out


def judge(inputs: FieldInputs, plan: CooperativePlan, lanes: Sequence[LaneWork],
          headlands: Sequence[Headland], runs: dict[str, VehicleRun], why: str,
          gate_log: list[dict[str, Any]]) -> dict[str, Any]:
    """field.json's content (module docstring, 4)."""
    checks: list[dict[str, Any]] = []
    vehicles: dict[str, Any] = {}
    tracks: dict[str, Track] = {}
    worked: dict[str, list[tuple[int, int]]] = {}
    for v in ("rover", "copter"):
        work = plan.work.get(v)
        assigned = list(work.lanes) if work is not None else []
        entry: dict[str, Any] = {"lanes_assigned": [list(k) for k in assigned]}
        r = runs.get(v)
        if r is None:
            entry["companion"] = "not started: no lanes"
            vehicles[v] = entry
            continue
        entry.update(exit=r.status, stopped=r.stopped, last_line=r.last_line)
        entry.update(_vehicle_section(v, _job_metrics(inputs.out / v / "metrics.json")))
        checks.append({"check": f"{v} job done", "pass": r.status == 0,
                       "detail": f"exit {r.status}" + (f" ({r.stopped})" if r.stopped else "")})
        tlog = inputs.tlogs[v] or inputs.out / v / "run.tlog"
        entry["tlog"] = str(tlog)
        try:
            tracks[v] = track_from_tlog(tlog, inputs.map, name=v)
        except TrackError as exc:
            entry["track"] = None
            checks.append({"check": f"{v} track", "pass": False, "detail": str(exc)})
        else:
            worked[v] = lanes_on_track(tracks[v], lanes, headlands)
            entry["lanes_worked"] = [list(k) for k in worked[v]]
            span = motion_span(tracks[v])
            entry["moving_s"] = None if span is None else [round(span[0], 3),
                                                           round(span[1], 3)]
        vehicles[v] = entry
    # every lane once, by the vehicle it was given to
    for v, work in plan.work.items():
        if not work.lanes or v not in worked:
            continue
        missing = [k for k in work.lanes if k not in worked[v]]
        checks.append({"check": f"{v} worked its lanes", "pass": not missing,
                       "detail": "all" if not missing else
                       "missing " + ", ".join(f"lane {k[1]} of parcel {k[0]}" for k in missing)})
    twice = sorted(set(worked.get("rover", [])) & set(worked.get("copter", [])))
    checks.append({"check": "every lane once", "pass": not twice,
                   "detail": "no lane worked by both" if not twice else
                   "worked by both: " + ", ".join(f"lane {k[1]}" for k in twice)})
    co: dict[str, Any] | None = None
    if len(tracks) == 2:
        co = report(tracks["rover"], tracks["copter"], headlands)
        co["pass"] = bool(co["pass"])
        checks.append({"check": "never in one headland at once", "pass": bool(co["pass"]),
                       "detail": f"{co['count']} interval(s), {co['total_s']} s, over "
                                 f"{co['common_time_s']} s of common time"})
    elif sum(1 for w in plan.work.values() if w.lanes) == 2:
        checks.append({"check": "never in one headland at once", "pass": False,
                       "detail": "not both tracks could be read"})
    spans = [s for v in tracks if (s := motion_span(tracks[v])) is not None]
    makespan = (max(e for _, e in spans) - min(b for b, _ in spans)) if spans else None
    if why:
        checks.append({"check": "ran to the end", "pass": False, "detail": why})
    passed = all(c["pass"] for c in checks) and bool(checks)
    return {"schema": SCHEMA, "pass": passed, "map": inputs.map_dir,
            "plan": {"rule": plan.rule, "makespan_estimate_s": round(plan.makespan_s, 3),
                     "waits_planned": len(plan.waits)},
            "vehicles": vehicles, "co_occupancy": co,
            "makespan_s": None if makespan is None else round(makespan, 3),
            "clock": "time_boot_ms of each vehicle (one simulated time in a clock group)",
            "gate_events": gate_log, "checks": checks, "stopped": why or None}


# ------------------------------------------------------------------------------ the command


def _plain(value: Any) -> Any:
    """numpy scalars (a job's metrics, the co-occupancy report) as JSON's own."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def run_field(inputs: FieldInputs) -> int:
    out = inputs.out
    out.mkdir(parents=True, exist_ok=True)
    headlands = read_headlands(inputs.map)
    lanes = lane_works(inputs.map, headlands)
    plan = split_work(lanes, starts=starts_from(headlands, lanes, inputs.starts))
    write_text_atomic(out / "plan.json", json.dumps(plan.to_dict(), indent=1) + "\n")
    orders: dict[str, Path] = {}
    for v, order in work_orders(plan).items():
        path = out / f"{v}.json"
        write_work_order(order, path)
        orders[v] = path
    print(f"{PROG}: {plan.rule}; " + "; ".join(
        f"{v}: {len(w.lanes)} lane(s)" for v, w in plan.work.items()), flush=True)
    runs: dict[str, VehicleRun] = {}
    gate_log: list[dict[str, Any]] = []
    t0 = time.monotonic()
    try:
        with contextlib.ExitStack() as stack:
            logs: dict[str, IO[str]] = {
                v: stack.enter_context(open(out / f"{v}.log", "w", encoding="utf-8"))
                for v in orders}
            why = asyncio.run(_until_signalled(inputs, orders, runs, gate_log, logs))
    except GateServerError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        why = "interrupted"
    result = judge(inputs, plan, lanes, headlands, runs, why, gate_log)
    result["wall_s"] = round(time.monotonic() - t0, 3)
    write_text_atomic(out / "field.json",
                      json.dumps(result, indent=1, allow_nan=False, default=_plain) + "\n")
    if result["pass"]:
        print(f"{PROG}: pass: makespan {result['makespan_s']} s, no co-occupancy; "
              f"{out / 'field.json'}", flush=True)
        return 0
    failed = [f"{c['check']}: {c['detail']}" for c in result["checks"] if not c["pass"]]
    print(f"{PROG}: fail: {'; '.join(failed) or 'nothing checked'}", file=sys.stderr)
    return 1


def run_field_command(args: argparse.Namespace) -> int:
    try:
        inputs = field_inputs(args)
    except (FieldInputError, PlanningError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    try:
        return run_field(inputs)
    except PlanningError as exc:  # no headlands, no lanes: the map cannot be split
        print(f"{PROG}: --map {inputs.map_dir}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{PROG}: --out {inputs.out}: {exc.strerror or exc}", file=sys.stderr)
        return 1


__all__ = ["FieldInputError", "add_field_command", "judge", "lanes_on_track", "motion_span",
           "run_field", "run_field_command"]
