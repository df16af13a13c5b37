"""The companion's own model of its Q4T-class quadrotor, in CasADi.

It is the controller's model, not the simulator's: its parameters are chosen here from the
paper and the literature (`docs/control_copter.md` lists them with sources) and differ from
any plant it flies.

State vector x (12, float, SI units, angles in rad) — the order used everywhere in the
quadrotor's controller:

=====  ============  =====  ======================================================
index  name          unit   meaning
=====  ============  =====  ======================================================
0      north_m       m      position in the local NED frame (`mission_io.geo.LocalFrame`)
1      east_m        m
2      down_m        m
3      v_north_m_s   m/s    velocity relative to the GROUND, NED
4      v_east_m_s    m/s
5      v_down_m_s    m/s
6      roll_rad      rad    Euler angles, ZYX (yaw, pitch, roll), body FRD -> NED
7      pitch_rad     rad
8      yaw_rad       rad
9      p_rad_s       rad/s  body rates (FRD)
10     q_rad_s       rad/s
11     r_rad_s       rad/s
=====  ============  =====  ======================================================

Input vector u (4): collective thrust F_z (N, along −z body) and the body torques τ_φ
(+ rolls right), τ_θ (+ nose up), τ_ψ (+ clockwise seen from above), N·m — the paper's
F_z^B and τ (§4.2), with the sign conventions of `mission_io.quadrotor`.

Wind (3, m/s): NED velocity of the air; it acts through the drag terms only.

Equations (rigid body, Powers, Mellinger & Kumar, "Quadrotor kinematics and dynamics",
Handbook of Unmanned Aerial Vehicles, Springer 2015, Eq. 8-12; Mahony, Kumar & Corke,
"Multirotor aerial vehicles", IEEE Robotics & Automation Magazine 19(3), 2012, Eq. 5-6):

    ṗ = v
    m v̇ = m g e₃ − F R e₃ + f_rotor + f_body
    Θ̇ = W(φ, θ) ω                    (ZYX Euler rates, Beard & McLain 2012 Eq. 3.3)
    J ω̇ = τ − ω × J ω

with the aerodynamic forces on the air-relative velocity v_a = v − wind:

* rotor drag (blade flapping and induced drag, linear in v_a and proportional to the thrust,
  Mahony et al. 2012 §"Rotor drag"; the linear body-frame form of Faessler, Franchi &
  Scaramuzza, IEEE RA-L 3(2), 2018, Eq. 2): f_rotor = −F R diag(k_h, k_h, k_v) Rᵀ v_a;
* parasitic drag of the frame, quadratic: f_body = −R diag(c_x, c_y, c_z) (‖v_b‖ v_b),
  v_b = Rᵀ v_a, with ‖v_b‖ smoothed as sqrt(‖v_b‖² + ε²) so the model is differentiable at
  hover.

Motors (quad X, PX4's order: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right; 1 and 2
turn counter-clockwise seen from above): each motor i at body (x_i, y_i) = a·(±1, ±1),
a = arm/√2, gives −T_i along z body, hence τ_φ = −Σ y_i T_i, τ_θ = Σ x_i T_i and the
rotors' reaction torques τ_ψ = κ (T₁ + T₂ − T₃ − T₄). `mixer()` is that matrix; the motor
limits T_min ≤ T_i ≤ T_max are what bound (F, τ).

`QuadrotorPlant` (the model as a simulated vehicle, for closed-loop tests) adds what the
controller's model lacks on purpose: motor saturation and a first-order motor lag.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from companion.control.errors import ControlSettingsError

STATE_SIZE = 12
INPUT_SIZE = 4
WIND_SIZE = 3
NORTH, EAST, DOWN, VN, VE, VD, ROLL, PITCH, YAW, P, Q, R = range(STATE_SIZE)
THRUST, TAU_ROLL, TAU_PITCH, TAU_YAW = range(INPUT_SIZE)
STATE_NAMES = ("north_m", "east_m", "down_m", "v_north_m_s", "v_east_m_s", "v_down_m_s",
               "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s")
INPUT_NAMES = ("thrust_n", "roll_torque_nm", "pitch_torque_nm", "yaw_torque_nm")
GRAVITY_M_S2 = 9.80665
MOTORS = 4

# Inertia: a component estimate for the Q4T class (Mammarella et al. 2022, §1: 620 mm
# diagonal, ≈ 2 kg). Per arm tip 0.24 kg (a T-Motor U5-class motor ≈ 0.18 kg, a 15-inch
# propeller ≈ 0.03 kg, an ESC ≈ 0.03 kg) at r = 0.31 m; four 0.03 kg arm tubes from 0.05 m to
# 0.31 m; the rest (0.92 kg: battery, frame centre, avionics) a 0.18 × 0.18 × 0.10 m box:
#   Jx = Jy = 0.96·r²/2 + 4·0.03·(r³ − r₀³)/(3(r − r₀))/2 + 0.92·(0.18² + 0.10²)/12
#   Jz      = 0.96·r²   + 4·0.03·(r³ − r₀³)/(3(r − r₀))   + 0.92·(2·0.18²)/12
# Cross-check: the 3DR Iris (1.5 kg, 0.256 m arms, PX4 SITL's Gazebo model: 0.0291, 0.0291,
# 0.0552 kg m²) scaled by mass and arm² gives 0.057 and 0.108 kg m².
_TIP_KG, _ARM_TUBE_KG, _BODY_KG = 0.96, 0.03, 0.92
_R_M, _R0_M = 0.31, 0.05
_TUBE = _ARM_TUBE_KG * (_R_M**3 - _R0_M**3) / (3.0 * (_R_M - _R0_M))
_JXY = _TIP_KG * _R_M**2 / 2 + 4 * _TUBE / 2 + _BODY_KG * (0.18**2 + 0.10**2) / 12
_JZ = _TIP_KG * _R_M**2 + 4 * _TUBE + _BODY_KG * 2 * 0.18**2 / 12


@dataclass(frozen=True)
class QuadrotorParams:
    """Q4T-class quadrotor (paper §1: 620 mm diagonal, ≈ 2 kg, four motors of ≈ 2.5 kgf);
    inertia, drag and rotor torque from the literature (module docstring, docs)."""

    mass_kg: float = 2.0  # Mammarella et al. 2022, §1 (net mass)
    jx_kg_m2: float = _JXY
    jy_kg_m2: float = _JXY
    jz_kg_m2: float = _JZ
    arm_length_m: float = 0.31  # centre to motor: half the 620 mm diagonal (paper §1)
    max_thrust_per_motor_n: float = 2.5 * GRAVITY_M_S2  # ≈ 2.5 kgf at 22.2 V (paper §1)
    min_thrust_per_motor_n: float = 0.05 * 2.5 * GRAVITY_M_S2  # idle: ours, 5 % of full
    # Rotor reaction torque per newton of thrust, κ = k_m / k_η of RotorPy's AscTec
    # Hummingbird (Folk, Paulos & Kumar 2023, "RotorPy", from Förster 2015's identification
    # method): 1.36e-7 / 5.57e-6 m.
    yaw_torque_per_thrust_m: float = 1.36e-7 / 5.57e-6
    # Rotor drag per newton of thrust, horizontal and along the rotor axis: RotorPy's
    # Hummingbird k_d·ω_hover/T_hover and k_z·ω_hover/T_hover (ω_hover = 469 rad/s at
    # 1.23 N per rotor), i.e. a mass-normalised 0.44 s⁻¹ horizontally, the magnitude Faessler
    # et al. 2018 identified (0.3-0.6 s⁻¹). The Q4T's 15-inch rotors have a similar hover tip
    # speed (≈ 50 m/s), so the per-thrust coefficients carry over.
    rotor_drag_h_s_m: float = 1.19e-4 * 469.0 / 1.226
    rotor_drag_v_s_m: float = 2.32e-4 * 469.0 / 1.226
    # Parasitic (frame) drag, N/(m/s)²: RotorPy's Hummingbird (0.5e-2, 0.5e-2, 1e-2) scaled by
    # frontal area, (2 kg / 0.5 kg)^(2/3) ≈ 2.5.
    body_drag_n_s2_m2: tuple[float, float, float] = (0.0125, 0.0125, 0.025)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
                raise ControlSettingsError(f"QuadrotorParams.{f.name}: {value!r} is not finite")
        for name in ("mass_kg", "jx_kg_m2", "jy_kg_m2", "jz_kg_m2", "arm_length_m",
                     "max_thrust_per_motor_n", "yaw_torque_per_thrust_m"):
            if getattr(self, name) <= 0.0:
                raise ControlSettingsError(f"QuadrotorParams.{name} must be > 0")
        if not 0.0 <= self.min_thrust_per_motor_n < self.max_thrust_per_motor_n:
            raise ControlSettingsError("QuadrotorParams: need 0 <= min_thrust_per_motor_n < "
                                       "max_thrust_per_motor_n")
        if min(self.rotor_drag_h_s_m, self.rotor_drag_v_s_m, *self.body_drag_n_s2_m2) < 0.0:
            raise ControlSettingsError("QuadrotorParams: drag coefficients must be >= 0")
        if len(self.body_drag_n_s2_m2) != 3:
            raise ControlSettingsError("QuadrotorParams.body_drag_n_s2_m2: three values")
        if MOTORS * self.max_thrust_per_motor_n <= self.mass_kg * GRAVITY_M_S2:
            raise ControlSettingsError("QuadrotorParams: four motors at full thrust cannot "
                                       "lift mass_kg")

    @property
    def lever_m(self) -> float:
        """a: each motor's distance from the roll and pitch axes (quad X)."""
        return self.arm_length_m / math.sqrt(2.0)

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    def hover_input(self) -> np.ndarray:
        """u* of hover: (m g, 0, 0, 0)."""
        return np.array([self.hover_thrust_n, 0.0, 0.0, 0.0])

    def scaled(self, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> QuadrotorParams:
        """This quadrotor with the mass × mass_scale and every inertia × inertia_scale (the
        parametric uncertainty the closed-loop tests fly)."""
        if mass_scale <= 0.0 or inertia_scale <= 0.0:
            raise ControlSettingsError("mass_scale and inertia_scale must be > 0")
        return dataclasses.replace(
            self, mass_kg=self.mass_kg * mass_scale,
            jx_kg_m2=self.jx_kg_m2 * inertia_scale, jy_kg_m2=self.jy_kg_m2 * inertia_scale,
            jz_kg_m2=self.jz_kg_m2 * inertia_scale)

    def vector(self) -> np.ndarray:
        """The parameters in `_PARAM_NAMES` order: the `p` argument of the CasADi functions."""
        return np.array([self.mass_kg, self.jx_kg_m2, self.jy_kg_m2, self.jz_kg_m2,
                         self.rotor_drag_h_s_m, self.rotor_drag_v_s_m,
                         *self.body_drag_n_s2_m2])

    def mixer(self) -> np.ndarray:
        """M (4 × 4): (F, τ_φ, τ_θ, τ_ψ) = M (T₁, T₂, T₃, T₄), motors in PX4's quad-X order
        (module docstring)."""
        a, k = self.lever_m, self.yaw_torque_per_thrust_m
        x = np.array([a, -a, a, -a])  # 1 front-right, 2 rear-left, 3 front-left, 4 rear-right
        y = np.array([a, -a, -a, a])
        spin = np.array([1.0, 1.0, -1.0, -1.0])  # counter-clockwise rotors push the body +ψ
        return np.vstack([np.ones(MOTORS), -y, x, k * spin])

    def motor_thrusts(self, u: np.ndarray) -> np.ndarray:
        """T = M⁻¹ u: the motor thrusts (N) that realise the wrench u."""
        return np.asarray(np.linalg.solve(self.mixer(), np.asarray(u, dtype=float)))


_PARAM_NAMES = ("mass_kg", "jx_kg_m2", "jy_kg_m2", "jz_kg_m2", "rotor_drag_h_s_m",
                "rotor_drag_v_s_m", "body_drag_x", "body_drag_y", "body_drag_z")
_SMOOTH_SPEED_M_S = 0.1  # ε of the smoothed ‖v_b‖ in the parasitic drag


def rotation_body_to_ned_expr(phi: Any, theta: Any, psi: Any) -> Any:
    """R(φ, θ, ψ), body FRD -> NED, ZYX Euler angles (Beard & McLain 2012 Eq. 2.4-2.5)."""
    cphi, sphi, cth, sth, cpsi, spsi = (ca.cos(phi), ca.sin(phi), ca.cos(theta),
                                        ca.sin(theta), ca.cos(psi), ca.sin(psi))
    return ca.vertcat(
        ca.horzcat(cth * cpsi, sphi * sth * cpsi - cphi * spsi, cphi * sth * cpsi + sphi * spsi),
        ca.horzcat(cth * spsi, sphi * sth * spsi + cphi * cpsi, cphi * sth * spsi - sphi * cpsi),
        ca.horzcat(-sth, sphi * cth, cphi * cth),
    )


def _dynamics_expr(x: ca.SX, u: ca.SX, wind_ned: ca.SX, p: ca.SX) -> ca.SX:
    """ẋ = f(x, u, wind, params): Powers et al. 2015 Eq. 8-12 with the drag terms of the
    module docstring."""
    m, jx, jy, jz, k_h, k_v, c_x, c_y, c_z = (p[i] for i in range(len(_PARAM_NAMES)))
    phi, theta, psi = x[ROLL], x[PITCH], x[YAW]
    pp, qq, rr = x[P], x[Q], x[R]
    thrust = u[THRUST]
    rot = rotation_body_to_ned_expr(phi, theta, psi)
    v_air_b = ca.mtimes(rot.T, x[VN:VD + 1] - wind_ned)
    speed = ca.sqrt(ca.sumsqr(v_air_b) + _SMOOTH_SPEED_M_S**2)
    drag_b = -thrust * ca.vertcat(k_h * v_air_b[0], k_h * v_air_b[1], k_v * v_air_b[2]) - (
        speed * ca.vertcat(c_x * v_air_b[0], c_y * v_air_b[1], c_z * v_air_b[2]))
    force_b = ca.vertcat(0.0, 0.0, -thrust) + drag_b
    accel = ca.vertcat(0.0, 0.0, GRAVITY_M_S2) + ca.mtimes(rot, force_b) / m
    sphi, cphi, tth, cth = ca.sin(phi), ca.cos(phi), ca.tan(theta), ca.cos(theta)
    euler_dot = ca.vertcat(pp + (qq * sphi + rr * cphi) * tth,
                           qq * cphi - rr * sphi,
                           (qq * sphi + rr * cphi) / cth)
    # J ω̇ = τ − ω × J ω, J diagonal (a symmetric quad X)
    rates_dot = ca.vertcat((u[TAU_ROLL] - (jz - jy) * qq * rr) / jx,
                           (u[TAU_PITCH] - (jx - jz) * pp * rr) / jy,
                           (u[TAU_YAW] - (jy - jx) * pp * qq) / jz)
    return ca.vertcat(x[VN:VD + 1], accel, euler_dot, rates_dot)


def _symbols() -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    return (ca.SX.sym("x", STATE_SIZE), ca.SX.sym("u", INPUT_SIZE),
            ca.SX.sym("wind_ned", WIND_SIZE), ca.SX.sym("p", len(_PARAM_NAMES)))


@functools.cache
def dynamics_function() -> ca.Function:
    """f(x[12], u[4], wind_ned[3], p) -> ẋ[12]; built once."""
    x, u, wind, p = _symbols()
    return ca.Function("quadrotor", [x, u, wind, p], [_dynamics_expr(x, u, wind, p)],
                       ["x", "u", "wind_ned", "p"], ["xdot"])


@functools.cache
def jacobian_function() -> ca.Function:
    """(x, u, wind_ned, p) -> (∂f/∂x, ∂f/∂u, ∂f/∂wind): exact (algorithmic) derivatives."""
    x, u, wind, p = _symbols()
    f = _dynamics_expr(x, u, wind, p)
    return ca.Function("quadrotor_jac", [x, u, wind, p],
                       [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(f, wind)],
                       ["x", "u", "wind_ned", "p"], ["A", "B", "E"])


@functools.cache
def _rk4_function(substeps: int, lagged: bool) -> ca.Function:
    """One step of the plant: RK4 with the motor commands and the wind held. `lagged`: the
    state carries the four motor thrusts too, each following its command at 1/τ_m."""
    size = STATE_SIZE + MOTORS if lagged else STATE_SIZE
    z0, wind = ca.SX.sym("z", size), ca.SX.sym("wind_ned", WIND_SIZE)
    p = ca.SX.sym("p", len(_PARAM_NAMES))
    mix, motors_cmd = ca.SX.sym("mix", INPUT_SIZE, MOTORS), ca.SX.sym("t_cmd", MOTORS)
    tau_m, dt = ca.SX.sym("tau_m"), ca.SX.sym("dt")

    def f(z: ca.SX) -> ca.SX:
        if not lagged:
            return _dynamics_expr(z, ca.mtimes(mix, motors_cmd), wind, p)
        wrench = ca.mtimes(mix, z[STATE_SIZE:])
        return ca.vertcat(_dynamics_expr(z[:STATE_SIZE], wrench, wind, p),
                          (motors_cmd - z[STATE_SIZE:]) / tau_m)

    h = dt / substeps
    z = z0
    for _ in range(substeps):  # classical RK4
        k1 = f(z)
        k2 = f(z + h / 2 * k1)
        k3 = f(z + h / 2 * k2)
        k4 = f(z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("quadrotor_rk4", [z0, motors_cmd, wind, p, mix, tau_m, dt], [z])


class QuadrotorPlant:
    """The model as a simulated vehicle, for closed-loop tests:
    `step(x, u, wind_ned_m_s, dt_s) -> x⁺`. The commanded wrench u is allocated to the four
    motors (`QuadrotorParams.mixer`), each clipped to [0, T_max] as real motors are; with
    `motor_time_constant_s` > 0 each motor's thrust follows its command with that first-order
    lag (a state the plant keeps: `motor_thrusts_n`), which the controller's model does not
    have."""

    def __init__(self, params: QuadrotorParams | None = None, motor_time_constant_s: float = 0.0,
                 substeps: int = 2) -> None:
        if substeps < 1:
            raise ControlSettingsError("substeps must be >= 1")
        if not (math.isfinite(motor_time_constant_s) and motor_time_constant_s >= 0.0):
            raise ControlSettingsError("motor_time_constant_s must be >= 0")
        self.params = params or QuadrotorParams()
        self._p = self.params.vector()
        self._mix = self.params.mixer()
        self._mix_inv = np.linalg.inv(self._mix)
        self._tau = motor_time_constant_s
        self._step = _rk4_function(substeps, motor_time_constant_s > 0.0)
        self.motor_thrusts_n = np.full(MOTORS, self.params.hover_thrust_n / MOTORS)

    def reset_motors(self, thrusts_n: np.ndarray | None = None) -> None:
        """Set the motors' current thrusts (default: each a quarter of the hover thrust)."""
        self.motor_thrusts_n = (np.full(MOTORS, self.params.hover_thrust_n / MOTORS)
                                if thrusts_n is None else np.array(thrusts_n, dtype=float))

    def motor_commands(self, u: np.ndarray) -> np.ndarray:
        """The motor thrusts the wrench u asks for, clipped to what the motors can give."""
        return np.clip(self._mix_inv @ np.asarray(u, dtype=float), 0.0,
                       self.params.max_thrust_per_motor_n)

    def step(self, x: np.ndarray, u: np.ndarray, wind_ned_m_s: np.ndarray | None = None,
             dt_s: float = 0.02) -> np.ndarray:
        wind = np.zeros(WIND_SIZE) if wind_ned_m_s is None else wind_ned_m_s
        cmd = self.motor_commands(u)
        if self._tau > 0.0:
            z = np.concatenate([x, self.motor_thrusts_n])
            out = np.asarray(self._step(z, cmd, wind, self._p, self._mix, self._tau,
                                        dt_s)).ravel()
            self.motor_thrusts_n = out[STATE_SIZE:]
            return out[:STATE_SIZE]
        self.motor_thrusts_n = cmd
        return np.asarray(self._step(x, cmd, wind, self._p, self._mix, 1.0, dt_s)).ravel()
