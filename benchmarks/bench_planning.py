"""The rover's planners on the synthetic Parcel F map: RRT* (the paper's, with its quartile
bins) next to the same planner without the bins and next to OMPL's RRTstar on the same problem,
map and collision check; the DWA step; the whole route.

    python -m benchmarks.bench_planning [--quick] [--map DIR]

Problems (forward only, Dubins steering of radius 2.6 m, footprint discs against the map's
distance transform with a 0.1 m margin, identical for all planners):

- headland_turn: from lane 7's mouth in the end headland to lane 8's (adjacent lanes, 2.5 m
  apart: no single arc fits), with a 1 x 1 m obstacle (a post, a bin) placed on the direct
  loop, so that the tree must search;
- lane_to_lane: from lane 7's mouth in the start headland, heading in, to lane 8's mouth on
  the same side heading out: through lane 7, a turn in the far headland, back through lane 8
  (~250 m). Our route planner does this as lane line + RRT* turn + lane line
  (`route_decomposed`); the pure planners must find it in the grid.

OMPL (`pip install ompl==2.0.1`, the `bench` extra; absent: reported as such) gets a
DubinsStateSpace with the map's bounds, a state validity checker calling the same footprint
test, the default discrete motion validator at 0.2 m, the path-length objective; it is polled
with solve(0.05) (its bindings refuse Python callbacks for intermediate solutions). Measured:
time to the first solution, and the best length after fixed budgets, over seeds; ratios ours /
OMPL and bins / no bins. DWA: one step's wall and CPU time, median and p99 (405 rollouts x 20
steps), now and as it was before (the whole-window step, `benchmarks.dwa_reference`), on the
same states, and whether they chose the same command. Wall-clock numbers on a shared machine
are noisy; CPU times are given too.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion.planning.clearance import ClearanceField
from companion.planning.curves import sample_paths, shortest_paths
from companion.planning.dwa import Dwa, DwaState
from companion.planning.lanes import lane_passes
from companion.planning.mapdata import VineyardMap, load_map
from companion.planning.route import RouteSettings, plan_connection, plan_route
from companion.planning.rrtstar import RrtSettings, RrtStar
from companion.planning.vehicle import RoverGeometry

G = RoverGeometry()
MARGIN = 0.1


def build_parcel_f(out: Path) -> Path:
    import subprocess

    cloud = out / "cloud.laz"
    subprocess.run([sys.executable, "-m", "companion", "map", "synth", "--out", str(cloud),
                    "--density", "150", "--seed", "1"], check=True, capture_output=True)
    subprocess.run([sys.executable, "-m", "companion", "map", "build", str(cloud), "--out",
                    str(out / "map"), "--no-pictures", "--quiet"], check=True)
    return out / "map"


def problems(m: VineyardMap) -> dict[str, dict[str, Any]]:
    lanes = {p.lane: p for p in lane_passes(m, G)}
    a, b = lanes[7], lanes[8]
    s = RrtSettings()
    # headland turn, with a post on the direct loop
    start, goal = a.exit_pose("end"), b.entry_pose("end")
    direct = shortest_paths(start[None], goal[None], s.radius_m, s.cost, False, 1, True)
    poses, _, _ = sample_paths(start[None], direct.kappa, direct.lengths_m, 0.1)
    far = poses[int(np.argmax(np.hypot(*(poses[:, :2] - start[:2]).T)))]
    blocked = m.blocked.copy()
    res = m.resolution_m
    r0, c0 = int(-far[1] / res), int(far[0] / res)
    blocked[r0 - 5:r0 + 5, c0 - 5:c0 + 5] = True
    turn_field = ClearanceField(blocked, res)
    pad = 8.0
    region = (min(start[0], goal[0]) - pad, max(start[0], goal[0]) + pad,
              min(start[1], goal[1]) - pad, max(start[1], goal[1]) + pad)
    return {
        "headland_turn": {"field": turn_field, "start": start, "goal": goal, "region": region,
                          "budgets_s": (0.5, 2.0, 5.0)},
        "lane_to_lane": {"field": m.field, "start": a.entry_pose("start"),
                         "goal": b.exit_pose("start"), "region": None,
                         "budgets_s": (2.0, 5.0, 10.0)},
    }


def _ours(p: dict[str, Any], bins: bool, seed: int) -> dict[str, Any]:
    budget = p["budgets_s"][-1]
    s = RrtSettings(max_iterations=10 ** 7, max_time_s=budget, quartile_bins=bins,
                    margin_m=MARGIN, stop_at_lower_bound=True)
    t0 = time.process_time()
    r = RrtStar(p["field"], G, s, p["region"]).plan(p["start"], p["goal"],
                                                     np.random.default_rng(seed))
    cpu = time.process_time() - t0
    v = s.cost.forward_speed_m_s
    at = {str(b): min((c * v for _, t, c in r.history if t <= b), default=None)
          for b in p["budgets_s"]}
    return {"first_solution_s": r.first_solution_s, "length_at_budget_m": at,
            "final_length_m": None if not r.found else r.length_m, "iterations": r.iterations,
            "nodes": r.nodes, "status": r.status, "cpu_s": round(cpu, 3)}


def _ompl(p: dict[str, Any], m: VineyardMap, seed: int) -> dict[str, Any] | str:
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        return "ompl not installed (pip install 'vineyard-companion[bench]')"
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(seed)
    field = p["field"]
    space = ob.DubinsStateSpace(RrtSettings().radius_m)
    bounds = ob.RealVectorBounds(2)
    h, w = m.grid.shape
    res = m.resolution_m
    region = p["region"] or (0.0, w * res, -h * res, 0.0)
    bounds.setLow(0, region[0])
    bounds.setHigh(0, region[1])
    bounds.setLow(1, region[2])
    bounds.setHigh(1, region[3])
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def valid(state: Any) -> bool:
        return bool(field.footprint_free(np.array(state.getX()), np.array(state.getY()),
                                         np.array(state.getYaw()), G, MARGIN))

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.2 / max(region[1] - region[0],
                                                    region[3] - region[2]))
    start, goal = space.allocState(), space.allocState()
    for st, pose in ((start, p["start"]), (goal, p["goal"])):
        st.setX(float(pose[0]))
        st.setY(float(pose[1]))
        st.setYaw(float(pose[2]))
    ss.setStartAndGoalStates(start, goal, 0.05)
    ss.setPlanner(og.RRTstar(si))
    ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    t0 = time.perf_counter()
    c0 = time.process_time()
    first = None
    at: dict[str, float | None] = {}
    budgets = list(p["budgets_s"])
    while budgets:
        ss.solve(0.05)
        now = time.perf_counter() - t0
        length = ss.getSolutionPath().length() if ss.haveExactSolutionPath() else None
        if length is not None and first is None:
            first = now
        while budgets and now >= budgets[0]:
            at[str(budgets.pop(0))] = length
    return {"first_solution_s": first, "length_at_budget_m": at,
            "final_length_m": at[str(p["budgets_s"][-1])],
            "cpu_s": round(time.process_time() - c0, 3)}


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else round(a / b, 3)


def compare(m: VineyardMap, seeds: tuple[int, ...], with_ompl: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, p in problems(m).items():
        runs: dict[str, list[Any]] = {"bins": [], "no_bins": [], "ompl": []}
        for seed in seeds:
            runs["bins"].append(_ours(p, True, seed))
            runs["no_bins"].append(_ours(p, False, seed))
            if with_ompl:
                runs["ompl"].append(_ompl(p, m, seed))

        def med(rs: list[Any], key: str, sub: str | None = None) -> float | None:
            vals = [(r[key] if sub is None else r[key].get(sub)) for r in rs
                    if isinstance(r, dict)]
            vals = [v for v in vals if v is not None]
            return None if not vals else float(np.median(vals))

        summary: dict[str, Any] = {}
        for k, rs in runs.items():
            if not rs:
                continue
            summary[k] = {"first_solution_s_median": med(rs, "first_solution_s"),
                          "solved_runs": sum(1 for r in rs if isinstance(r, dict)
                                             and r["first_solution_s"] is not None),
                          "runs": len(rs),
                          "length_at_budget_m_median": {str(b): med(rs, "length_at_budget_m",
                                                                    str(b))
                                                        for b in p["budgets_s"]}}
        ratios: dict[str, Any] = {}
        for other in ("ompl", "no_bins"):
            if other in summary:
                ratios[f"bins_vs_{other}"] = {
                    "first_solution_s": _ratio(summary["bins"]["first_solution_s_median"],
                                               summary[other]["first_solution_s_median"]),
                    "length_at_budget": {b: _ratio(summary["bins"]["length_at_budget_m_median"][b],
                                                   summary[other]["length_at_budget_m_median"][b])
                                         for b in summary["bins"]["length_at_budget_m_median"]}}
        out[name] = {"runs": runs, "summary": summary, "ratios": ratios}
    return out


def route_decomposed(m: VineyardMap) -> dict[str, Any]:
    """Lane 7, the far-side turn to lane 8, lane 8 back: what `companion plan` does."""
    lanes = {p.lane: p for p in lane_passes(m, G)}
    a, b = lanes[7], lanes[8]
    t0 = time.perf_counter()
    c0 = time.process_time()
    res, _ = plan_connection(m, G, RouteSettings(), a.exit_pose("end"), b.entry_pose("end"),
                             np.random.default_rng(1), "turn")
    return {"wall_s": round(time.perf_counter() - t0, 4),
            "cpu_s": round(time.process_time() - c0, 4),
            "length_m": round(a.length_m + res.length_m + b.length_m, 2),
            "turn": {"status": res.status, "iterations": res.iterations}}


def dwa_step(m: VineyardMap, steps: int) -> dict[str, Any]:
    """One DWA step, now ("after") and the whole-window step of before
    (`benchmarks.dwa_reference`, "before"), alternately on the same seeded states along a
    headland turn; CPU and wall time per step, median and p99, and how often they agree."""
    from benchmarks.dwa_reference import ReferenceStep
    from companion.planning.dwa import GuidePath

    lanes = {p.lane: p for p in lane_passes(m, G)}
    a, b = lanes[4], lanes[6]
    res, _ = plan_connection(m, G, RouteSettings(), a.exit_pose("end"), b.entry_pose("end"),
                             np.random.default_rng(1), "turn")
    poses, _ = res.sample(0.05)
    path = GuidePath.from_poses(poses, 1)
    dwa = Dwa(m.field, G)
    steppers: dict[str, Callable[..., Any]] = {"after": dwa.step, "before": ReferenceStep(dwa)}
    times: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in steppers}
    rng = np.random.default_rng(0)
    agree = 0
    for _ in range(steps):
        i = int(rng.integers(len(poses) - 1))
        st = DwaState(poses[i, 0], poses[i, 1], poses[i, 2], 0.7, 0.1, -0.1)
        chosen = []
        for name, step in steppers.items():
            t0, c0 = time.perf_counter(), time.process_time()
            chosen.append(step(st, path, float(path.s[i]), False))
            times[name][0].append(time.perf_counter() - t0)
            times[name][1].append(time.process_time() - c0)
        agree += chosen[0] == chosen[1]

    def stats(wall: list[float], cpu: list[float]) -> dict[str, float]:
        w, c = np.array(wall) * 1e6, np.array(cpu) * 1e6
        return {"wall_us_median": round(float(np.median(w)), 1),
                "wall_us_p99": round(float(np.percentile(w, 99)), 1),
                "cpu_us_median": round(float(np.median(c)), 1),
                "cpu_us_p99": round(float(np.percentile(c, 99)), 1)}

    out: dict[str, Any] = {"rollouts": dwa.s.n_speed * dwa.s.n_front * dwa.s.n_rear,
                           "horizon_steps": dwa.s.horizon_steps, "steps": steps,
                           "same_command": agree}
    out.update({name: stats(*t) for name, t in times.items()})
    out["after_over_before_cpu_median"] = round(out["after"]["cpu_us_median"]
                                                / out["before"]["cpu_us_median"], 3)
    return out


def whole_route(map_folder: Path) -> dict[str, Any]:
    t0, c0 = time.perf_counter(), time.process_time()
    m = load_map(map_folder)
    plan = plan_route(m, np.random.default_rng(1))
    return {"wall_s_with_map_load": round(time.perf_counter() - t0, 3),
            "cpu_s_with_map_load": round(time.process_time() - c0, 3),
            "planning_s": round(plan.planning_s, 3), "timings_s": plan.timings_s,
            "length_m": round(plan.reference.length_m, 1),
            "duration_s": round(plan.duration_s, 1), "lanes": len(plan.passes),
            "min_clearance_m": round(plan.min_clearance_m, 3)}


def run(quick: bool = False, map_folder: str | None = None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-planning-") as tmp:
        folder = Path(map_folder) if map_folder else build_parcel_f(Path(tmp))
        m = load_map(folder)
        seeds = (1,) if quick else (1, 2, 3)
        return {
            "note": "measured under load on a shared 2-core machine: wall times are noisy, "
                    "CPU times given too",
            "rrt_star": compare(m, seeds, with_ompl=True),
            "route_decomposed_lane_to_lane": route_decomposed(m),
            "dwa_step": dwa_step(m, 300 if quick else 2000),
            "whole_parcel_f_route": whole_route(folder),
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--map", default=None, help="an existing Parcel F map folder")
    parser.add_argument("--dwa-only", action="store_true", help="only the DWA step (needs --map)")
    args = parser.parse_args()
    if args.dwa_only:
        if args.map is None:
            parser.error("--dwa-only needs --map")
        result: dict[str, Any] = {"dwa_step": dwa_step(load_map(Path(args.map)),
                                                       300 if args.quick else 2000)}
    else:
        result = run(args.quick, args.map)
    print(json.dumps(result, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())


