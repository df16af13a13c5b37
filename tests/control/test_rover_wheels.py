"""The wheel-speed QP: exact for consistent inputs, no-slip within eps and within the wheel
limits otherwise, every degenerate configuration, warm starts, the fallback — and far less
slip than equal wheel speeds on a turn, as the companion's model and the simulator's own
tyre model measure it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.errors import ControlSettingsError
from companion.control.qp import QpResult, QpStatus
from companion.control.rover_geometry import (
    RoverGeometry,
    axle_angles,
    axle_motion,
    fitted_twist,
    icr_rim_speeds_m_s,
    wheel_slip,
)
from companion.control.rover_wheels import PAIRS, WheelMode, WheelQpSettings, WheelSpeedQp
from sitl.plants.rover4ws import Rover4ws

G = RoverGeometry()
LIM = G.max_steer_rad
EPS = WheelQpSettings().slip_tolerance
angle = st.floats(-LIM, LIM)


def _slip_of(df: float, dr: float, rims: tuple[float, ...]) -> float:
    """The plant's measure: the body moves as the wheels' force balance says (the quasi-static
    fit), each wheel's velocity from that rigid-body motion against its rim speed."""
    twist = fitted_twist(df, dr, rims, G)
    return wheel_slip(*twist, df, dr, rims, G).max_abs_ratio()


@pytest.fixture(params=["daqp", "osqp"])
def qp(request: pytest.FixtureRequest) -> WheelSpeedQp:
    return WheelSpeedQp(G, WheelQpSettings(solver=request.param))


@settings(max_examples=60, deadline=None)
@given(angle, angle, st.floats(-1.0, 1.0))
def test_consistent_inputs_give_the_analytic_icr_speeds(df: float, dr: float,
                                                        v: float) -> None:
    """Speed and yaw rate of one no-slip motion, within the limits: the QP returns exactly
    the ICR speeds Omega r_ij (DAQP to rounding, OSQP to its tolerance)."""
    for solver, tol in (("daqp", 1e-9), ("osqp", 1e-4)):
        qp = WheelSpeedQp(G, WheelQpSettings(solver=solver))
        m = axle_motion(df, dr, G)
        if v == 0.0 or abs(v) * max(m.rim_factors) > G.max_rim_speed_m_s:
            continue  # standstill and saturation: tests of their own
        out = qp.solve(df, dr, v, v * m.curvature_1_m)
        assert out.qp_status is QpStatus.SOLVED and not out.fallback and not out.limited
        assert out.rim_speeds_m_s == pytest.approx(icr_rim_speeds_m_s(v, df, dr, G), abs=tol)


@settings(max_examples=150, deadline=None)
@given(angle, angle, st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
def test_no_slip_within_eps_and_within_the_wheel_limits(df: float, dr: float, v: float,
                                                        yaw_rate: float) -> None:
    """Any demand — inconsistent speed and yaw rate, beyond the wheel limits — gives wheel
    speeds within 8 rad/s whose slip (the plant's measure) is at most eps."""
    qp = WheelSpeedQp(G)
    out = qp.solve(df, dr, v, yaw_rate)
    assert max(abs(w) for w in out.wheel_speeds_rad_s) <= G.max_wheel_speed_rad_s + 1e-9
    assert out.spread <= EPS * (1 + 1e-6)
    if abs(out.speed_m_s) > 1e-3:
        assert _slip_of(df, dr, out.rim_speeds_m_s) <= EPS * (1 + 1e-3)


def test_beyond_the_limits_the_rover_slows_instead_of_slipping(qp: WheelSpeedQp) -> None:
    df, dr = axle_angles(0.0, 0.5, G)  # a 2 m radius turn, 1.6 m/s asked: the outer wheels
    out = qp.solve(df, dr, 1.6, 0.8)  # would need 1.6 * 1.25 m/s
    assert out.limited and out.speed_m_s < 1.35
    assert max(abs(w) for w in out.wheel_speeds_rad_s) == pytest.approx(8.0, abs=1e-6)
    assert out.spread <= EPS * (1 + 1e-6)


def test_speed_when_parallel_yaw_rate_about_the_icr_otherwise() -> None:
    """Eq. 31-32's intent: parallel axles track the speed whatever yaw rate is asked; on a
    turn, the yaw rate weighs in (z* between V_des and Omega_des / kappa)."""
    qp = WheelSpeedQp(G)
    straight = qp.solve(0.0, 0.0, 1.0, 0.5)
    assert straight.mode is WheelMode.PARALLEL
    assert straight.rim_speeds_m_s == pytest.approx((1.0,) * 4, abs=1e-12)
    df, dr = axle_angles(0.0, 0.4, G)
    turn = qp.solve(df, dr, 1.0, 0.5)  # Omega_des / kappa = 1.25 m/s
    assert turn.mode is WheelMode.ICR and not turn.limited
    assert 1.0 < turn.speed_m_s < 1.25
    long_weight = WheelSpeedQp(G, WheelQpSettings(yaw_rate_weight_m=20.0))
    assert long_weight.solve(df, dr, 1.0, 0.5).speed_m_s == pytest.approx(1.25, rel=1e-2)


def test_standstill(qp: WheelSpeedQp) -> None:
    out = qp.solve(0.3, -0.3, 0.0, 0.0)
    assert out.mode is WheelMode.STANDSTILL and out.qp_status is None
    assert out.wheel_speeds_rad_s == (0.0, 0.0, 0.0, 0.0)


def test_crab(qp: WheelSpeedQp) -> None:
    """Both axles at 15 deg: every wheel at the same speed, the body translating at 15 deg
    (no yaw), no slip."""
    d = math.radians(15.0)
    out = qp.solve(d, d, 0.9, 0.0)
    assert out.mode is WheelMode.PARALLEL
    assert out.rim_speeds_m_s == pytest.approx((0.9,) * 4, abs=1e-6)
    vx, vy, r = fitted_twist(d, d, out.rim_speeds_m_s, G)
    assert math.atan2(vy, vx) == pytest.approx(d) and r == pytest.approx(0.0, abs=1e-9)


def test_nearly_parallel_is_continuous_with_parallel() -> None:
    """No switch between Eq. 31 and Eq. 32: 1e-9 rad off parallel, the same speeds."""
    qp = WheelSpeedQp(G)
    a = qp.solve(0.2, 0.2, 1.1, 0.3).rim_speeds_m_s
    b = qp.solve(0.2, 0.2 - 1e-9, 1.1, 0.3).rim_speeds_m_s
    assert a == pytest.approx(b, abs=1e-8)


def test_icr_between_the_wheels(qp: WheelSpeedQp) -> None:
    """Measured angles far outside the range (another rover, a faulty sensor): the inner
    wheels run backwards and nothing slips."""
    out = qp.solve(1.2, -1.2, 0.2, 0.0)
    assert out.mode is WheelMode.ICR_INSIDE_TRACK
    fl, fr, rl, rr = out.rim_speeds_m_s
    assert fl < 0.0 and rl < 0.0 and fr > 0.0 and rr > 0.0
    assert _slip_of(1.2, -1.2, out.rim_speeds_m_s) < 1e-3


def test_a_wheel_at_the_icr(qp: WheelSpeedQp) -> None:
    dr = math.atan(-G.wheelbase_m / (0.5 * G.track_m))
    out = qp.solve(0.0, dr, 0.2, 0.0)
    assert out.mode is WheelMode.ICR_INSIDE_TRACK
    assert out.rim_speeds_m_s[0] == 0.0
    exact = icr_rim_speeds_m_s(out.target_speed_m_s, 0.0, dr, G)
    assert out.rim_speeds_m_s == pytest.approx(exact, abs=1e-4)


def test_warm_start_saves_iterations() -> None:
    """A slowly turning, saturating sequence: the warm-started DAQP needs fewer iterations
    than the same solver started cold every step, with the same answers."""
    warm = WheelSpeedQp(G, WheelQpSettings(warm_start=True))
    cold = WheelSpeedQp(G, WheelQpSettings(warm_start=False))
    iters = {"warm": 0, "cold": 0}
    for k in range(200):
        df, dr = axle_angles(0.0, 0.45 + 0.05 * math.sin(0.05 * k), G)
        a, b = warm.solve(df, dr, 1.6, 0.7), cold.solve(df, dr, 1.6, 0.7)
        assert a.rim_speeds_m_s == pytest.approx(b.rim_speeds_m_s, abs=1e-9)
        iters["warm"] += a.iterations
        iters["cold"] += b.iterations
    assert iters["warm"] < 0.5 * iters["cold"]


class _FailingSolver:
    name = "failing"

    def setup(self, h: np.ndarray, a: np.ndarray, var_lower: np.ndarray,
              var_upper: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        pass

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        return QpResult(QpStatus.FAILED, None, 0, 0.0)

    def forget(self) -> None:
        pass


def test_a_failed_solve_falls_back_on_exact_no_slip_speeds() -> None:
    qp = WheelSpeedQp(G, solver=_FailingSolver())
    df, dr = axle_angles(0.0, 0.5, G)
    out = qp.solve(df, dr, 1.6, 0.8)
    assert out.fallback and out.qp_status is QpStatus.FAILED
    assert max(abs(w) for w in out.wheel_speeds_rad_s) == pytest.approx(8.0)
    assert _slip_of(df, dr, out.rim_speeds_m_s) < 1e-9


def test_settings_are_checked() -> None:
    with pytest.raises(ControlSettingsError, match=r"\[1e-3, 1e-2\]"):
        WheelQpSettings(slip_tolerance=0.05)
    with pytest.raises(ControlSettingsError, match="solver"):
        WheelQpSettings(solver="quadprog")
    with pytest.raises(ControlSettingsError, match="speed_floor_m_s"):
        WheelQpSettings(speed_floor_m_s=0.0)


def test_pairs_cover_every_pair_of_wheels() -> None:
    assert sorted(tuple(sorted(p)) for p in PAIRS) == [(i, j) for i in range(4)
                                                       for j in range(i + 1, 4)]


@pytest.mark.parametrize("radius_m", [1.8, 2.5, 5.0])
def test_far_less_slip_than_equal_wheel_speeds_on_a_turn(radius_m: float) -> None:
    """The issue's comparison: on a counter-phase turn at 1 m/s, equal wheel speeds make the
    wheels slip by a fraction of the track / radius (the inner wheels too fast, the outer
    ones too slow); the QP's speeds not at all."""
    df, dr = axle_angles(0.0, 1.0 / radius_m, G)
    out = WheelSpeedQp(G).solve(df, dr, 1.0, 1.0 / radius_m)
    equal = (1.0, 1.0, 1.0, 1.0)
    qp_slip, equal_slip = _slip_of(df, dr, out.rim_speeds_m_s), _slip_of(df, dr, equal)
    assert qp_slip < 1e-9 < EPS
    assert equal_slip > 0.25 * G.track_m / radius_m
    assert equal_slip > 10 * EPS


def test_far_less_slip_than_equal_wheel_speeds_in_the_simulators_tyre_model() -> None:
    """The same comparison with the simulator's plant (tyre slip, mass, inertia): steering
    held on a 2 m turn at 0.8 m/s (the turn speed), 4 s to a steady state, the plant's own
    slip figure. What remains with the QP's speeds is the cornering force's slip (~v^2:
    0.28 % here, 0.45 % at 1 m/s), not the kinematics'."""
    df, dr = axle_angles(0.0, 0.5, G)
    out = WheelSpeedQp(G).solve(df, dr, 0.8, 0.4)
    plant = Rover4ws()

    def steady_slip(omegas: tuple[float, ...]) -> float:
        x = plant.initial_state()
        x[6], x[7] = -df, -dr  # the simulator counts steering + right
        u = [-df, -dr, *omegas]
        for k in range(400):
            x = plant.step(k * plant.dt_s, x, u)
        return plant.slip(x).max_abs_ratio()

    qp_slip = steady_slip(out.wheel_speeds_rad_s)
    equal_slip = steady_slip((0.8 / G.wheel_radius_m,) * 4)
    assert qp_slip < EPS
    assert equal_slip > 20 * qp_slip and equal_slip > 0.05
