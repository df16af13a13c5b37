"""The quadrotor's hand-over to the MPC in a steady wind, on the companion's own nonlinear
model (lockstep, fast): the failure found on curved rows in a 3 m/s crosswind
(docs/control_copter.md §11) — a vehicle standing at home facing away from its first leg,
10 % heavier and with 10 % less drag than the controller's model.

* Standing 157° off the reference's yaw (the reference's default: the first leg's heading),
  every take-off step is outside the ±18° yaw tube, so the relaxed QP flies the take-off.
  Before the fix the model's heading frame was the reference's yaw: past 90° of yaw error the
  tilt that holds against the wind had the wrong sign in the model, and the vehicle diverged
  within ~2 s. Now the frame is the vehicle's yaw: it climbs, turns and holds its place.
* With the reference started at the vehicle's yaw (`initial_yaw_rad`, what the job does), the
  hand-over is inside every constraint: the full QP from the first step on.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.control import CopterController, CopterPlanSource, QuadrotorParams, QuadrotorPlant
from companion.control.copter_loop import CopterTrack, fly_copter
from companion.control.copter_mpc import design_copter
from companion.guidance import CopterReference, build_copter_reference
from companion.guidance.copter_reference import CopterPhase

FIRST_LEG_RAD = math.radians(-156.6)  # the curved block's first leg, seen from its home
WIND_FROM_RAD = FIRST_LEG_RAD + math.pi / 2  # across the leg
STEPS = 450  # 9 s: on the ground, the take-off, the hover and the turn to the first leg


def _flat(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
    return np.zeros(np.broadcast(np.asarray(north_m), np.asarray(east_m)).shape)


def _reference(initial_yaw_rad: float | None) -> CopterReference:
    leg = 30.0 * np.array([math.cos(FIRST_LEG_RAD), math.sin(FIRST_LEG_RAD)])
    route = np.array([[0.0, 0.0], leg, leg + 2.5 * np.array([-leg[1], leg[0]]) / 30.0])
    return build_copter_reference(route, _flat, initial_yaw_rad=initial_yaw_rad)


def _fly(reference: CopterReference, cache: Path) -> CopterTrack:
    controller = CopterController(design_copter(cache_dir=cache), reference.trajectory)
    nominal = QuadrotorParams()
    cx, cy, cz = nominal.body_drag_n_s2_m2
    heavy = dataclasses.replace(  # mass and inertia × 1.1, every drag × 0.9
        nominal.scaled(1.1, 1.1), rotor_drag_h_s_m=0.9 * nominal.rotor_drag_h_s_m,
        rotor_drag_v_s_m=0.9 * nominal.rotor_drag_v_s_m,
        body_drag_n_s2_m2=(0.9 * cx, 0.9 * cy, 0.9 * cz))
    plant = QuadrotorPlant(heavy, motor_time_constant_s=0.05)
    wind = np.tile(-3.0 * np.array([math.cos(WIND_FROM_RAD), math.sin(WIND_FROM_RAD), 0.0]),
                   (STEPS, 1))  # 3 m/s blowing *from* WIND_FROM_RAD
    x0 = np.zeros(12)  # on the ground at home, at rest, facing north
    x0[:3] = reference.trajectory.position_ned_m[0]
    return fly_copter(controller, plant, x0, STEPS, wind)


def _errors(track: CopterTrack, reference: CopterReference) -> tuple[np.ndarray, np.ndarray]:
    k = np.clip(track.reference_index, 0, reference.trajectory.samples - 1)
    off = track.states[:, :3] - reference.trajectory.position_ned_m[k]
    yaw = (track.states[:, 8] - reference.trajectory.yaw_rad[k] + math.pi) % (2 * math.pi)
    return off, yaw - math.pi


@pytest.mark.parametrize("initial_yaw", [None, 0.0], ids=["facing-away", "from-its-yaw"])
def test_the_take_off_holds_in_a_crosswind_whatever_the_yaw_at_hand_over(
        initial_yaw: float | None, tmp_path: Path) -> None:
    reference = _reference(initial_yaw)
    track = _fly(reference, tmp_path)
    off, yaw_error = _errors(track, reference)
    tilt = np.degrees(np.arccos(np.cos(track.states[:, 6]) * np.cos(track.states[:, 7])))
    # no divergence: within the 10 % tube's 0.25 m of the reference (0.5 m facing away,
    # while the relaxed QP turns it round), tilted at most the relaxed QP's 30°
    assert np.max(np.hypot(off[:, 0], off[:, 1])) <= (0.5 if initial_yaw is None else 0.25)
    assert np.max(np.abs(off[:, 2])) <= 0.15
    assert np.max(tilt) <= 30.0
    # and it ends up facing the first leg, within the ±18° yaw tube, on the full QP
    assert abs(math.degrees(yaw_error[-1])) <= 18.0
    assert track.plans[-1] is CopterPlanSource.QP
    phase = reference.phase[np.clip(track.reference_index, 0, reference.phase.size - 1)]
    assert np.any(phase == int(CopterPhase.TAKEOFF))
    if initial_yaw is None:
        assert abs(math.degrees(yaw_error[0])) > 150.0  # the case: facing away
        assert track.plans[0] is CopterPlanSource.RELAXED_QP
    else:
        # a hand-over from the current state: inside every constraint from the first step
        assert abs(yaw_error[0]) < 1e-9
        assert all(p is CopterPlanSource.QP for p in track.plans)
