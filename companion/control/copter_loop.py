"""Closed loops of the quadrotor's MPC on the companion's own nonlinear model, in lockstep:
the controller's tests and benchmarks before any SITL. The plant may differ from the model
(mass, inertia, motor lag), the wind is a seeded series; every step is recorded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.control.copter_mpc import CopterController, CopterPlanSource
from companion.control.errors import ControlSettingsError
from companion.control.quadrotor import INPUT_SIZE, STATE_SIZE, QuadrotorPlant


@dataclass(frozen=True, eq=False)
class CopterTrack:
    """What a closed loop did, step by step (k = 0..steps−1)."""

    times_s: np.ndarray
    states: np.ndarray  # (steps, 12) the plant's state at the step's start
    inputs: np.ndarray  # (steps, 4) the commanded wrench (F, τ_φ, τ_θ, τ_ψ)
    motor_thrusts_n: np.ndarray  # (steps, 4) what the plant's motors gave over the step
    plans: tuple[CopterPlanSource, ...]
    reference_index: np.ndarray  # (steps,) the trajectory sample tracked
    disturbance_ned_m_s2: np.ndarray  # (steps, 3) the controller's estimate
    solve_times_s: np.ndarray
    iterations: np.ndarray
    wind_ned_m_s: np.ndarray

    @property
    def fallbacks(self) -> int:
        return sum(p is not CopterPlanSource.QP for p in self.plans)


def fly_copter(controller: CopterController, plant: QuadrotorPlant, x0: np.ndarray,
               steps: int, wind_ned_m_s: np.ndarray | None = None,
               start_time_s: float = 0.0) -> CopterTrack:
    """Lockstep: at each step the controller sees the plant's state (perfect navigation), its
    wrench acts for one period with the step's wind."""
    dt = controller.design.settings.dt_s
    if x0.shape != (STATE_SIZE,):
        raise ControlSettingsError("fly_copter: x0 must be the 12-state")
    wind = np.zeros((steps, 3)) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, float)
    if wind.shape != (steps, 3):
        raise ControlSettingsError("fly_copter: wind must be (steps, 3)")
    states, inputs = np.zeros((steps, STATE_SIZE)), np.zeros((steps, INPUT_SIZE))
    motors, dist = np.zeros((steps, 4)), np.zeros((steps, 3))
    plans: list[CopterPlanSource] = []
    ref_k, iters = np.zeros(steps, dtype=int), np.zeros(steps, dtype=int)
    times = np.zeros(steps)
    x = x0.copy()
    t = start_time_s + dt * np.arange(steps)
    for k in range(steps):
        command, status = controller.control(x, float(t[k]))
        u = command.inputs
        states[k], inputs[k] = x, u
        plans.append(status.plan)
        ref_k[k], iters[k] = status.reference_index, status.iterations
        times[k] = status.solve_time_s
        dist[k] = status.disturbance_ned_m_s2
        x = plant.step(x, u, wind[k], dt)
        motors[k] = plant.motor_thrusts_n
    return CopterTrack(t, states, inputs, motors, tuple(plans), ref_k, dist, times, iters, wind)
