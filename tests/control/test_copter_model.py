"""The companion's own Q4T model: hover trim, exact Jacobians, the mixer's signs against the
actuator contract, the plant's saturation and motor lag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control import ControlSettingsError, QuadrotorParams, QuadrotorPlant
from companion.control.copter_mpc import hover_model, input_box
from companion.control.quadrotor import (
    INPUT_SIZE,
    PITCH,
    ROLL,
    STATE_SIZE,
    VD,
    VN,
    YAW,
    dynamics_function,
    jacobian_function,
)
from mission_io import quadrotor as contract


def _f(params: QuadrotorParams, x: np.ndarray, u: np.ndarray,
       wind: np.ndarray | None = None) -> np.ndarray:
    w = np.zeros(3) if wind is None else wind
    return np.asarray(dynamics_function()(x, u, w, params.vector())).ravel()


def test_hover_is_a_trim_within_the_motors() -> None:
    p = QuadrotorParams()
    u = p.hover_input()
    assert u[0] == pytest.approx(2.0 * 9.80665)
    np.testing.assert_allclose(_f(p, np.zeros(STATE_SIZE), u), 0.0, atol=1e-12)
    # at any yaw and position too: hover is invariant to both
    x = np.zeros(STATE_SIZE)
    x[:3], x[YAW] = (3.0, -7.0, -1.5), 2.3
    np.testing.assert_allclose(_f(p, x, u), 0.0, atol=1e-12)
    motors = p.motor_thrusts(u)
    np.testing.assert_allclose(motors, u[0] / 4)
    assert np.all(motors > p.min_thrust_per_motor_n)
    assert np.all(motors < p.max_thrust_per_motor_n)
    # the paper's Q4T: four ≈ 2.5 kgf motors lift ≈ 2 kg with a thrust-to-weight of 5
    assert 4 * p.max_thrust_per_motor_n / p.hover_thrust_n == pytest.approx(5.0)


def test_jacobians_match_finite_differences() -> None:
    p = QuadrotorParams()
    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 0.3, STATE_SIZE)
    u = p.hover_input() + rng.normal(0.0, 0.5, INPUT_SIZE)
    wind = np.array([1.0, -2.0, 0.3])
    a, b, e = (np.asarray(m) for m in jacobian_function()(x, u, wind, p.vector()))
    h = 1e-6
    for i in range(STATE_SIZE):
        dx = np.zeros(STATE_SIZE)
        dx[i] = h
        np.testing.assert_allclose((_f(p, x + dx, u, wind) - _f(p, x - dx, u, wind)) / (2 * h),
                                   a[:, i], atol=1e-6)
    for j in range(INPUT_SIZE):
        du = np.zeros(INPUT_SIZE)
        du[j] = h
        np.testing.assert_allclose((_f(p, x, u + du, wind) - _f(p, x, u - du, wind)) / (2 * h),
                                   b[:, j], atol=1e-6)
    dw = np.array([h, 0.0, 0.0])
    np.testing.assert_allclose((_f(p, x, u, wind + dw) - _f(p, x, u, wind - dw)) / (2 * h),
                               e[:, 0], atol=1e-6)


def test_hover_linearisation_is_the_textbook_one() -> None:
    """At hover: v̇_n = −g θ, v̇_e = g φ, v̇_d = −δF/m − c_z v_d, ṗ = τ_φ/J_x; the rotor drag
    damps the velocity by k·g, the frame's by its smoothing speed ε·c/m (ε = 0.1 m/s)."""
    p = QuadrotorParams()
    _a, _b, _e, a_c, b_c = hover_model(p, 0.02)
    g = 9.80665
    assert a_c[VN, PITCH] == pytest.approx(-g)
    assert a_c[VN + 1, ROLL] == pytest.approx(g)
    cx, _cy, cz = p.body_drag_n_s2_m2
    assert a_c[VN, VN] == pytest.approx(-p.rotor_drag_h_s_m * g - 0.1 * cx / p.mass_kg)
    assert a_c[VD, VD] == pytest.approx(-p.rotor_drag_v_s_m * g - 0.1 * cz / p.mass_kg)
    assert b_c[VD, 0] == pytest.approx(-1.0 / p.mass_kg)
    assert b_c[9, 1] == pytest.approx(1.0 / p.jx_kg_m2)
    assert b_c[11, 3] == pytest.approx(1.0 / p.jz_kg_m2)


def test_mixer_signs_follow_the_actuator_contract() -> None:
    """+ roll torque rolls right (the left motors push harder), + pitch torque raises the nose
    (the front motors), + yaw torque turns clockwise (the counter-clockwise rotors 1 and 2,
    PX4's quad X) — the contract's senses; and the contract's full scales are within what
    the own motors give (so a normalised command is never clipped by the model's limits)."""
    p = QuadrotorParams()
    mix = p.mixer()
    front_right, rear_left, front_left, rear_right = np.eye(4)
    assert (mix @ (rear_left + front_left))[1] > 0  # left side: roll right
    assert (mix @ (front_right + rear_right))[1] < 0  # right side: roll left
    assert (mix @ (front_right + front_left))[2] > 0  # front: nose up
    assert (mix @ (front_right + rear_left))[3] > 0  # rotors 1, 2: clockwise yaw
    np.testing.assert_allclose(p.motor_thrusts(mix @ np.array([1.0, 2.0, 3.0, 4.0])),
                               [1.0, 2.0, 3.0, 4.0])
    lower, upper = input_box(p)
    assert upper[0] == pytest.approx(contract.THRUST_FULL_SCALE_N)
    assert upper[1] == pytest.approx(contract.ROLL_PITCH_TORQUE_FULL_SCALE_NM)
    assert upper[3] <= contract.YAW_TORQUE_FULL_SCALE_NM + 1e-12
    assert lower[0] == pytest.approx(4 * p.min_thrust_per_motor_n)
    # the full-scale roll torque fits the motors at half the collective, not at hover: hence
    # the MPC bounds each motor's thrust, not only the box of (F, τ)
    half = p.motor_thrusts(np.array([upper[0] / 2, upper[1], 0.0, 0.0]))
    assert np.all(half >= p.min_thrust_per_motor_n)
    assert np.all(half <= p.max_thrust_per_motor_n)
    at_hover = p.motor_thrusts(np.array([p.hover_thrust_n, upper[1], 0.0, 0.0]))
    assert np.any(at_hover < p.min_thrust_per_motor_n)


def test_plant_saturates_motors_and_lags() -> None:
    p = QuadrotorParams()
    plant = QuadrotorPlant(p, motor_time_constant_s=0.05)
    x = np.zeros(STATE_SIZE)
    full = np.array([500.0, 0.0, 0.0, 0.0])  # beyond what four motors give
    np.testing.assert_allclose(plant.motor_commands(full), p.max_thrust_per_motor_n)
    before = plant.motor_thrusts_n.copy()
    plant.step(x, full, None, 0.02)
    # first order: after one 20 ms step, 1 − e^(−0.4) of the way
    expected = before + (p.max_thrust_per_motor_n - before) * (1 - math.exp(-0.02 / 0.05))
    np.testing.assert_allclose(plant.motor_thrusts_n, expected, rtol=1e-4)
    instant = QuadrotorPlant(p)
    x1 = instant.step(x, full, None, 0.02)
    assert x1[VD] < plant.step(x, full, None, 0.02)[VD] < 0.0  # the lagged one climbs later


def test_heavier_plant_sinks_at_the_model_hover_thrust() -> None:
    """10 % heavier at the nominal hover thrust: it sinks with a = g (1 − 1/1.1), damped by
    the rotors' induced drag c = k_v F/m: v(t) = a/c (1 − e^(−c t))."""
    heavy_params = QuadrotorParams().scaled(1.1, 1.1)
    heavy = QuadrotorPlant(heavy_params)
    thrust = QuadrotorParams().hover_thrust_n
    x = heavy.step(np.zeros(STATE_SIZE), QuadrotorParams().hover_input(), None, 0.5)
    a = 9.80665 * (1 - 1 / 1.1)
    c = heavy_params.rotor_drag_v_s_m * thrust / heavy_params.mass_kg
    assert x[VD] == pytest.approx(a / c * (1 - math.exp(-c * 0.5)), rel=0.02)


@pytest.mark.parametrize("change", [{"mass_kg": 0.0}, {"mass_kg": 100.0},
                                    {"min_thrust_per_motor_n": 30.0},
                                    {"rotor_drag_h_s_m": float("nan")},
                                    {"body_drag_n_s2_m2": (0.1, 0.1)}])
def test_bad_parameters_are_settings_errors(change: dict[str, object]) -> None:
    import dataclasses

    with pytest.raises(ControlSettingsError, match="QuadrotorParams"):
        dataclasses.replace(QuadrotorParams(), **change)  # type: ignore[arg-type]
