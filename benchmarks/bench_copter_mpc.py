"""The quadrotor's linear MPC (12 states, 4 inputs, N = 20): set-up and per-step cost, DAQP
next to OSQP, warm next to cold, on the QPs of a real flight.

    python -m benchmarks.bench_copter_mpc [--quick]

A closed loop over the synthetic vineyard (`companion.guidance.synthetic`: the plant 10 %
heavy with 10 % less inertia and a 50 ms motor lag, 2 m/s wind with turbulence) is recorded;
every variant then steps through the same recorded states, interleaved step by step so a
change of the machine's load falls on all alike. Per step: the whole `control` call and the
QP alone (timed around the solver interface's `solve`, the Python call included), wall time
(perf_counter) and CPU time (thread_time) — on a shared machine wall time includes waiting
for a core. Accuracy: every 10th QP's first input against a tight Clarabel solve (the
criterion: within 1e-3 of the input's range). The closed loop's real-time factor: simulated
seconds per second of CPU, controller and plant together, lockstep on the own model.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.qp_timing import TimedSolver, stats_us
from companion.control import (
    CopterController,
    CopterDesign,
    QuadrotorParams,
    QuadrotorPlant,
    design_copter,
)
from companion.control.closed_loop import BoundedWind
from companion.control.copter_loop import fly_copter
from companion.control.copter_mpc import condensed_qp
from companion.control.qp import make_solver
from companion.guidance import CopterReference, build_copter_reference
from companion.guidance.synthetic import synthetic_vineyard

DT = 0.02


def _flight(design: CopterDesign, reference: CopterReference,
            steps: int) -> tuple[np.ndarray, dict[str, float]]:
    """The recorded states of the heavy, lagged plant in wind; the loop's CPU time."""
    wind = BoundedWind(1.0, 0.3, 2.0).sequence(steps, DT, np.random.default_rng(1))
    wind += 2.0 * np.array([math.cos(0.6), math.sin(0.6), 0.0])
    plant = QuadrotorPlant(QuadrotorParams().scaled(1.1, 0.9), motor_time_constant_s=0.05)
    x0 = np.zeros(12)
    x0[:3] = reference.trajectory.position_ned_m[0]
    ctl = CopterController(design, reference.trajectory)
    c0, w0 = time.process_time(), time.perf_counter()
    track = fly_copter(ctl, plant, x0, steps, wind)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    flown = steps * DT
    return track.states, {"simulated_s": flown, "cpu_s": cpu, "wall_s": wall,
                          "real_time_factor_cpu": flown / cpu,
                          "real_time_factor_wall": flown / wall,
                          "fallbacks": track.fallbacks}


def _accuracy(ctl: CopterController, timed: TimedSolver) -> dict[str, Any]:
    """Worst |u0 − u0_ref| / range over the recorded QPs (every 10th), Clarabel as ref."""
    import clarabel
    import scipy.sparse as sp

    qp = ctl.qp
    width = ctl.design.input_upper - ctl.design.input_lower
    big_a = np.vstack([np.eye(qp.h.shape[0]), qp.a_rows])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    worst, count, unsolved = 0.0, 0, 0
    for f, lower, upper, y in timed.problems[::10]:
        lo = np.concatenate([qp.var_lower, lower])
        up = np.concatenate([qp.var_upper, upper])
        fu, fl = np.isfinite(up), np.isfinite(lo)
        a = sp.csc_matrix(np.vstack([big_a[fu], -big_a[fl]]))
        b = np.concatenate([up[fu], -lo[fl]])
        sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(qp.h)), f, a, b,
                                     [clarabel.NonnegativeConeT(b.size)], settings).solve()
        if str(sol.status) != "Solved":
            continue
        if y is None:
            unsolved += 1
            continue
        worst = max(worst, float(np.max(np.abs(np.asarray(sol.x)[:4] - y[:4]) / width)))
        count += 1
    return {"worst_first_input_error_of_range": worst, "compared": count,
            "unsolved_by_solver": unsolved, "meets_1e-3": bool(worst <= 1e-3)}


def _variants(design: CopterDesign, reference: CopterReference, states: np.ndarray,
              specs: dict[str, tuple[str, bool, float | None]]) -> dict[str, Any]:
    built: dict[str, tuple[CopterController, TimedSolver]] = {}
    for name, (solver, warm, tol) in specs.items():
        timed = TimedSolver(make_solver(solver, warm_start=warm, tolerance=tol), keep=True)
        built[name] = (CopterController(design, reference.trajectory, solver=timed), timed)
    wall: dict[str, list[int]] = {name: [] for name in specs}
    cpu: dict[str, list[int]] = {name: [] for name in specs}
    iters: dict[str, list[int]] = {name: [] for name in specs}
    fallbacks = dict.fromkeys(specs, 0)
    for k, x in enumerate(states):
        for name, (ctl, _timed) in built.items():
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            _u, st = ctl.control(x, k * DT)
            wall[name].append(time.perf_counter_ns() - w0)
            cpu[name].append(time.thread_time_ns() - c0)
            iters[name].append(st.iterations)
            fallbacks[name] += not st.ok
    out: dict[str, Any] = {}
    for name, (ctl, timed) in built.items():
        out[name] = {"step_wall_us": stats_us(wall[name]), "step_cpu_us": stats_us(cpu[name]),
                     "qp_wall_us": stats_us(timed.wall), "qp_cpu_us": stats_us(timed.cpu),
                     "iterations_median": float(np.median(iters[name])),
                     "fallback_steps": fallbacks[name], "accuracy": _accuracy(ctl, timed)}
    return out


def _time(fn: Callable[[], object], repeats: int) -> dict[str, float]:
    wall, cpu = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"wall_ms_median": statistics.median(wall) * 1e3,
            "cpu_ms_median": statistics.median(cpu) * 1e3, "wall_ms_min": min(wall) * 1e3}


def _setup(cache: Path, reference: CopterReference, repeats: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench-copter-cold-") as cold:
        c0, w0 = time.process_time(), time.perf_counter()
        design_copter(cache_dir=Path(cold))  # Jacobians (CasADi, built once), ZOH, DARE
        out["design_cold_first_in_process"] = {"wall_ms": (time.perf_counter() - w0) * 1e3,
                                               "cpu_ms": (time.process_time() - c0) * 1e3}
    design = design_copter(cache_dir=cache)
    out["design_from_cache"] = _time(lambda: design_copter(cache_dir=cache), repeats)
    out["condensed_qp_build"] = _time(lambda: condensed_qp(design), repeats)
    for solver in ("daqp", "osqp"):
        out[f"controller_build_{solver}"] = _time(
            lambda s=solver: CopterController(design, reference.trajectory,  # type: ignore[misc]
                                              solver=make_solver(s)), repeats)
    v = synthetic_vineyard()
    out["reference_build_vineyard"] = _time(
        lambda: build_copter_reference(v.route_ne_m, v.ground, rows=v.rows), repeats)
    return out


def run(repeats: int = 10, seconds: float = 40.0) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-copter-") as cache_dir:
        return _run(Path(cache_dir), repeats, seconds)


def _run(cache: Path, repeats: int, seconds: float) -> dict[str, Any]:
    results: dict[str, Any] = {"OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
                               "load_average": os.getloadavg(),
                               "qp": {"variables": 80, "rows": 320, "horizon": 20}}
    v = synthetic_vineyard()
    reference = build_copter_reference(v.route_ne_m, v.ground, rows=v.rows)
    results["setup"] = _setup(cache, reference, repeats)
    design = design_copter(cache_dir=cache)
    steps = min(reference.trajectory.samples, round(seconds / DT))
    states, loop = _flight(design, reference, reference.trajectory.samples)
    results["closed_loop_whole_flight"] = loop
    results["steps"] = steps
    # (solver, warm start, OSQP eps): qp.py's default OSQP eps is 1e-5; OSQP's own is 1e-3
    specs = {"daqp_warm": ("daqp", True, None), "daqp_cold": ("daqp", False, None),
             "osqp_warm": ("osqp", True, None), "osqp_cold": ("osqp", False, None),
             "osqp_warm_eps_1e-3": ("osqp", True, 1e-3)}
    # the stretch with the first turn in it (take-off, lane 1, the headland)
    results["variants"] = _variants(design, reference, states[:steps], specs)
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(3 if args.quick else 10, 10.0 if args.quick else 40.0), indent=2))
