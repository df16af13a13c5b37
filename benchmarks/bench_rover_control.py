"""The 4WS rover's controller: the wheel-speed QP step (DAQP next to OSQP, warm next to cold),
the steering-law step and the whole controller step, median and p99.

    python -m benchmarks.bench_rover_control [--quick]

Inputs are replayed from recorded closed loops on the companion's kinematic model (a lane, a
2 m headland U-turn, the lane back; steering lag, wheel-speed noise, 2 % radius errors; at the
planner's speeds, and at 1.6 m/s throughout, where the wheel limits bind), so
every variant solves the QPs of a real drive, interleaved step by step so that a change of the
machine's load falls on all of them alike. CPU time (thread_time) next to wall time
(perf_counter): on a shared machine wall time includes waiting for a core. "solver" is the
QP interface's `solve` alone (the Python call included); "step" is `WheelSpeedQp.solve` (the
kinematics of the measured angles, the bounds, the solve, the result). Accuracy: the largest
difference of each variant's rim speeds from DAQP's (warm). Target (issue 9 §5): wheel QP
<= 100 us.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np

from benchmarks.qp_timing import TimedSolver, stats_us
from companion.control.qp import make_solver
from companion.control.rover import RoverController, RoverState
from companion.control.rover_closed_loop import drive, headland_u_turn, reference_from_sections
from companion.control.rover_geometry import RoverGeometry
from companion.control.rover_plant import KinematicRover, KinematicRoverParams, KinematicRoverState
from companion.control.rover_reference import RoverReference
from companion.control.rover_steering import SteeringAllocator, SteeringGains, steering_law
from companion.control.rover_wheels import WheelQpSettings, WheelSpeedQp

PERIOD = 0.02


def _reference(seconds: float, lane_speed_m_s: float, turn_speed_m_s: float) -> RoverReference:
    return reference_from_sections(headland_u_turn(2.0, 0.25 * seconds * lane_speed_m_s,
                                                   lane_speed_m_s, turn_speed_m_s))


def _recorded(ref: RoverReference, seconds: float
              ) -> tuple[list[RoverState], list[tuple[float, float, float, float]],
                         list[tuple[float, float, float, float, int]], float]:
    """States, wheel-QP inputs (measured dF, dR, speed, yaw rate), steering-law inputs
    (d_e, theta_e, ff sideslip, ff curvature, direction) of a recorded drive; and the CPU
    seconds the closed loop took."""
    plant = KinematicRover(KinematicRoverParams(wheel_radius_scale=(1.02, 0.98, 1.02, 0.98),
                                                wheel_speed_noise_rad_s=0.1),
                           np.random.default_rng(1))
    c0 = time.process_time()
    track = drive(RoverController(ref), plant, KinematicRoverState(y_m=0.05), seconds, PERIOD,
                  stop_when_done=False)
    cpu = time.process_time() - c0
    states = [RoverState(float(t), float(x), float(y), float(th), float(v), 0.0,
                         float(d[0]), float(d[1]))
              for t, x, y, th, v, d in zip(track.t_s, track.x_m, track.y_m, track.theta_rad,
                                           track.speed_m_s, track.delta_rad, strict=True)]
    wheel_inputs = [(float(d[0]), float(d[1]), s.speed_cmd_m_s, s.yaw_rate_cmd_rad_s)
                    for d, s in zip(track.delta_rad, track.statuses, strict=True)]
    law_inputs = [(s.projection.lateral_error_m, s.projection.heading_error_rad, 0.0,
                   s.curvature_cmd_1_m, s.projection.direction) for s in track.statuses]
    return states, wheel_inputs, law_inputs, cpu


def _wheel_qp(inputs: list[tuple[float, float, float, float]]) -> dict[str, Any]:
    specs = {"daqp_warm": ("daqp", True), "daqp_cold": ("daqp", False),
             "osqp_warm": ("osqp", True), "osqp_cold": ("osqp", False)}
    g = RoverGeometry()
    built: dict[str, tuple[WheelSpeedQp, TimedSolver]] = {}
    for name, (solver, warm) in specs.items():
        timed = TimedSolver(make_solver(solver, warm_start=warm))
        built[name] = (WheelSpeedQp(g, WheelQpSettings(solver=solver, warm_start=warm),
                                    solver=timed), timed)
    wall: dict[str, list[int]] = {n: [] for n in specs}
    cpu: dict[str, list[int]] = {n: [] for n in specs}
    iters: dict[str, list[int]] = {n: [] for n in specs}
    worst = dict.fromkeys(specs, 0.0)
    fallbacks = dict.fromkeys(specs, 0)
    for df, dr, v, r in inputs:
        rims: dict[str, tuple[float, ...]] = {}
        for name, (qp, _timed) in built.items():
            c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
            out = qp.solve(df, dr, v, r)
            wall[name].append(time.perf_counter_ns() - w0)
            cpu[name].append(time.thread_time_ns() - c0)
            iters[name].append(out.iterations)
            fallbacks[name] += out.fallback
            rims[name] = out.rim_speeds_m_s
        for name in specs:
            diff = max(abs(a - b) for a, b in zip(rims[name], rims["daqp_warm"], strict=True))
            worst[name] = max(worst[name], diff)
    return {name: {"step_cpu_us": stats_us(cpu[name]), "step_wall_us": stats_us(wall[name]),
                   "solver_cpu_us": stats_us(built[name][1].cpu),
                   "solver_wall_us": stats_us(built[name][1].wall),
                   "iterations_median": float(np.median(iters[name])),
                   "iterations_max": int(max(iters[name])), "fallbacks": fallbacks[name],
                   "max_rim_speed_diff_from_daqp_m_s": worst[name]} for name in specs}


def _steering(inputs: list[tuple[float, float, float, float, int]]) -> dict[str, Any]:
    gains = SteeringGains()
    alloc = SteeringAllocator(RoverGeometry())
    wall: list[int] = []
    cpu: list[int] = []
    for d_e, th_e, gff, kff, direction in inputs:
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        gamma, kappa = steering_law(d_e, th_e, gff, kff, direction, gains)
        alloc.step(gff, gamma, kappa, PERIOD)
        wall.append(time.perf_counter_ns() - w0)
        cpu.append(time.thread_time_ns() - c0)
    return {"step_cpu_us": stats_us(cpu), "step_wall_us": stats_us(wall)}


def _controller(ref: RoverReference, states: list[RoverState]) -> dict[str, Any]:
    ctl = RoverController(ref)
    wall: list[int] = []
    cpu: list[int] = []
    for s in states:
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        ctl.step(s)
        wall.append(time.perf_counter_ns() - w0)
        cpu.append(time.thread_time_ns() - c0)
    return {"step_cpu_us": stats_us(cpu), "step_wall_us": stats_us(wall)}


def run(seconds: float = 60.0) -> dict[str, Any]:
    """Two drives: at the planner's speeds (1.2 m/s lanes, 0.8 m/s turn: no wheel at its
    limit) and asking 1.6 m/s everywhere (the QP holds the outer wheels at 8 rad/s)."""
    out: dict[str, Any] = {"load_average": os.getloadavg(), "target_wheel_qp_us": 100.0}
    for name, speeds in (("planner_speeds", (1.2, 0.8)), ("at_wheel_limits", (1.6, 1.6))):
        ref = _reference(seconds, *speeds)
        states, wheel_inputs, law_inputs, loop_cpu = _recorded(ref, seconds)
        out[name] = {
            "steps": len(states),
            "wheel_qp": _wheel_qp(wheel_inputs),
            "steering_law_step": _steering(law_inputs),
            "controller_step": _controller(ref, states),
            "closed_loop": {"simulated_s": len(states) * PERIOD, "cpu_s": loop_cpu,
                            "real_time_factor_cpu": len(states) * PERIOD / loop_cpu},
        }
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(20.0 if args.quick else 60.0), indent=2))
