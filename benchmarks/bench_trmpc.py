"""The flying wing's TRMPC: set-up and per-step cost, DAQP next to OSQP, warm next to cold.

    python -m benchmarks.bench_trmpc [--quick]

Steps are replayed from a recorded closed loop (the survey leg of `companion.control.
closed_loop`, 1 m/s turbulence, the plant at mass +10 %, aerodynamics −10 %), so every
variant solves the QPs of a real flight. Per step: wall time (perf_counter) and CPU time
(thread_time) — on a shared machine wall time includes waiting for a core. The QP alone is
timed around the solver interface's `solve` (the Python call included). Accuracy: each
solver's first input against a tight Clarabel solve of the same QP (the design's criterion:
within 1e-3 of the input's range). Set-up: each stage of a warm-cache build, and the cold
(LMI, trim table, terminal-set LPs) build once. OPENBLAS_NUM_THREADS is recorded: on 2 cores
OpenBLAS threads make the set-up's small matrix products slower, not faster.
"""

from __future__ import annotations

import argparse
import json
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
    ControllerSettings,
    FlightReference,
    FlyingWingController,
    FlyingWingParams,
    FlyingWingPlant,
    ModelDesign,
    design_controller,
    design_model,
)
from companion.control.closed_loop import BoundedWind, fly, survey_leg
from companion.control.design import error_tube, input_bounds, state_bounds
from companion.control.flying_wing import ALTITUDE, air_relative
from companion.control.invariant import maximal_admissible_set, tighten
from companion.control.mpc import LinearMpc, condensed_qp
from companion.control.qp import make_solver
from companion.control.trim import trim

DT = 0.02


def _recorded(model: ModelDesign, cache: Path, seconds: float
              ) -> list[tuple[np.ndarray, FlightReference]]:
    steps = int(seconds / DT)
    ctl = FlyingWingController(design_controller(model, ControllerSettings(), cache))
    ref = survey_leg()
    wind = BoundedWind(1.0, 0.0, 2.0, direction_rad=0.7).sequence(
        steps, DT, np.random.default_rng(1))
    x0 = model.cruise.state.copy()
    x0[ALTITUDE] = 200.0
    track = fly(ctl, FlyingWingPlant(FlyingWingParams().scaled(1.1, 0.9)), x0, ref, steps, wind)
    return [(air_relative(track.states[k], wind[k]), ref(k * DT)) for k in range(steps)]


def _controller(model: ModelDesign, cache: Path, tube: bool, solver: str, form: str,
                warm: bool, accuracy: bool) -> tuple[FlyingWingController, list[TimedSolver]]:
    settings = ControllerSettings(tube=tube, solver=solver, qp_form=form)
    ctl = FlyingWingController(design_controller(model, settings, cache))
    timed = []
    for mpc in (ctl._lon, ctl._lat):  # the benchmark wraps the controller's own solvers
        t = TimedSolver(make_solver(solver, warm_start=warm), keep=accuracy)
        mpc.solver = t
        qp = mpc.qp
        t.setup(qp.h, qp.a, qp.var_lower, qp.var_upper, qp.lower0, qp.upper0)
        timed.append(t)
    ctl.reset()
    return ctl, timed


def _variants(model: ModelDesign, cache: Path,
              recorded: list[tuple[np.ndarray, FlightReference]],
              specs: dict[str, tuple[bool, str, str, bool, bool]]) -> dict[str, Any]:
    """Every variant steps through the same recording, interleaved step by step, so that a
    change of the machine's load falls on all of them alike."""
    built = {name: _controller(model, cache, *spec) for name, spec in specs.items()}
    wall: dict[str, list[int]] = {name: [] for name in specs}
    cpu: dict[str, list[int]] = {name: [] for name in specs}
    iters: dict[str, list[int]] = {name: [] for name in specs}
    fallbacks = dict.fromkeys(specs, 0)
    for x, ref in recorded:
        for name, (ctl, _timed) in built.items():
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            _u, st = ctl.control(x, ref)
            wall[name].append(time.perf_counter_ns() - w0)
            cpu[name].append(time.thread_time_ns() - c0)
            iters[name].append(st.longitudinal.iterations + st.lateral.iterations)
            fallbacks[name] += not st.ok
    out: dict[str, Any] = {}
    for name, (ctl, timed) in built.items():
        res: dict[str, Any] = {
            "step_wall_us": stats_us(wall[name]), "step_cpu_us": stats_us(cpu[name]),
            "qp_wall_us": {m: stats_us(t.wall) for m, t in zip(("lon", "lat"), timed,
                                                                  strict=True)},
            "qp_cpu_us": {m: stats_us(t.cpu) for m, t in zip(("lon", "lat"), timed,
                                                                strict=True)},
            "iterations_per_step_median": float(np.median(iters[name])),
            "fallback_steps": fallbacks[name],
        }
        if timed[0].keep:
            res["accuracy"] = {m: _accuracy(mpc, t) for m, mpc, t in
                               zip(("lon", "lat"), (ctl._lon, ctl._lat), timed, strict=True)}
        out[name] = res
    return out


def _accuracy(mpc: LinearMpc, timed: TimedSolver) -> dict[str, float]:
    """Worst |v0 − v0_ref| / range over the recorded QPs (every 10th), Clarabel as ref."""
    import clarabel
    import scipy.sparse as sp

    qp, d = mpc.qp, mpc.design
    m = d.model.b.shape[1]
    width = 2 * d.v_bounds
    big_a = np.vstack([np.eye(qp.h.shape[0]), qp.a])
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
        worst = max(worst, float(np.max(np.abs(np.asarray(sol.x)[:m] - y[:m]) / width)))
        count += 1
    return {"worst_first_input_error_of_range": worst, "compared": count,
            "unsolved_by_solver": unsolved, "meets_1e-3": bool(worst <= 1e-3)}


def _time(fn: Callable[[], object], repeats: int) -> dict[str, float]:
    wall, cpu = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"wall_ms_median": statistics.median(wall) * 1e3,
            "cpu_ms_median": statistics.median(cpu) * 1e3, "wall_ms_min": min(wall) * 1e3}


def _setup(cache: Path, repeats: int) -> dict[str, Any]:
    params = FlyingWingParams()
    out: dict[str, Any] = {}
    t0 = time.perf_counter()
    trim(params, 12.0)
    out["trim_first_call_ms"] = (time.perf_counter() - t0) * 1e3  # builds the NLP too
    out["trim_ipopt"] = _time(lambda: trim(params, 12.0), repeats)
    with tempfile.TemporaryDirectory(prefix="bench-trmpc-cold-") as cold_dir:
        cold = Path(cold_dir)
        c0, w0 = time.process_time(), time.perf_counter()
        model = design_model(cache_dir=cold)
        design_controller(model, ControllerSettings(), cold)
        out["cold_design_incl_lmi_trim_table_terminal_lps"] = {
            "wall_ms": (time.perf_counter() - w0) * 1e3,
            "cpu_ms": (time.process_time() - c0) * 1e3}
    design_model(cache_dir=cache)  # make sure the shared cache is warm
    out["model_from_cache_k_trims"] = _time(lambda: design_model(cache_dir=cache), repeats)
    model = design_model(cache_dir=cache)
    s = model.settings
    lon_x, lat_x = state_bounds(s.constraints, s.cruise_airspeed_m_s)
    lon_u, lat_u = input_bounds(s.constraints, model.params, model.cruise)
    cs = ControllerSettings()
    tubes = {}

    def mrpi() -> None:
        for name, mdl, k, xb in (("lon", model.longitudinal, model.k_longitudinal, lon_x),
                                 ("lat", model.lateral, model.k_lateral, lat_x)):
            tubes[name] = (error_tube(mdl, k, xb, cs.wind, cs.mrpi_epsilon,
                                      cs.model_error_fraction), mdl, k, xb)

    out["mrpi_both"] = _time(mrpi, repeats)
    out["mrpi_s"] = {name: t[0].s for name, t in tubes.items()}
    out["mrpi_alpha"] = {name: t[0].alpha for name, t in tubes.items()}

    def tightening() -> None:
        for (tube, mdl, k, xb), ub in zip(tubes.values(), (lon_u, lat_u), strict=True):
            n = mdl.a.shape[0]
            tighten(np.ones(n), np.hstack([np.eye(n), np.zeros((n, 3))]), tube,
                    tuple(mdl.state_names))
            ks = (k * xb[None, :]) / ub[:, None]
            tighten(np.ones(k.shape[0]), np.hstack([ks, np.zeros((k.shape[0], 3))]), tube,
                    tuple(mdl.input_names))

    out["tightening_both"] = _time(tightening, repeats)
    design = design_controller(model, cs, cache)
    out["controller_design_warm_cache"] = _time(lambda: design_controller(model, cs, cache),
                                                repeats)
    d = design.longitudinal
    a_t = d.model.a + d.model.b @ d.k_terminal
    c = np.vstack([np.eye(5), d.k_terminal])
    cb = np.concatenate([d.z_bounds, d.v_bounds])
    out["terminal_set_lon_uncached"] = _time(lambda: maximal_admissible_set(a_t, c, cb), 1)
    out["terminal_rows"] = {"lon": int(design.longitudinal.terminal.h_rows.shape[0]),
                            "lat": int(design.lateral.terminal.h_rows.shape[0])}
    out["qp_build_both"] = _time(lambda: [(condensed_qp(design.longitudinal),
                                           condensed_qp(design.lateral))], repeats)
    out["controller_build_warm_cache_total"] = _time(
        lambda: FlyingWingController.build(cache_dir=cache), repeats)
    return out


def run(repeats: int = 10, seconds: float = 40.0) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-trmpc-") as cache_dir:
        return _run(Path(cache_dir), repeats, seconds)


def _run(cache: Path, repeats: int, seconds: float) -> dict[str, Any]:
    results: dict[str, Any] = {"OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
                               "load_average": os.getloadavg()}
    results["setup"] = _setup(cache, repeats)
    model = design_model(cache_dir=cache)
    recorded = _recorded(model, cache, seconds)
    results["steps"] = len(recorded)
    # (tube, solver, QP form, warm start, check accuracy)
    specs = {"trmpc_daqp_warm": (True, "daqp", "condensed", True, True),
             "trmpc_daqp_cold": (True, "daqp", "condensed", False, False),
             "trmpc_osqp_condensed_warm": (True, "osqp", "condensed", True, True),
             "trmpc_osqp_condensed_cold": (True, "osqp", "condensed", False, False),
             "trmpc_osqp_sparse_warm": (True, "osqp", "sparse", True, True),
             "mpc_daqp_warm": (False, "daqp", "condensed", True, False)}
    results["variants"] = _variants(model, cache, recorded, specs)
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(3 if args.quick else 10, 10.0 if args.quick else 40.0), indent=2))
