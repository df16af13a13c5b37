"""`companion run --vehicle copter --connect URL --map DIR [--route DIR] --out DIR`: the
quadrotor's in-row flight under the MPC (`companion.jobs.copter`), as `companion run` runs
its other jobs (`companion.run`: the same outputs, signals and exit statuses).

Exit 0 once landed back at home and disarmed; 1 when aborted (the reason in one line on
stderr); 2 for bad input (one line, no traceback) — among them a map the flight cannot be
planned on (no lane fits, home outside the parcel, a return home that does not clear the
canopy by 1 m: the message says where, and from what `--return-agl-m` it would).

`--work FILE` (a work order, `companion.coop.work`) flies exactly its lanes, in its order, each
entered from its side; `--headlands HOST:PORT` names the headland gate the job holds short of
each headland by (`companion.jobs.copter_gate`): without it the job is alone in the field
(`OpenGate`); with it, `companion.coop.client.headland_gate` (`headland_gate_opener` is the
one place it is chosen).

`--out DIR` gets `run.tlog`, `telemetry.csv` (one row per ODOMETRY), `metrics.json` (outcome,
durations, states, mode changes and the flight's figures from the companion's own steps:
height above the terrain and speed on the lanes, distance from the row axes, the return's
clearance, the landing, inputs against their limits, effort in turns and lanes, QP solve
times, fallbacks) and `flight.npz` (every commanded step: time, state, inputs, reference
sample, and the reference itself) and the pictures of Figs 20-21 (`copter_plots`: track.png,
track_3d.png, states.png, inputs.png), each written under a temporary name and renamed.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import math
import os
import sys
from collections.abc import Callable
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.control.copter_metrics import flight_metrics
from companion.control.copter_mpc import CopterPlanSource, design_copter
from companion.coop.client import headland_gate
from companion.coop.gate import HeadlandGate, OpenGate
from companion.coop.wire import GateWireError, parse_address
from companion.coop.work import WorkOrder, WorkOrderError, read_work_order
from companion.errors import VehicleError
from companion.guidance.copter_reference import CopterReferenceSettings
from companion.guidance.errors import GuidanceError
from companion.jobs import copter_plots
from companion.jobs.copter import CopterJobSettings, CopterReport, fly_copter_map
from companion.jobs.copter_gate import CopterGateError
from companion.jobs.copter_plan import CopterPlanError
from companion.planning.copter import CopterProfile
from companion.planning.errors import PlanningError
from companion.planning.mapdata import VineyardMap, load_map
from companion.run import (
    RunInputError,
    _ModeLog,
    _Outputs,
    execute,
    print_listening,
    record_runner,
    resolve,
)
from companion.services.offboard import JobOutcome, OffboardRunner, RunnerSettings
from companion.vehicle import Vehicle, open_vehicle
from mission_io.errors import LinkError, ProtocolError
from mission_io.link import parse_url
from mission_io.modes import VehicleKind

Message = Any


GateOpener = Callable[[Vehicle], AbstractAsyncContextManager[HeadlandGate]]


def headland_gate_opener(args: argparse.Namespace) -> GateOpener:
    """The one place the headland gate is chosen: without --headlands, `OpenGate` (alone in
    the field); with it, the networked client of `companion field`'s gate."""
    if args.headlands is None:
        return lambda vehicle: contextlib.nullcontext(OpenGate())
    try:
        parse_address(args.headlands)
    except GateWireError as exc:
        raise RunInputError(str(exc)) from None
    address, timeout_s = args.headlands, args.timeout_s
    return lambda vehicle: headland_gate(address, "copter", timeout_s)


@dataclass(frozen=True, eq=False)
class CopterInputs:
    settings: CopterJobSettings
    out: Path | None
    work: WorkOrder | None
    open_gate: GateOpener


def copter_settings(args: argparse.Namespace) -> tuple[CopterJobSettings, Path | None]:
    """`copter_inputs`' settings and output folder (what `companion run` checks)."""
    inputs = copter_inputs(args)
    return inputs.settings, inputs.out


def copter_inputs(args: argparse.Namespace) -> CopterInputs:
    """Everything checked before connecting: RunInputError naming the first problem."""
    try:
        parse_url(args.connect)
    except LinkError as exc:
        raise RunInputError(f"--connect: {exc}") from None
    if args.route is not None:
        raise RunInputError(f"--route {args.route}: a planned route folder is not built for "
                            "the copter yet (`companion plan` plans the rover's); the copter "
                            "plans its own route through --map")
    if args.controller is not None and args.controller != "mpc":
        raise RunInputError(f"--controller {args.controller}: the copter's map job flies the "
                            "linear MPC ('mpc')")
    for name, value in (("--timeout", args.timeout_s), ("--max-time-s", args.max_time_s),
                        ("--return-agl-m", args.return_agl_m)):
        if not (math.isfinite(value) and value > 0):
            raise RunInputError(f"{name} must be a number > 0, not {value!r}")
    if args.lanes is not None and args.lanes < 1:
        raise RunInputError(f"--lanes must be >= 1, not {args.lanes}")
    if not os.path.isdir(args.map):
        raise RunInputError(f"--map {args.map}: not a directory")
    try:
        vmap = load_map(args.map)  # read again once home is known; bad folders fail here
    except PlanningError as exc:
        raise RunInputError(f"--map: {exc}") from None
    work = None
    if args.work is not None:
        work = _work_order(Path(args.work), vmap)
    open_gate = headland_gate_opener(args)
    out = None
    if args.out is not None:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise RunInputError(f"--out {args.out}: exists and is not a directory")
    try:
        reference = CopterReferenceSettings(return_height_agl_m=args.return_agl_m)
    except GuidanceError as exc:
        raise RunInputError(f"--return-agl-m: {exc}") from None
    return CopterInputs(CopterJobSettings(CopterProfile(max_lanes=args.lanes), reference),
                        out, work, open_gate)


def _work_order(path: Path, vmap: VineyardMap) -> WorkOrder:
    """The copter's work order at `path`, its lanes all in the map."""
    try:
        work = read_work_order(path)
    except WorkOrderError as exc:
        raise RunInputError(f"--work: {exc}") from None
    if work.vehicle != "copter":
        raise RunInputError(f"--work: {path}: the work order is the {work.vehicle}'s, not the "
                            "copter's")
    have = {(lane.parcel, lane.lane) for lane in vmap.lanes}
    for i, (parcel, lane) in enumerate(work.lanes):
        if (parcel, lane) not in have:
            raise RunInputError(f"--work: {path}: lanes[{i}]: lane {lane} of parcel {parcel} "
                                f"is not in the map {vmap.source} (it has {len(have)} lanes)")
    return work


def _flight_figures(report: CopterReport) -> dict[str, Any]:
    plan, steps = report.plan, report.steps
    if plan is None or not steps.states:
        return {}
    states, inputs = np.array(steps.states), np.array(steps.inputs)
    m = flight_metrics(states, inputs, np.array(steps.reference_index), plan.reference,
                       plan.rows, plan.ground, design_copter())
    solve = np.array(steps.solve_times_s) * 1e6
    cpu = (None if steps.cpu_first_s is None or steps.cpu_last_s is None
           else steps.cpu_last_s - steps.cpu_first_s)
    held = np.array(steps.holding, dtype=bool)
    if held.size != len(steps.states):
        held = np.zeros(len(steps.states), dtype=bool)
    # the lanes' speed on the nominal's timing only (a hold short of a headland brakes)
    timed = flight_metrics(states[~held], inputs[~held],
                           np.array(steps.reference_index)[~held], plan.reference,
                           plan.rows, plan.ground, design_copter()) if np.any(held) else m
    return {
        "lanes": len(plan.route.passes),
        "lane_order": [[ln.parcel, ln.lane, side] for ln, side in
                       zip(plan.route.passes, plan.route.entry_sides, strict=True)],
        "held_s": round(float(np.count_nonzero(held)) * plan.reference.trajectory.dt_s, 2),
        "gate": [event.to_dict() for event in report.gate_events],
        "route_length_m": round(plan.route.length_m, 2),
        "return_height_agl_m": plan.reference.return_height_agl_m,
        "return_clearance_planned_m": None if plan.reference.return_clearance is None
        else round(plan.reference.return_clearance.min_clearance_m, 3),
        "steps": len(steps.states), "fallbacks": report.fallbacks,
        "lane_height_error_max_m": round(m.lane_height_error_max_m, 4),
        "lane_speed_m_s": [round(timed.lane_speed_min_m_s, 3),
                           round(timed.lane_speed_max_m_s, 3)],
        "lane_cross_track_max_m": round(m.lane_cross_track_max_m, 4),
        "min_row_distance_m": round(m.min_row_distance_m, 3),
        "return_min_clearance_m": None if m.return_min_clearance_m is None
        else round(m.return_min_clearance_m, 3),
        "landing_distance_m": round(m.landing_distance_m, 3),
        "input_limit_ratio_max": round(m.input_limit_ratio_max, 3),
        "effort": {"lanes_torque_rms": round(m.effort_lanes.torque_rms, 5),
                   "turns_torque_rms": round(m.effort_turns.torque_rms, 5),
                   "lanes_thrust_rate_rms_n_s": round(m.effort_lanes.thrust_rate_rms_n_s, 4),
                   "turns_thrust_rate_rms_n_s": round(m.effort_turns.thrust_rate_rms_n_s, 4)},
        "solver_us": {"median": round(float(np.median(solve)), 1),
                      "p99": round(float(np.percentile(solve, 99)), 1)},
        # the whole process (MAVLink, runner, tlog, MPC) while it commanded, per step
        "cpu_commanding_s": None if cpu is None else round(cpu, 3),
        "cpu_per_step_us": None if cpu is None
        else round(1e6 * cpu / max(1, len(steps.states) - 1), 1),
    }


def _flight_npz(report: CopterReport) -> bytes:
    plan, steps = report.plan, report.steps
    assert plan is not None
    tr = plan.reference.trajectory
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer, time_s=np.array(steps.times_s), states=np.array(steps.states).reshape(-1, 12),
        inputs=np.array(steps.inputs).reshape(-1, 4),
        reference_index=np.array(steps.reference_index, dtype=int),
        holding=np.array(steps.holding, dtype=bool),
        plan_source=np.array([list(CopterPlanSource).index(p) for p in steps.plans], dtype=int),
        reference_position_ned_m=tr.position_ned_m, reference_yaw_rad=tr.yaw_rad,
        reference_phase=plan.reference.phase, reference_ground_m=plan.reference.ground_m,
        origin_alt_m=np.array(plan.reference.origin_alt_m))
    return buffer.getvalue()


def _pictures(report: CopterReport) -> dict[str, bytes]:
    plan, steps = report.plan, report.steps
    assert plan is not None
    t, x = np.array(steps.times_s), np.array(steps.states)
    u, k = np.array(steps.inputs), np.array(steps.reference_index, dtype=int)
    return {"track.png": copter_plots.track_png(plan, x, k),
            "track_3d.png": copter_plots.track_3d_png(plan, x),
            "states.png": copter_plots.states_png(plan, t, x, k),
            "inputs.png": copter_plots.inputs_png(plan, design_copter(), t, u, k)}


async def _session(args: argparse.Namespace, inputs: CopterInputs,
                   outputs: _Outputs, metrics: dict[str, Any]) -> tuple[int, str]:
    link = resolve(args)  # signing, rates, the flavour asked for (companion.run)
    vs = link.vehicle_settings(outputs.tlog_part)

    report: CopterReport | None = None
    try:
        async with open_vehicle(args.connect, vs, on_open=print_listening) as vehicle:
            metrics.update(flavour=vehicle.flavour.value, system_id=vehicle.target[0])
            link.check(vehicle, VehicleKind.COPTER)
            print(f"companion run: copter ({vehicle.flavour.value}, system "
                  f"{vehicle.target[0]}, {vehicle.mode}) on {args.connect}: planning the "
                  f"in-row flight through {args.map} from its home", flush=True)
            outputs.vehicle = vehicle
            modes = _ModeLog(vehicle)

            def on_state(msg: Message) -> None:
                modes.on_state(msg)
                outputs.on_state(msg)

            runner_settings = RunnerSettings(max_job_s=args.max_time_s)
            with vehicle.link.listen(["HEARTBEAT"], modes.on_heartbeat, source=vehicle.target):
                try:
                    async with inputs.open_gate(vehicle) as gate, OffboardRunner(
                            vehicle, runner_settings, on_state=on_state) as runner:
                        try:
                            report = await fly_copter_map(vehicle, runner, args.map,
                                                          inputs.settings, work=inputs.work,
                                                          gate=gate)
                        finally:
                            record_runner(metrics, runner)
                finally:
                    metrics["mode_changes"] = modes.changes
    except VehicleError as exc:
        return 1, str(exc)
    except ProtocolError as exc:
        return 1, f"the vehicle did not do as asked: {exc}"
    except (CopterPlanError, PlanningError, CopterGateError) as exc:
        raise RunInputError(str(exc)) from None
    assert report is not None
    metrics["flight"] = _flight_figures(report)
    metrics["flight"].update(started_s=report.started_s, ended_s=report.ended_s)
    if report.plan is not None and report.steps.states and outputs.out is not None:
        outputs.files["flight.npz"] = _flight_npz(report)
        outputs.files.update(_pictures(report))
    return (0 if report.outcome is JobOutcome.DONE else 1), report.reason


def run_copter_map(args: argparse.Namespace, open_gate: GateOpener | None = None) -> int:
    """The copter's map job (module docstring); the exit status. `open_gate`: the headland
    gate to hold short by instead of --headlands' (tests script one)."""
    try:
        inputs = copter_inputs(args)
        if open_gate is not None:
            inputs = dataclasses.replace(inputs, open_gate=open_gate)
        outputs = _Outputs(inputs.out)
    except RunInputError as exc:
        print(f"companion run: {exc}", file=sys.stderr)
        return 2
    metrics: dict[str, Any] = {
        "command": "companion run", "vehicle": "copter", "flavour": None, "system_id": None,
        "job": "copter-map", "outcome": "aborted", "reason": "",
        "durations": {"wall_s": 0.0, "vehicle_s": 0.0}, "map": str(args.map),
        "mode_changes": [],
    }
    if inputs.work is not None:
        metrics["work"] = inputs.work.to_dict()
    return execute(lambda: _session(args, inputs, outputs, metrics), outputs, metrics)


__all__ = ["CopterInputs", "GateOpener", "copter_inputs", "copter_settings",
           "headland_gate_opener", "run_copter_map"]
