"""The quadrotor's linear MPC (Mayne & Rawlings: Rawlings & Mayne, *Model Predictive Control:
Theory and Design*, Nob Hill 2009, ch. 1-2), on the companion's own Q4T model linearised at
hover (`docs/control_copter.md`).

Model: the 12-state model of `companion.control.quadrotor` linearised at hover (x* = 0 with
yaw 0, u* = (m g, 0, 0, 0)) by CasADi's exact Jacobians and discretised by zero-order hold at
the loop's 50 Hz (`companion.control.linearize.zero_order_hold`): x⁺ = A x + B u + E d, with d
an acceleration (NED) the disturbance estimate supplies. Hover is invariant to a rotation
about the vertical, so the model holds in any heading frame: each step the horizontal
position and velocity are expressed in the frame of the vehicle's current yaw ψ (x forward,
y to its right; the frame in which the model's tilt-to-acceleration map is right), the
reference's yaw as ψ_ref − ψ, and one LTI model, one QP serve every heading.

The QP (condensed: the inputs only, dense; built once, `condensed_qp`), with the inputs and
states absolute in the linearisation's coordinates (the reference's position at step k as the
origin, inputs relative to hover):

    min  Σ_{i=1..N−1} (z_i − r_i)ᵀ Q (z_i − r_i) + (z_N − r_N)ᵀ P (z_N − r_N)
         + Σ_{i=0..N−1} (u_i − w_i)ᵀ R (u_i − w_i)
    s.t. z_{i+1} = A z_i + B u_i + E d,  z_0 = the state,
         |z_i − r_i| ≤ b  (i = 1..N: the paper's 10 % deviations, `CopterConstraintSettings`),
         u_i in the box of the actuator contract, T_min ≤ M⁻¹(u* + u_i) ≤ T_max (the motors)

P is the DARE's (the unconstrained infinite-horizon cost-to-go: Rawlings & Mayne 2009 §2.5).
No terminal set: the reference moves, and the nominal terminal set of a regulator does not
apply; a QP the constraints make infeasible is a status and a fallback (below).

Reference states r_i and inputs w_i: the flat outputs' derivatives mapped through the *linear*
model (its steady-state target, the offset-free target calculation of Muske & Badgwell,
J. Process Control 12, 2002, and Pannocchia & Rawlings, AIChE J. 49(2), 2003), with the
disturbance estimate d̂ included: θ_r = −(a_x + c v_x − d̂_x)/g, φ_r = (a_y + c v_y − d̂_y)/g,
their derivatives for the rates, J times the rates' derivatives for the torques, and
δF_r = m (a_z + c_z v_z − d̂_z) for the thrust (c, c_z the model's rotor-drag damping, g the
tilt-to-acceleration gain, read off A). With r, w consistent with the model, a constant
disturbance the estimate has found leaves no tracking offset.

Disturbance estimate (offset-free MPC, Pannocchia & Rawlings 2003): each step, the
acceleration the prediction model does not explain — (v_k − v_{k−1})/dt minus the hover
model's mean acceleration over the step with the input applied — low-pass filtered with
`disturbance_time_constant_s` and bounded by `max_disturbance_m_s2`. It absorbs the wind's
drag, a mass that is not the model's and the motors' lag.

Fallbacks, in order, each counted in `fallbacks`: the same QP with the 10 % constraints
dropped but the tilt kept within `fallback_max_tilt_rad` (absolute roll and pitch) from the
second step of the horizon on — the envelope of the hover model; the previous plan shifted
by the steps elapsed; hover-LQR (the DARE's gain about the reference) projected onto the
motors' limits.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.control import cache as disk
from companion.control.errors import ControlSettingsError
from companion.control.linearize import zero_order_hold
from companion.control.mpc import dare, prediction_matrices
from companion.control.qp import QpSolver, QpStatus, make_solver
from companion.control.quadrotor import (
    DOWN,
    INPUT_SIZE,
    MOTORS,
    PITCH,
    ROLL,
    STATE_SIZE,
    TAU_PITCH,
    TAU_ROLL,
    TAU_YAW,
    THRUST,
    VD,
    VN,
    YAW,
    P,
    Q,
    QuadrotorParams,
    R,
    jacobian_function,
)
from companion.control.trajectory import FlatTrajectory
from mission_io import quadrotor as contract

_DESIGN_VERSION = "copter-mpc-1"


@dataclass(frozen=True)
class CopterConstraintSettings:
    """The paper's "at most a 10 % deviation" (§4.2.1) per state, around the reference:

    * north/east position: ±fraction × the inter-row spacing (0.25 m at 2.5 m: flying mid-lane,
      1.25 m from each row axis, that keeps the paper's ≥ 1 m from the rows);
    * height: ±fraction × the reference height above the terrain (0.15 m at 1.5 m, 0.3 m on
      the 3 m return), never below `min_height_bound_m` (take-off and landing);
    * velocity, each NED axis: ±fraction × the cruise speed (0.3 m/s at 3 m/s);
    * roll and pitch: ±fraction × π/2 (9°), yaw ±fraction × π (18°), body rates
      ±fraction × π rad/s (18 °/s): an angle's 10 % of its range, as for the flying wing
      (`docs/control.md` §2).
    """

    fraction: float = 0.1
    row_spacing_m: float = 2.5
    cruise_speed_m_s: float = 3.0
    min_height_bound_m: float = 0.15

    def __post_init__(self) -> None:
        for name in ("fraction", "row_spacing_m", "cruise_speed_m_s", "min_height_bound_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ControlSettingsError(f"CopterConstraintSettings.{name} must be > 0")
        if self.fraction > 1.0:
            raise ControlSettingsError("CopterConstraintSettings.fraction must be <= 1")

    def state_bounds(self, height_agl_m: float | np.ndarray) -> np.ndarray:
        """b (12,) — or (K, 12) for K heights — the half-widths around the reference."""
        h = np.atleast_1d(np.asarray(height_agl_m, dtype=float))
        f = self.fraction
        out = np.empty((h.size, STATE_SIZE))
        out[:, 0:2] = f * self.row_spacing_m
        out[:, DOWN] = np.maximum(f * np.abs(h), self.min_height_bound_m)
        out[:, VN:VD + 1] = f * self.cruise_speed_m_s
        out[:, ROLL:PITCH + 1] = f * math.pi / 2
        out[:, YAW] = f * math.pi
        out[:, P:R + 1] = f * math.pi
        return out[0] if np.ndim(height_agl_m) == 0 else out


# Weights: Bryson's rule (Bryson & Ho, Applied Optimal Control, 1975, §5.4 — each state by
# the square of the deviation it may have, each input by the square of its range), then
# scaled: position ×4 and height ×2 (what the mission is judged on), attitude and rates ×0.25
# (they serve the position; a light weight lets the MPC tilt within its bounds), inputs ×1.
# Chosen by closed-loop tests on the perturbed plant (`docs/control_copter.md` §3).
_STATE_WEIGHT_SCALES = (4.0, 4.0, 2.0, 1.0, 1.0, 1.0, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25)
_INPUT_WEIGHT_SCALES = (1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class CopterMpcSettings:
    """Horizon, weights (multipliers on Bryson's rule), solver and estimator settings.

    N = 20 at 50 Hz (0.4 s): longer than the attitude loop's settling, the part of the
    dynamics the constraints act on within a step; the slow translational modes beyond it are
    the DARE terminal cost's (docs §3)."""

    horizon: int = 20
    dt_s: float = 0.02
    solver: str = "daqp"
    osqp_tolerance: float | None = None  # OSQP's eps (None: qp.py's default)
    state_weight_scales: tuple[float, ...] = _STATE_WEIGHT_SCALES
    input_weight_scales: tuple[float, ...] = _INPUT_WEIGHT_SCALES
    constraints: CopterConstraintSettings = field(default_factory=CopterConstraintSettings)
    disturbance_time_constant_s: float = 0.4
    max_disturbance_m_s2: float = 4.0
    fallback_max_tilt_rad: float = math.radians(30.0)

    def __post_init__(self) -> None:
        if not 2 <= self.horizon <= 200:
            raise ControlSettingsError("CopterMpcSettings.horizon must be in [2, 200]")
        if not 0.0 < self.dt_s <= 0.5:
            raise ControlSettingsError("CopterMpcSettings.dt_s must be in (0, 0.5]")
        if len(self.state_weight_scales) != STATE_SIZE or len(self.input_weight_scales) != \
                INPUT_SIZE:
            raise ControlSettingsError("CopterMpcSettings: 12 state and 4 input weight scales")
        if min(*self.state_weight_scales, *self.input_weight_scales) <= 0.0:
            raise ControlSettingsError("CopterMpcSettings: weight scales must be > 0")
        if not (self.disturbance_time_constant_s > 0.0 and self.max_disturbance_m_s2 >= 0.0):
            raise ControlSettingsError("CopterMpcSettings: disturbance_time_constant_s > 0, "
                                       "max_disturbance_m_s2 >= 0")
        if not 0.0 < self.fallback_max_tilt_rad < math.pi / 2:
            raise ControlSettingsError("CopterMpcSettings.fallback_max_tilt_rad in (0, π/2)")


@dataclass(frozen=True, eq=False)
class CopterDesign:
    """What the MPC needs, fixed at design time (deviation coordinates about hover)."""

    params: QuadrotorParams
    settings: CopterMpcSettings
    a: np.ndarray  # 12 × 12, discrete
    b: np.ndarray  # 12 × 4
    e: np.ndarray  # 12 × 3: a constant NED acceleration held over the step
    a_continuous: np.ndarray
    b_continuous: np.ndarray
    q: np.ndarray
    r: np.ndarray
    p: np.ndarray  # terminal cost: the DARE
    k: np.ndarray  # LQR gain of the DARE, u = K z (the last fallback)
    u_hover: np.ndarray  # u* = (m g, 0, 0, 0)
    input_lower: np.ndarray  # absolute (F, τ) box: the contract's full scales ∩ the motors'
    input_upper: np.ndarray
    motor_lower_n: float
    motor_upper_n: float
    from_cache: bool = False

    @property
    def mixer_inverse(self) -> np.ndarray:
        return np.asarray(np.linalg.inv(self.params.mixer()))


def input_box(params: QuadrotorParams) -> tuple[np.ndarray, np.ndarray]:
    """The absolute (F, τ_φ, τ_θ, τ_ψ) box: what the actuator contract can express
    (`mission_io.quadrotor` full scales) and the own motors can give — 4·T_max of thrust,
    2·a·(T_max − T_min) of roll or pitch torque, 2·κ·(T_max − T_min) of yaw torque — whichever
    is less."""
    span = params.max_thrust_per_motor_n - params.min_thrust_per_motor_n
    upper = np.array([
        min(MOTORS * params.max_thrust_per_motor_n, contract.THRUST_FULL_SCALE_N),
        min(2.0 * params.lever_m * span, contract.ROLL_PITCH_TORQUE_FULL_SCALE_NM),
        min(2.0 * params.lever_m * span, contract.ROLL_PITCH_TORQUE_FULL_SCALE_NM),
        min(2.0 * params.yaw_torque_per_thrust_m * span, contract.YAW_TORQUE_FULL_SCALE_NM)])
    lower = np.array([MOTORS * params.min_thrust_per_motor_n, -upper[1], -upper[2], -upper[3]])
    return lower, upper


def _weights(params: QuadrotorParams, s: CopterMpcSettings) -> tuple[np.ndarray, np.ndarray]:
    b = s.constraints.state_bounds(1.5)
    _lower, upper = input_box(params)
    half_range = np.array([upper[THRUST] - params.hover_thrust_n, upper[1], upper[2],
                           upper[3]])
    q = np.diag(np.asarray(s.state_weight_scales) / b**2)
    r = np.diag(np.asarray(s.input_weight_scales) / half_range**2)
    return q, r


def _key(params: QuadrotorParams, s: CopterMpcSettings) -> str:
    settings = json.dumps(dataclasses.asdict(s), sort_keys=True, default=str)
    geometry = np.array([params.arm_length_m, params.max_thrust_per_motor_n,
                         params.min_thrust_per_motor_n, params.yaw_torque_per_thrust_m])
    return disk.digest(f"{_DESIGN_VERSION} {settings}", params.vector(), geometry)


def hover_model(params: QuadrotorParams,
                dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, E, A_c, B_c): the model's Jacobians at hover (CasADi, exact), discretised by
    zero-order hold; E maps a NED acceleration held over the step."""
    a_c, b_c, _wind = jacobian_function()(np.zeros(STATE_SIZE), params.hover_input(),
                                          np.zeros(3), params.vector())
    a_c, b_c = np.asarray(a_c), np.asarray(b_c)
    e_c = np.zeros((STATE_SIZE, 3))
    e_c[VN:VD + 1] = np.eye(3)
    a, b, e = zero_order_hold(a_c, b_c, e_c, dt_s)
    return a, b, e, a_c, b_c


def design_copter(params: QuadrotorParams | None = None,
                  settings: CopterMpcSettings | None = None,
                  cache_dir: Path | None = None) -> CopterDesign:
    """The hover model, weights, DARE and input limits: from the disk cache (keyed by every
    input) or computed (CasADi's Jacobians, a DARE: tens of ms) and cached."""
    params = params or QuadrotorParams()
    s = settings or CopterMpcSettings()
    cache = cache_dir if cache_dir is not None else disk.default_cache_dir()
    path = cache / f"copter-{_key(params, s)}.npz"
    q, r = _weights(params, s)
    lower, upper = input_box(params)
    entry = disk.load_packed(path)
    names = ("a", "b", "e", "a_c", "b_c", "p", "k")
    from_cache = entry is not None and set(names) <= entry.keys()
    if entry is not None and from_cache:
        arrays = {k: entry[k] for k in names}
    else:
        a, b, e, a_c, b_c = hover_model(params, s.dt_s)
        p, k = dare(a, b, q, r)
        arrays = {"a": a, "b": b, "e": e, "a_c": a_c, "b_c": b_c, "p": p, "k": k}
        disk.save_packed(path, arrays)
    return CopterDesign(params, s, arrays["a"], arrays["b"], arrays["e"], arrays["a_c"],
                        arrays["b_c"], q, r, arrays["p"], arrays["k"], params.hover_input(),
                        lower, upper, params.min_thrust_per_motor_n,
                        params.max_thrust_per_motor_n, from_cache)


@dataclass(frozen=True, eq=False)
class CopterQp:
    """The condensed tracking QP, built once:

        ½ Uᵀ H U + fᵀ U,  f = G (Φ z0 + Λ d − X_ref) − 2 R̄ U_ref,
        X_ref − b − Φ z0 − Λ d ≤ Γ U ≤ X_ref + b − Φ z0 − Λ d   (state rows, i = 1..N)
        T_min − M⁻¹u* ≤ (I ⊗ M⁻¹) U ≤ T_max − M⁻¹u*              (motor rows)
        input_lower − u* ≤ U ≤ input_upper − u*                    (variable bounds)

    U = [u_0..u_{N−1}] (inputs relative to hover), X = [z_1..z_N]."""

    h: np.ndarray
    g: np.ndarray  # 2 Γᵀ Q̄
    r2: np.ndarray  # 2 R̄ (diagonal, as a vector)
    phi: np.ndarray
    gam: np.ndarray
    lam: np.ndarray  # N·n × 3: the response to a constant acceleration d
    a_rows: np.ndarray  # [Γ; I ⊗ M⁻¹]
    motor_lower: np.ndarray
    motor_upper: np.ndarray
    var_lower: np.ndarray
    var_upper: np.ndarray


def condensed_qp(d: CopterDesign) -> CopterQp:
    n, big_n = STATE_SIZE, d.settings.horizon
    phi, gam = prediction_matrices(d.a, d.b, big_n)
    lam = np.zeros((big_n * n, 3))
    acc = np.zeros((n, 3))
    for i in range(big_n):  # z_{i+1} gets Σ_{j≤i} A^j E d
        acc = d.a @ acc + d.e
        lam[i * n:(i + 1) * n] = acc
    weights = np.stack([d.q] * (big_n - 1) + [d.p])
    g3 = gam.reshape(big_n, n, -1)
    wg = weights @ g3  # Q̄ Γ, stage by stage
    r2 = 2.0 * np.tile(np.diag(d.r), big_n)
    h = 2.0 * np.einsum("inj,ink->jk", g3, wg) + np.diag(r2)
    h = (h + h.T) / 2
    g = 2.0 * wg.reshape(big_n * n, -1).T
    minv = d.mixer_inverse
    motors = np.kron(np.eye(big_n), minv)
    hover_motors = np.tile(minv @ d.u_hover, big_n)
    return CopterQp(h, g, r2, phi, gam, lam, np.vstack([gam, motors]),
                    d.motor_lower_n - hover_motors, d.motor_upper_n - hover_motors,
                    np.tile(d.input_lower - d.u_hover, big_n),
                    np.tile(d.input_upper - d.u_hover, big_n))


class CopterPlanSource(enum.Enum):
    QP = "qp"  # the QP with every constraint
    RELAXED_QP = "relaxed_qp"  # infeasible: the same QP without the state constraints
    SHIFTED_PLAN = "shifted_plan"  # no QP solution: the previous plan, shifted
    HOVER_LQR = "hover_lqr"  # no plan left: the DARE's gain about the reference


@dataclass(frozen=True, slots=True)
class CopterCommand:
    """The controller's output for one step: the wrench to apply (N, N·m; the
    SET_ACTUATOR_CONTROL_TARGET path) and the plan one step ahead, for autopilots that take
    attitude and thrust (SET_ATTITUDE_TARGET): attitude (ZYX Euler, rad), body rates (rad/s)
    and the climb rate (m/s, up positive)."""

    thrust_n: float
    roll_torque_nm: float
    pitch_torque_nm: float
    yaw_torque_nm: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    climb_rate_m_s: float

    @property
    def inputs(self) -> np.ndarray:
        """(F, τ_φ, τ_θ, τ_ψ) as the model's input vector."""
        return np.array([self.thrust_n, self.roll_torque_nm, self.pitch_torque_nm,
                         self.yaw_torque_nm])

    def actuator_command(self) -> contract.QuadrotorCommand:
        return contract.QuadrotorCommand(self.roll_torque_nm, self.pitch_torque_nm,
                                         self.yaw_torque_nm, self.thrust_n)


@dataclass(frozen=True, slots=True)
class CopterStatus:
    """One step of the MPC."""

    qp: QpStatus  # of the last QP solved this step
    plan: CopterPlanSource
    qp_solves: int
    iterations: int
    solve_time_s: float  # as the solver reports it, summed over this step's solves
    fallbacks: int  # steps so far that were not CopterPlanSource.QP
    clipped: bool  # the input had to be projected onto the limits (fallbacks only)
    reference_index: int  # the trajectory sample tracked
    disturbance_ned_m_s2: tuple[float, float, float]

    @property
    def ok(self) -> bool:
        return self.plan is CopterPlanSource.QP


# Columns of the per-sample table `_table` (precomputed from the trajectory): five
# horizontal NED pairs (north, east) — position, velocity, and for the tilt targets
# w0 = a + c·v, w1 = j + c·a, w2 = s + c·j — then the vertical position, velocity and
# acceleration, yaw, its rate and acceleration, and the reference height above the terrain.
_PAIRS = 5
_PD, _VDN, _AZ, _YAW, _YAW_RATE, _YAW_ACC, _HBOUND = range(2 * _PAIRS, 2 * _PAIRS + 7)
_TABLE_COLUMNS = 2 * _PAIRS + 7


@dataclass(frozen=True, slots=True)
class _QpTerms:
    yaw0: float
    z0: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    d_h: np.ndarray
    free: np.ndarray
    f: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def wrap_angle(angle_rad: float) -> float:
    """An angle in [−π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class CopterController:
    """The linear MPC of the Q4T: `control(state, time_s) -> (CopterCommand, CopterStatus)`
    once per step, tracking the `FlatTrajectory` set with `set_trajectory` (its sample 0 at
    `start_time_s` of the caller's clock, e.g. the vehicle's time)."""

    def __init__(self, design: CopterDesign, trajectory: FlatTrajectory | None = None,
                 solver: QpSolver | None = None, start_time_s: float = 0.0) -> None:
        self.design = design
        s = design.settings
        self.qp = condensed_qp(design)
        self.solver = solver or make_solver(s.solver, tolerance=s.osqp_tolerance)
        qp = self.qp
        big_n = s.horizon
        state_rows = big_n * STATE_SIZE
        self._lower = np.concatenate([np.full(state_rows, -np.inf), qp.motor_lower])
        self._upper = np.concatenate([np.full(state_rows, np.inf), qp.motor_upper])
        self._free_lower, self._free_upper = self._lower.copy(), self._upper.copy()
        # the relaxed QP's rows: roll and pitch of z_i for i >= 2 (z_i is row block i−1)
        tilt = np.zeros(state_rows, dtype=bool)
        for i in range(2, big_n + 1):
            tilt[(i - 1) * STATE_SIZE + ROLL] = tilt[(i - 1) * STATE_SIZE + PITCH] = True
        self._tilt_rows = tilt
        self.solver.setup(qp.h, qp.a_rows, qp.var_lower, qp.var_upper, self._lower,
                          self._upper)
        self._n_rows = state_rows
        a_c, b_c = design.a_continuous, design.b_continuous
        # the linear model's coefficients the reference targets are computed with
        self._c_h = -a_c[VN, VN]  # horizontal rotor-drag damping, 1/s
        self._tilt_gain = -a_c[VN, PITCH]  # v̇_x = −g θ (heading frame)
        self._c_v = -a_c[VD, VD]
        self._thrust_gain = b_c[VD, THRUST]  # v̇_d per newton
        self._roll_gain, self._pitch_gain = b_c[P, TAU_ROLL], b_c[Q, TAU_PITCH]
        self._yaw_gain = b_c[R, TAU_YAW]
        # the disturbance estimate uses these entries of the hover model's velocity rows
        # alone (`_linear_acceleration`): check that they are all there is
        used = np.zeros((3, STATE_SIZE + INPUT_SIZE), dtype=bool)
        used[0, [VN, PITCH]] = used[1, [VN + 1, ROLL]] = used[2, [VD, STATE_SIZE + THRUST]] = True
        rows = np.hstack([a_c[VN:VD + 1], b_c[VN:VD + 1]])
        if not (np.allclose(rows[~used], 0.0, atol=1e-12)
                and math.isclose(a_c[VN, VN], a_c[VN + 1, VN + 1])
                and math.isclose(a_c[VN, PITCH], -a_c[VN + 1, ROLL])):
            raise ControlSettingsError("the hover model's velocity rows are not a symmetric "
                                       "quadrotor's")
        self._map_c, self._map_s, self._map_0 = self._reference_maps()
        self._bounds_scale = s.constraints
        self._dt = s.dt_s
        self._minv = design.mixer_inverse
        self._mix = design.params.mixer()
        self._alpha = 1.0 - math.exp(-s.dt_s / s.disturbance_time_constant_s)
        self._table = np.zeros((1, _TABLE_COLUMNS))
        self._start = start_time_s
        self._trajectory: FlatTrajectory | None = None
        if trajectory is not None:
            self.set_trajectory(trajectory, start_time_s)
        self.fallbacks = 0
        self.reset()

    @classmethod
    def build(cls, params: QuadrotorParams | None = None,
              settings: CopterMpcSettings | None = None, cache_dir: Path | None = None,
              trajectory: FlatTrajectory | None = None) -> CopterController:
        return cls(design_copter(params, settings, cache_dir), trajectory)

    @property
    def trajectory(self) -> FlatTrajectory | None:
        return self._trajectory

    def set_trajectory(self, trajectory: FlatTrajectory, start_time_s: float = 0.0) -> None:
        """Track `trajectory`, its sample 0 at `start_time_s`. Its step must be the loop's."""
        if abs(trajectory.dt_s - self._dt) > 1e-9:
            raise ControlSettingsError(f"trajectory step {trajectory.dt_s} s is not the "
                                       f"controller's {self._dt} s")
        c = self._c_h
        t = trajectory
        held = self.design.settings.horizon + 1
        k = t.samples
        table = np.zeros((k + held, _TABLE_COLUMNS))
        horizontal = (t.position_ned_m, t.velocity_ned_m_s,
                      t.acceleration_ned_m_s2 + c * t.velocity_ned_m_s,
                      t.jerk_ned_m_s3 + c * t.acceleration_ned_m_s2,
                      t.snap_ned_m_s4 + c * t.jerk_ned_m_s3)
        for i, arr in enumerate(horizontal):
            table[:k, 2 * i:2 * i + 2] = arr[:, :2]
        table[:k, _PD] = t.position_ned_m[:, 2]
        table[:k, _VDN] = t.velocity_ned_m_s[:, 2]
        table[:k, _AZ] = t.acceleration_ned_m_s2[:, 2]
        table[:k, _YAW] = t.yaw_rad
        table[:k, _YAW_RATE] = t.yaw_rate_rad_s
        table[:k, _YAW_ACC] = t.yaw_acceleration_rad_s2
        table[:k, _HBOUND] = t.height_agl_m
        # beyond the end: the last position and yaw held, at rest
        table[k:, 0:2] = t.position_ned_m[-1, :2]
        table[k:, _PD] = t.position_ned_m[-1, 2]
        table[k:, _YAW] = t.yaw_rad[-1]
        table[k:, _HBOUND] = t.height_agl_m[-1]
        bounds = self._bounds_scale.state_bounds(table[:, _HBOUND])
        self._bounds = bounds  # (K + held) × 12
        self._table = table
        self._trajectory = trajectory
        self._start = start_time_s
        self.reset()

    def reset(self) -> None:
        """Forget the plan, the disturbance estimate and the solver's warm start."""
        self._plan: np.ndarray | None = None  # N × 4, relative to hover
        self._plan_k = 0
        self._d_ned = np.zeros(3)
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None
        self.solver.forget()

    @property
    def plan(self) -> np.ndarray | None:
        """The last QP's plan: N × 4 absolute inputs (F, τ), None before the first."""
        return None if self._plan is None else self._plan + self.design.u_hover

    def reference_index(self, time_s: float) -> int:
        if self._trajectory is None:
            raise ControlSettingsError("CopterController: no trajectory set")
        return self._trajectory.index(time_s - self._start)

    def _linear_acceleration(self, x: np.ndarray, thrust_n: float
                             ) -> tuple[float, float, float]:
        """v̇ (NED) the prediction model gives: the hover model's velocity rows in the
        heading frame of the state's yaw (v̇_x = −c v_x − g θ, v̇_y = −c v_y + g φ,
        v̇_d = −c_z v_d + δF/m·(−1)), rotated back to NED. The estimate must be relative to
        the model the MPC predicts with, or a constant disturbance leaves an offset (at a
        thrust 10 % above the model's hover the tilt's gain is 10 % off: measured 3 cm)."""
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        vn, ve = x[VN], x[VN + 1]
        ax = -self._c_h * (c * vn + s * ve) - self._tilt_gain * x[PITCH]
        ay = -self._c_h * (-s * vn + c * ve) + self._tilt_gain * x[ROLL]
        az = -self._c_v * x[VD] + self._thrust_gain * (thrust_n - self.design.u_hover[THRUST])
        return c * ax - s * ay, s * ax + c * ay, az

    def _update_disturbance(self, time_s: float, state: np.ndarray) -> None:
        last = self._last
        if last is None:
            return
        t0, x0, u0 = last
        dt = time_s - t0
        if not 0.0 < dt <= 5.0 * self._dt:
            return  # a gap (or a repeat): the estimate keeps its last value
        a0 = self._linear_acceleration(x0, float(u0[THRUST]))
        a1 = self._linear_acceleration(state, float(u0[THRUST]))
        alpha, d = self._alpha, self._d_ned
        new = [d[i] + alpha * ((state[VN + i] - x0[VN + i]) / dt - 0.5 * (a0[i] + a1[i]) - d[i])
               for i in range(3)]
        norm = math.sqrt(new[0]**2 + new[1]**2 + new[2]**2)
        limit = self.design.settings.max_disturbance_m_s2
        scale = 1.0 if norm <= limit else limit / norm
        self._d_ned = np.array(new) * scale

    def _reference_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M_c, M_s, M_0), 17 × 16: a window of the table times cos ψ·M_c + sin ψ·M_s + M_0
        gives the 12 reference states and 4 reference inputs in the heading frame of ψ (the
        flat-output targets of the module docstring, before the disturbance and the origin
        shift)."""
        g = self._tilt_gain
        mc, ms, m0 = (np.zeros((_TABLE_COLUMNS, STATE_SIZE + INPUT_SIZE)) for _ in range(3))

        def rotated(pair: int, x_col: int, y_col: int, scale_x: float, scale_y: float) -> None:
            n, e = 2 * pair, 2 * pair + 1  # x_h = c n + s e,  y_h = −s n + c e
            if x_col >= 0:
                mc[n, x_col], ms[e, x_col] = scale_x, scale_x
            if y_col >= 0:
                ms[n, y_col], mc[e, y_col] = -scale_y, scale_y

        rotated(0, 0, 1, 1.0, 1.0)  # position
        rotated(1, 3, 4, 1.0, 1.0)  # velocity
        rotated(2, PITCH, ROLL, -1.0 / g, 1.0 / g)  # θ = −w0_x/g, φ = w0_y/g
        rotated(3, Q, P, -1.0 / g, 1.0 / g)  # q = −w1_x/g, p = w1_y/g
        u = STATE_SIZE
        rotated(4, u + TAU_PITCH, u + TAU_ROLL, -1.0 / (g * self._pitch_gain),
                1.0 / (g * self._roll_gain))  # τ = J·(rate)˙
        m0[_PD, 2] = m0[_VDN, 5] = m0[_YAW, YAW] = m0[_YAW_RATE, R] = 1.0
        m0[_AZ, u + THRUST] = 1.0 / self._thrust_gain
        m0[_VDN, u + THRUST] = self._c_v / self._thrust_gain
        m0[_YAW_ACC, u + TAU_YAW] = 1.0 / self._yaw_gain
        return mc, ms, m0

    def _references(self, k: int, d_h: np.ndarray, cos_y: float, sin_y: float,
                    yaw_frame: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X_ref (N+1) × 12 for z_0..z_N, U_ref N × 4, bounds N × 12) in the heading frame of
        `yaw_frame` (cos_y, sin_y its cosine and sine), origin at the reference's position
        at k, yaw relative to `yaw_frame`, with the disturbance d_h (heading frame) in the
        targets."""
        big_n = self.design.settings.horizon
        w = self._table[k:k + big_n + 1]
        y = w @ (cos_y * self._map_c + sin_y * self._map_s + self._map_0)
        g = self._tilt_gain
        shift = np.zeros(STATE_SIZE + INPUT_SIZE)
        shift[[0, 1, 2]] = -y[0, [0, 1, 2]]  # the origin: the reference at k
        # the reference's yaw relative to the frame's, the shorter way round at k
        shift[YAW] = wrap_angle(float(y[0, YAW]) - yaw_frame) - y[0, YAW]
        shift[PITCH], shift[ROLL] = d_h[0] / g, -d_h[1] / g
        shift[STATE_SIZE + THRUST] = -d_h[2] / self._thrust_gain
        y += shift
        return y[:, :STATE_SIZE], y[:big_n, STATE_SIZE:], self._bounds[k + 1:k + big_n + 1]

    def _to_model(self, state: np.ndarray, k: int, rot: np.ndarray,
                  yaw_frame: float) -> np.ndarray:
        """The state in the model's coordinates: horizontal position and velocity in the
        heading frame of `yaw_frame` (`rot`: NED -> heading), relative to the reference at k;
        yaw relative to the frame's."""
        w = self._table[k]
        z = np.array(state, dtype=float)
        z[0:2] = rot @ (state[0:2] - w[0:2])
        z[2] = state[2] - w[_PD]
        z[3:5] = rot @ state[3:5]
        z[YAW] = wrap_angle(float(state[YAW]) - yaw_frame)
        return z

    def _project(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """u within the motors' limits (each motor clipped) and the contract's box."""
        d = self.design
        motors = self._minv @ u
        clipped_m = np.clip(motors, d.motor_lower_n, d.motor_upper_n)
        out = np.clip(self._mix @ clipped_m, d.input_lower, d.input_upper)
        return out, bool(np.any(np.abs(out - u) > 1e-9))

    def _terms(self, state: np.ndarray, k: int) -> _QpTerms:
        """The QP of this step (f and the row bounds) for the state, the reference at k and
        the current disturbance estimate."""
        # the model's heading frame: the vehicle's own yaw, not the reference's. The hover
        # model's tilt-to-acceleration map (v̇_x = −g θ, v̇_y = g φ) holds in the frame of the
        # body's yaw only; in the reference's frame it is off by the yaw error — cos 18° = 0.95
        # at the edge of the yaw tube, but of the wrong sign past 90° (a hand-over facing
        # away from the first leg: the relaxed QP then tilts the wrong way against a wind and
        # the vehicle diverges, docs/control_copter.md §11).
        yaw0 = float(state[YAW])
        cos_y, sin_y = math.cos(yaw0), math.sin(yaw0)
        rot = np.array([[cos_y, sin_y], [-sin_y, cos_y]])  # NED (n, e) -> heading (x, y)
        dn, de, dd = self._d_ned
        d_h = np.array([cos_y * dn + sin_y * de, -sin_y * dn + cos_y * de, dd])
        x_ref, u_ref, bounds = self._references(k, d_h, cos_y, sin_y, yaw0)
        z0 = self._to_model(state, k, rot, yaw0)
        qp = self.qp
        free = qp.phi @ z0 + qp.lam @ d_h  # the predicted states with U = 0
        xr = x_ref[1:].ravel()
        f = qp.g @ (free - xr) - qp.r2 * u_ref.ravel()
        bound = bounds.ravel()
        self._lower[:self._n_rows] = xr - bound - free
        self._upper[:self._n_rows] = xr + bound - free
        return _QpTerms(yaw0, z0, x_ref, u_ref, d_h, free, f, self._lower, self._upper)

    def qp_terms(self, state: np.ndarray, time_s: float) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
        """(f, lower, upper) of the QP `control` would solve now (copies), without solving it
        or changing any state (the disturbance estimate is as it is): for comparing solvers
        on the controller's own QPs (`self.qp` holds H, the rows and the variable bounds)."""
        if self._trajectory is None:
            raise ControlSettingsError("CopterController: no trajectory set")
        t = self._terms(np.asarray(state, dtype=float),
                        self._trajectory.index(time_s - self._start))
        return t.f.copy(), t.lower.copy(), t.upper.copy()

    def control(self, state: np.ndarray, time_s: float) -> tuple[CopterCommand, CopterStatus]:
        """The input for this step (absolute wrench) and the plan's next attitude."""
        if self._trajectory is None:
            raise ControlSettingsError("CopterController: no trajectory set")
        state = np.asarray(state, dtype=float)
        if state.shape != (STATE_SIZE,) or not np.all(np.isfinite(state)):
            raise ControlSettingsError(f"state: expected 12 finite values, got {state!r}")
        d = self.design
        big_n = d.settings.horizon
        k = self._trajectory.index(time_s - self._start)
        self._update_disturbance(time_s, state)
        terms = self._terms(state, k)
        z0, x_ref, u_ref, d_h, free, f = (terms.z0, terms.x_ref, terms.u_ref, terms.d_h,
                                          terms.free, terms.f)
        yaw0 = terms.yaw0
        dn, de, dd = self._d_ned
        res = self.solver.solve(f, terms.lower, terms.upper)
        solves, iters, t_solve = 1, res.iterations, res.solve_time_s
        status = res.status
        plan_u: np.ndarray | None = None
        source = CopterPlanSource.QP
        if res.y is not None:
            plan_u = res.y.reshape(big_n, INPUT_SIZE)
        else:
            source = CopterPlanSource.RELAXED_QP
            tilt, rows = self._tilt_rows, self._n_rows
            max_tilt = d.settings.fallback_max_tilt_rad
            self._free_lower[:rows][tilt] = -max_tilt - free[tilt]
            self._free_upper[:rows][tilt] = max_tilt - free[tilt]
            res = self.solver.solve(f, self._free_lower, self._free_upper)
            solves, iters, t_solve = 2, iters + res.iterations, t_solve + res.solve_time_s
            status = res.status
            if res.y is not None:
                plan_u = res.y.reshape(big_n, INPUT_SIZE)
        clipped = False
        if plan_u is None:
            elapsed = k - self._plan_k
            if self._plan is not None and 0 <= elapsed < big_n:
                source = CopterPlanSource.SHIFTED_PLAN
                shifted = self._plan[elapsed:]
                plan_u = np.vstack([shifted, np.repeat(shifted[-1:], elapsed, axis=0)])
            else:
                source = CopterPlanSource.HOVER_LQR
                u_abs, clipped = self._project(
                    d.u_hover + u_ref[0] + d.k @ (z0 - x_ref[0]))
                plan_u = np.repeat((u_abs - d.u_hover)[None, :], big_n, axis=0)
        else:
            self._plan, self._plan_k = plan_u, k
        if source is not CopterPlanSource.QP:
            self.fallbacks += 1
        u = d.u_hover + plan_u[0]
        if source is CopterPlanSource.SHIFTED_PLAN:
            u, clipped = self._project(u)
        z1 = d.a @ z0 + d.b @ plan_u[0] + d.e @ d_h
        self._last = (time_s, state, u)
        # the plan's next state back in NED terms: attitude (true yaw), rates, climb rate
        command = CopterCommand(
            float(u[0]), float(u[1]), float(u[2]), float(u[3]),
            float(z1[ROLL]), float(z1[PITCH]), wrap_angle(yaw0 + float(z1[YAW])),
            float(z1[P]), float(z1[Q]), float(z1[R]), -float(z1[VD]))
        return command, CopterStatus(status, source, solves, iters, t_solve, self.fallbacks,
                                     clipped, k, (float(dn), float(de), float(dd)))
