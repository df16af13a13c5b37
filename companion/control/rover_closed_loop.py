"""Closed loops of the rover controller on the companion's kinematic model (`rover_plant`), in
lockstep, and the test references they drive: lanes, headland U-turns, multi-point turns.

`drive` steps the controller at its period on the plant's true state (the controller sees
the pose, speed, yaw rate and the axle angles as they are; the disturbances are in the plant)
and records every control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from companion.control.errors import ControlSettingsError
from companion.control.rover import RoverState, RoverStatus
from companion.control.rover_command import RoverCommand
from companion.control.rover_plant import KinematicRover, KinematicRoverState
from companion.control.rover_reference import RoverReference

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Section:
    """A piece of a test path: `length_m` of arc length at constant curvature (yaw rate per
    signed speed) and sideslip, driven in `direction` (+1 / -1) at up to `speed_m_s`."""

    length_m: float
    curvature_1_m: float = 0.0
    speed_m_s: float = 1.2
    direction: int = 1
    sideslip_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (self.length_m > 0.0 and self.speed_m_s > 0.0 and self.direction in (1, -1)):
            raise ControlSettingsError(f"bad Section {self!r}")


def reference_from_sections(sections: list[Section], start: tuple[float, float, float] = (
        0.0, 0.0, 0.0), accel_m_s2: float = 0.5, spacing_m: float = 0.05) -> RoverReference:
    """A time-stamped reference along the sections from `start` (x, y, theta): samples every
    `spacing_m`, speeds ramped at `accel_m_s2` from and to rest at the start, the end and
    every change of direction, and down to each section's speed limit before it."""
    x, y, th = start
    xs, ys, ths, ks, gs, vmax, dirs = [x], [y], [th], [sections[0].curvature_1_m], [
        sections[0].sideslip_rad], [0.0], [sections[0].direction]
    stops = {0}
    prev_dir = sections[0].direction
    for sec in sections:
        if sec.direction != prev_dir:
            stops.add(len(xs) - 1)
        prev_dir = sec.direction
        n = max(1, math.ceil(sec.length_m / spacing_m))
        ds = sec.length_m / n
        ks[-1], gs[-1] = sec.curvature_1_m, sec.sideslip_rad  # the junction takes the new one
        for _ in range(n):
            # the CoG moves ds along theta + sideslip (+ pi reversing) and turns by kappa ds
            # (kappa = yaw rate / signed speed, so reversing turns the other way per metre)
            dth = sec.curvature_1_m * ds * sec.direction
            mid = th + 0.5 * dth + sec.sideslip_rad
            chord = ds if abs(dth) < 1e-9 else 2.0 * math.sin(0.5 * dth) / dth * ds
            x += sec.direction * chord * math.cos(mid)
            y += sec.direction * chord * math.sin(mid)
            th += dth
            xs.append(x)
            ys.append(y)
            ths.append(th)
            ks.append(sec.curvature_1_m)
            gs.append(sec.sideslip_rad)
            vmax.append(sec.speed_m_s)
            dirs.append(sec.direction)
    stops.add(len(xs) - 1)
    v = np.array(vmax)
    for k in stops:
        v[k] = 0.0
    seg = np.hypot(np.diff(xs), np.diff(ys))
    for k in range(1, v.size):  # accelerate
        v[k] = min(v[k], math.sqrt(v[k - 1] ** 2 + 2.0 * accel_m_s2 * seg[k - 1]))
    for k in range(v.size - 2, -1, -1):  # and brake in time
        v[k] = min(v[k], math.sqrt(v[k + 1] ** 2 + 2.0 * accel_m_s2 * seg[k]))
    mean = np.maximum(0.5 * (v[1:] + v[:-1]), 1e-3)
    t = np.concatenate([[0.0], np.cumsum(seg / mean)])
    return RoverReference.from_arrays(t, xs, ys, ths, v * np.array(dirs), ks, gs)


def lane(length_m: float = 30.0, speed_m_s: float = 1.2) -> list[Section]:
    return [Section(length_m, 0.0, speed_m_s)]


def headland_u_turn(radius_m: float, lane_m: float = 10.0, lane_speed_m_s: float = 1.2,
                    turn_speed_m_s: float = 0.8) -> list[Section]:
    """Out of one lane, a half circle of `radius_m` to the left, into the lane 2R across."""
    return [Section(lane_m, 0.0, lane_speed_m_s),
            Section(math.pi * radius_m, 1.0 / radius_m, turn_speed_m_s),
            Section(lane_m, 0.0, lane_speed_m_s)]


@dataclass(frozen=True, eq=False)
class RoverTrack:
    """Every control step of a closed loop (k = 0..n-1): the plant's state when the
    controller saw it, the command, the status, and the plant's worst slip over the step."""

    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    theta_rad: FloatArray
    speed_m_s: FloatArray
    delta_rad: FloatArray  # (n, 2) measured front, rear
    delta_cmd_rad: FloatArray  # (n, 2) commanded
    wheel_cmd_rad_s: FloatArray  # (n, 4)
    max_slip_ratio: FloatArray  # (n,) over the wheels and the plant steps of the period
    statuses: tuple[RoverStatus, ...]

    @property
    def lateral_error_m(self) -> FloatArray:
        return np.array([s.lateral_error_m for s in self.statuses])

    @property
    def done(self) -> bool:
        return bool(self.statuses) and self.statuses[-1].done


class StepController(Protocol):
    """What `drive` needs: `RoverController`, or a variant of it (a baseline)."""

    def step(self, state: RoverState) -> tuple[RoverCommand, RoverStatus]: ...


def drive(controller: StepController, plant: KinematicRover, start: KinematicRoverState,
          duration_s: float, period_s: float = 0.02, stop_when_done: bool = True) -> RoverTrack:
    """Lockstep: the controller at `period_s`, the plant at its own step, the command held
    in between. Ends after `duration_s`, or once the controller is done and the rover still."""
    substeps = round(period_s / plant.params.dt_s)
    if substeps < 1 or abs(substeps * plant.params.dt_s - period_s) > 1e-9:
        raise ControlSettingsError("drive: period_s must be a multiple of the plant's dt_s")
    state = start
    rows: list[tuple[float, ...]] = []
    statuses: list[RoverStatus] = []
    t = 0.0
    steps = round(duration_s / period_s)
    for k in range(steps):
        t = k * period_s
        seen = RoverState(t, state.x_m, state.y_m, state.theta_rad, state.speed_m_s,
                          state.yaw_rate_rad_s, state.delta_front_rad, state.delta_rear_rad)
        command, status = controller.step(seen)
        worst = 0.0
        for _ in range(substeps):
            state, slip = plant.step(state, command)
            worst = max(worst, slip.max_abs_ratio())
        rows.append((t, seen.x_m, seen.y_m, seen.theta_rad, seen.speed_m_s,
                     seen.delta_front_rad or 0.0, seen.delta_rear_rad or 0.0,
                     command.delta_front_rad, command.delta_rear_rad,
                     *command.wheel_speeds_rad_s, worst))
        statuses.append(status)
        if stop_when_done and status.done and abs(state.speed_m_s) < 1e-3:
            break
    a = np.array(rows)
    return RoverTrack(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5:7], a[:, 7:9],
                      a[:, 9:13], a[:, 13], tuple(statuses))
