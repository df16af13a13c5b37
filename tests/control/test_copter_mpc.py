"""The quadrotor's linear MPC: its constraints as defined, its design and cache, hover, the
QP's solutions across solvers, the fallbacks when a QP fails, offset-free tracking."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from companion.control import (
    ControlSettingsError,
    CopterConstraintSettings,
    CopterController,
    CopterDesign,
    CopterMpcSettings,
    CopterPlanSource,
    FlatTrajectory,
    QpStatus,
    QuadrotorParams,
    QuadrotorPlant,
    design_copter,
)
from companion.control.copter_loop import fly_copter
from companion.control.qp import OsqpSolver, QpResult, QpSolver, make_solver
from companion.control.quadrotor import PITCH, ROLL, STATE_SIZE, YAW
from companion.guidance import CopterReference

DT = 0.02


def _hover_trajectory(seconds: float = 4.0, yaw_rad: float = 0.7) -> FlatTrajectory:
    count = round(seconds / DT)
    pos = np.tile([5.0, -3.0, -1.5], (count, 1))
    return FlatTrajectory.from_samples(DT, pos, np.full(count, yaw_rad), np.full(count, 1.5))


def test_constraints_are_the_papers_ten_percent() -> None:
    c = CopterConstraintSettings()
    b = c.state_bounds(1.5)
    assert b[0] == b[1] == pytest.approx(0.25)  # 10 % of the 2.5 m row spacing
    assert b[2] == pytest.approx(0.15)  # 10 % of 1.5 m above the terrain
    assert np.allclose(b[3:6], 0.3)  # 10 % of 3 m/s
    assert np.allclose(b[[ROLL, PITCH]], math.radians(9.0))
    assert b[YAW] == pytest.approx(math.radians(18.0))
    assert np.allclose(b[9:], math.radians(18.0))
    assert c.state_bounds(3.0)[2] == pytest.approx(0.3)  # the return at 3 m
    assert c.state_bounds(0.2)[2] == pytest.approx(0.15)  # take-off, landing: the floor
    assert c.state_bounds(np.array([1.5, 3.0])).shape == (2, STATE_SIZE)
    with pytest.raises(ControlSettingsError, match="fraction"):
        CopterConstraintSettings(fraction=0.0)


def test_design_is_stable_and_cached(tmp_path: Path) -> None:
    first = design_copter(cache_dir=tmp_path)
    again = design_copter(cache_dir=tmp_path)
    assert not first.from_cache and again.from_cache
    np.testing.assert_array_equal(first.p, again.p)
    assert max(abs(np.linalg.eigvals(first.a + first.b @ first.k))) < 1.0
    # another setting is another design, not a stale one
    other = design_copter(settings=CopterMpcSettings(horizon=10), cache_dir=tmp_path)
    assert not other.from_cache
    with pytest.raises(ControlSettingsError, match="horizon"):
        CopterMpcSettings(horizon=1)


def test_hover_trim_holds_the_point(copter_design: CopterDesign) -> None:
    """On the nominal plant at hover the MPC asks for the hover wrench (m g, 0, 0, 0) and the
    vehicle stays put."""
    traj = _hover_trajectory()
    ctl = CopterController(copter_design, traj)
    x0 = np.zeros(STATE_SIZE)
    x0[:3], x0[YAW] = traj.position_ned_m[0], 0.7
    command, status = ctl.control(x0, 0.0)
    assert status.qp is QpStatus.SOLVED and status.plan is CopterPlanSource.QP
    np.testing.assert_allclose(command.inputs, QuadrotorParams().hover_input(), atol=1e-6)
    assert (command.roll_rad, command.pitch_rad) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert command.yaw_rad == pytest.approx(0.7)
    track = fly_copter(ctl, QuadrotorPlant(), x0, traj.samples)
    assert np.max(np.abs(track.states - x0)) < 1e-6


def test_offset_free_with_a_heavy_plant_in_steady_wind(copter_design: CopterDesign) -> None:
    """10 % heavy in a steady 3 m/s wind: the disturbance estimate takes the unexplained
    acceleration and the hover settles on the point; without the estimate it does not."""
    traj = _hover_trajectory(12.0)
    x0 = np.zeros(STATE_SIZE)
    x0[:3], x0[YAW] = traj.position_ned_m[0], 0.7
    wind = np.tile([2.0, -2.2, 0.0], (traj.samples, 1))
    errors = {}
    for estimate in (True, False):
        settings = dataclasses.replace(copter_design.settings,
                                       max_disturbance_m_s2=4.0 if estimate else 0.0)
        design = dataclasses.replace(copter_design, settings=settings)
        ctl = CopterController(design, traj)
        plant = QuadrotorPlant(QuadrotorParams().scaled(1.1, 1.1), motor_time_constant_s=0.05)
        track = fly_copter(ctl, plant, x0, traj.samples, wind)
        errors[estimate] = float(np.max(np.linalg.norm(
            track.states[-100:, :3] - traj.position_ned_m[0], axis=1)))
    assert errors[True] < 0.01
    assert errors[False] > 0.05


class _Recording:
    """The controller's solver, its QPs kept."""

    def __init__(self, inner: QpSolver) -> None:
        self.inner, self.name = inner, inner.name
        self.problems: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def setup(self, h: np.ndarray, a: np.ndarray, var_lower: np.ndarray,
              var_upper: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        self.inner.setup(h, a, var_lower, var_upper, lower, upper)

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        self.problems.append((f.copy(), lower.copy(), upper.copy()))
        return self.inner.solve(f, lower, upper)

    def forget(self) -> None:
        self.inner.forget()


def _clarabel(ctl: CopterController, f: np.ndarray, lower: np.ndarray,
              upper: np.ndarray) -> np.ndarray | None:
    """A tight interior-point solve (tolerances 1e-10) of the same QP; None if infeasible."""
    qp = ctl.qp
    a = np.vstack([np.eye(qp.h.shape[0]), qp.a_rows])
    lo = np.concatenate([qp.var_lower, lower])
    up = np.concatenate([qp.var_upper, upper])
    fu, fl = np.isfinite(up), np.isfinite(lo)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(qp.h)), f,
                                 sp.csc_matrix(np.vstack([a[fu], -a[fl]])),
                                 np.concatenate([up[fu], -lo[fl]]),
                                 [clarabel.NonnegativeConeT(int(fu.sum() + fl.sum()))],
                                 settings).solve()
    if str(sol.status) == "PrimalInfeasible":
        return None
    assert str(sol.status) == "Solved"
    return np.asarray(sol.x)


def test_qp_solutions_agree_across_solvers(copter_design: CopterDesign,
                                           vineyard_reference: CopterReference) -> None:
    """The controller's QPs at states scattered up to half the bounds around the vineyard
    reference (most with a constraint active, about half infeasible): DAQP's and OSQP's
    first input agree with a tight Clarabel solve within 1e-3 of the input's range — DAQP to
    rounding, OSQP at eps 1e-7 — and what Clarabel finds infeasible DAQP reports infeasible.
    OSQP may stop at its iteration limit (a status, counted: at most 1 in 10)."""
    traj = vineyard_reference.trajectory
    ctl = CopterController(copter_design, traj)
    qp = ctl.qp
    solvers = {"daqp": make_solver("daqp"), "osqp": make_solver("osqp"),
               "osqp-tight": OsqpSolver(eps_abs=1e-7, eps_rel=1e-7, max_iter=40000)}
    for s in solvers.values():
        s.setup(qp.h, qp.a_rows, qp.var_lower, qp.var_upper, *ctl.qp_terms(
            np.concatenate([traj.position_ned_m[0], np.zeros(9)]), 0.0)[1:])
    width = copter_design.input_upper - copter_design.input_lower
    bounds = copter_design.settings.constraints.state_bounds(1.5)
    rng = np.random.default_rng(11)
    worst = dict.fromkeys(solvers, 0.0)
    unfinished = dict.fromkeys(solvers, 0)
    checked = active = infeasible = 0
    for k in rng.integers(0, traj.samples, 120):
        x = np.zeros(STATE_SIZE)
        x[:3], x[3:6] = traj.position_ned_m[k], traj.velocity_ned_m_s[k]
        x[YAW] = traj.yaw_rad[k]
        x += rng.uniform(-0.5, 0.5, STATE_SIZE) * bounds
        f, lower, upper = ctl.qp_terms(x, k * DT)
        exact = _clarabel(ctl, f, lower, upper)
        results = {name: s.solve(f, lower, upper) for name, s in solvers.items()}
        if exact is None:
            infeasible += 1
            assert results["daqp"].status is QpStatus.INFEASIBLE
            continue
        rows = qp.a_rows @ exact
        if np.any(np.minimum(rows - lower, upper - rows) < 1e-6):
            active += 1
        for name, res in results.items():
            if res.status is QpStatus.ITERATION_LIMIT and name.startswith("osqp"):
                unfinished[name] += 1  # a status the controller falls back on, counted
                continue
            assert res.status is QpStatus.SOLVED and res.y is not None, name
            worst[name] = max(worst[name], float(np.max(np.abs(res.y[:4] - exact[:4]) / width)))
        checked += 1
    assert checked >= 40 and active >= 20 and infeasible >= 10
    assert unfinished["daqp"] == 0
    assert unfinished["osqp"] <= checked // 10 and unfinished["osqp-tight"] <= checked // 10
    assert worst["daqp"] <= 1e-6
    assert worst["osqp-tight"] <= 1e-3
    # OSQP at the interface's default eps (1e-5) misses the 1e-3 criterion on these QPs
    # (measured 1.9e-3 of the range): one reason DAQP is the quadrotor's solver
    assert worst["osqp"] <= 1e-2


class _Failing:
    """A solver that fails every solve while `fail` is set."""

    def __init__(self, inner: QpSolver) -> None:
        self.inner, self.name = inner, inner.name
        self.fail = False

    def setup(self, h: np.ndarray, a: np.ndarray, var_lower: np.ndarray,
              var_upper: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        self.inner.setup(h, a, var_lower, var_upper, lower, upper)

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        if self.fail:
            return QpResult(QpStatus.FAILED, None, 0, 0.0)
        return self.inner.solve(f, lower, upper)

    def forget(self) -> None:
        self.inner.forget()


def test_failed_qp_falls_back_on_the_shifted_plan_then_hover_lqr(
        copter_design: CopterDesign, vineyard_reference: CopterReference) -> None:
    """Every solve failing (the relaxed QP too) on a lane at 3 m/s: the previous plan,
    shifted, is applied step by step (to the value); once it runs out, hover-LQR within the
    motors' limits; each counted. When the solver works again the MPC takes over."""
    traj = vineyard_reference.trajectory
    solver = _Failing(make_solver("daqp"))
    ctl = CopterController(copter_design, traj, solver=solver)
    plant = QuadrotorPlant()
    x0 = np.zeros(STATE_SIZE)
    x0[:3] = traj.position_ned_m[0]
    k0 = 400  # on the first lane
    track = fly_copter(ctl, plant, x0, k0)  # the last plan was made at k0 − 1
    x = plant.step(track.states[-1], track.inputs[-1])
    plan = ctl.plan
    assert plan is not None
    solver.fail = True
    horizon = copter_design.settings.horizon
    for j in range(1, horizon + 3):
        command, status = ctl.control(x, (k0 - 1 + j) * DT)
        assert status.qp is QpStatus.FAILED and status.qp_solves == 2  # relaxed tried too
        assert status.fallbacks == j
        if j < horizon:
            assert status.plan is CopterPlanSource.SHIFTED_PLAN
            np.testing.assert_allclose(command.inputs, plan[j], atol=1e-9)
        else:
            assert status.plan is CopterPlanSource.HOVER_LQR
            motors = copter_design.mixer_inverse @ command.inputs
            assert np.all(motors >= copter_design.motor_lower_n - 1e-9)
            assert np.all(motors <= copter_design.motor_upper_n + 1e-9)
        x = plant.step(x, command.inputs)
    solver.fail = False
    failed = ctl.fallbacks
    resume = k0 + horizon + 2
    plans = []
    for k in range(resume, resume + 100):
        command, status = ctl.control(x, k * DT)
        plans.append(status.plan)
        x = plant.step(x, command.inputs)
    assert plans[-1] is CopterPlanSource.QP
    assert ctl.fallbacks == failed + sum(p is not CopterPlanSource.QP for p in plans)
    assert np.linalg.norm(x[:3] - traj.position_ned_m[resume + 100]) < 0.1


def test_infeasible_start_recovers_through_the_relaxed_qp(
        copter_design: CopterDesign) -> None:
    """A vehicle 1 m off its point (4 times the 10 % bound): the QP with the constraints is
    infeasible, the relaxed one (tilt within 30°) brings it back, then the full QP again."""
    traj = _hover_trajectory(8.0)
    ctl = CopterController(copter_design, traj)
    x0 = np.zeros(STATE_SIZE)
    x0[:3], x0[YAW] = traj.position_ned_m[0] + np.array([0.0, 1.0, 0.0]), 0.7
    track = fly_copter(ctl, QuadrotorPlant(), x0, traj.samples)
    plans = track.plans
    assert plans[0] is CopterPlanSource.RELAXED_QP
    assert plans[-1] is CopterPlanSource.QP
    relaxed = [i for i, p in enumerate(plans) if p is CopterPlanSource.RELAXED_QP]
    assert ctl.fallbacks == len(relaxed) == track.fallbacks
    assert np.max(np.abs(track.states[:, [ROLL, PITCH]])) <= math.radians(30.0) + 1e-3
    np.testing.assert_allclose(track.states[-1, :3], traj.position_ned_m[0], atol=0.01)


def test_bad_inputs_are_settings_errors(copter_design: CopterDesign) -> None:
    ctl = CopterController(copter_design)
    with pytest.raises(ControlSettingsError, match="no trajectory"):
        ctl.control(np.zeros(STATE_SIZE), 0.0)
    coarse = FlatTrajectory.from_samples(0.1, np.zeros((5, 3)), np.zeros(5), np.ones(5))
    with pytest.raises(ControlSettingsError, match="step"):
        ctl.set_trajectory(coarse)
    ctl.set_trajectory(_hover_trajectory())
    with pytest.raises(ControlSettingsError, match="12 finite"):
        ctl.control(np.full(STATE_SIZE, np.nan), 0.0)


def test_trajectory_window_holds_the_end_at_rest_and_start_time_offsets(
        copter_design: CopterDesign) -> None:
    count = 50
    pos = np.column_stack([np.linspace(0.0, 3.0, count), np.zeros(count), np.full(count, -1.0)])
    traj = FlatTrajectory.from_samples(DT, pos, np.linspace(0.0, 0.5, count), np.ones(count))
    w = traj.window(45, 10)
    np.testing.assert_allclose(w.position_ned_m[5:], np.tile(pos[-1], (5, 1)))
    np.testing.assert_allclose(w.velocity_ned_m_s[5:], 0.0)
    np.testing.assert_allclose(w.yaw_rate_rad_s[5:], 0.0)
    assert w.velocity_ned_m_s[0, 0] == pytest.approx(3.0 / (count - 1) / DT)
    ctl = CopterController(copter_design, traj, start_time_s=100.0)
    assert ctl.reference_index(100.0) == 0
    assert ctl.reference_index(100.0 + 7 * DT) == 7
    assert ctl.reference_index(50.0) == 0 and ctl.reference_index(1e6) == count - 1
    _command, status = ctl.control(np.concatenate([pos[3], np.zeros(9)]), 100.0 + 3 * DT)
    assert status.reference_index == 3
