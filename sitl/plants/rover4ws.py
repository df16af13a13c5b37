"""The DiSAFA four-wheel-steering UGV (Mammarella et al. 2022, §1 and §4.1): a planar plant with
tyre slip.

State ``x`` (`step` returns a numpy array, as the other plants do; it accepts any 12-float
sequence, and ``Rover4wsState(*x)`` names the fields), in this order::

    0 north_m          position on the local ground plane (NED north), CoG
    1 east_m           position on the local ground plane (NED east), CoG
    2 yaw_rad          heading, from north, clockwise seen from above; wrapped to [-pi, pi)
    3 vx_m_s           body-frame velocity of the CoG, forward
    4 vy_m_s           body-frame velocity of the CoG, to the right
    5 yaw_rate_rad_s   about the body z axis (down): positive turns right
    6 delta_front_rad  front axle "virtual centre" steering angle (actuator state)
    7 delta_rear_rad   rear axle "virtual centre" steering angle (actuator state)
    8..11 omega_fl/fr/rl/rr_rad_s  wheel angular speeds (motor states); positive rolls forward

Input ``u`` (a `Rover4wsInput`, any 6-float sequence is accepted)::

    0 delta_front_cmd_rad, 1 delta_rear_cmd_rad, 2..5 omega_fl/fr/rl/rr_cmd_rad_s

Conventions. Body axes are FRD (x forward, y right, z down) so that the pose lives in the
autopilot's NED frame. A steering angle is the rotation of a wheel's heading from body x towards
body y, on *both* axles (positive = wheel turned right, seen from above): parallel steering
delta_front = delta_rear is crab motion, counter-phase delta_rear = -delta_front the tightest
turn. The paper's Eq. 26 counts the rear angle the other way (with kappa = 0 it gives
delta_F = gamma, delta_R = -gamma for a crab), so delta_R(paper) = -delta_rear here.

Kinematics (no slip; the bicycle model of the paper's Fig. 17). Axle centres at x = +a and x = -b
from the CoG, wheelbase L = a + b. The instantaneous centre of rotation (ICR) lies at a lateral
distance y_ICR = L / (tan dF - tan dR) from the body's longitudinal axis and at
x_ICR = -(b tan dF + a tan dR) / (tan dF - tan dR). The CoG's side-slip gamma obeys
tan gamma = (b tan dF + a tan dR) / L and its path radius is R = y_ICR / cos gamma; the paper's
Eq. 26 is the inverse of these two relations (with kappa = 1/R).

Ackermann linkage on each axle (Jazar, "Vehicle Dynamics: Theory and Application", Springer,
ch. 7, kinematic steering condition cot d_o - cot d_i = w / l, and its four-wheel-steering form
with l the distance of the axle from the ICR's longitudinal position). The linkage is taken as
ideal for the current ICR, i.e. the left and right wheel axes of both axles pass through the ICR
set by the two virtual angles (the geometry the paper's Eq. 27-29 assume; docs/paper.md: "all wheel
axes through one ICR"). For a wheel at lateral position y_j (+w/2 right, -w/2 left)::

    tan d_ij = tan d_i / (1 - y_j (tan dF - tan dR) / L)

which is the Ackermann condition above with l = x_i - x_ICR, and has no singularity at
parallel steering. The +-23 deg limit applies to the virtual (axle) angle, so the inner wheel
turns a little more.

Dynamics. Planar rigid body (Rajamani 2012, "Vehicle Dynamics and Control", 2nd ed., ch. 2,
planar model): m (dvx/dt - r vy) = sum Fx, m (dvy/dt + r vx) = sum Fy, Iz dr/dt = sum Mz,
with the tyre forces at the four contact points plus, on a slope, gravity. The wheel speeds are
motor states (first-order lag toward the clipped command; the motor's speed loop is taken to
reject the tyre torque, so there is no wheel spin-up dynamics), the steering angles are slewed at
the steering rate toward the clipped command.

Tyre model. Longitudinal slip ratio (Wong, "Theory of Ground Vehicles", 4th ed. 2008, §1.3:
driving i = 1 - V/(omega r), braking i_s = 1 - omega r / V; one formula for both)::

    s = (omega R - u) / max(|u|, |omega R|, v_eps)

and lateral slip angle alpha = atan2(v_lat, |u|) (Pacejka, "Tire and Vehicle Dynamics", 3rd ed.
2012, ch. 1: tan alpha = -V_cy/|V_cx|; here alpha > 0 when the wheel centre slides to its right),
with u, v_lat the wheel-centre velocity along and across the wheel. Forces: linear in the slip,
Fx = Cx s, Fy = -Cy v_lat / max(|u|, |omega R|, v_eps) (~ -Cy tan alpha), then saturated on the
friction circle with Dugoff's function (Dugoff, Fancher & Segel 1970, SAE 700377; as in Rajamani
2012, ch. 13): lambda = mu Fz / (2 |F_lin|), f = lambda (2 - lambda) if lambda < 1 else 1,
F = f F_lin, so |F| -> mu Fz for large slip. Stiffnesses scale with the normal load Fz (static,
equal on the four wheels: no load transfer). Optional rolling resistance -f_rr Fz along the wheel.

Slope. With a terrain gradient (dh/dn, dh/de) the motion is still integrated in the horizontal
plane (a small-slope approximation: distances along a slope of angle theta are shortened by
cos theta, 3 % at 14 deg), with two slope effects: the normal load m g cos theta, and the
horizontal projection of gravity's along-slope component, F = -m g grad(h) / (1 + |grad(h)|^2)
(magnitude m g sin theta cos theta, pointing down the fall line).

Integration: a documented semi-implicit scheme, not RK4. The tyre forces are stiff at low speed:
per wheel they act as a damper Cx / v_ref on the slip velocity, so near standstill the body's
fastest time constant is m v_eps / (4 Cx) ~ 0.13 ms (eigenvalue ~ -8000 1/s at v_eps =
0.01 m/s), which would need RK4 steps below ~0.35 ms (|lambda dt| < 2.8). Each step is a
linearly implicit Euler step (Hairer & Wanner, "Solving ODEs II", ch. IV) in which the tyre
forces are linearised by their secant (frozen slip denominators and Dugoff factors):

1. actuators to the end of the step, exactly: slew for the steering, exp(-dt/tau) for the motors;
2. tyre slip denominators v_ref and Dugoff factors frozen at the start-of-step velocities, which
   makes every force linear in (vx, vy, r); Coriolis terms are linear too, with r frozen;
3. backward Euler on (vx, vy, r): (M + dt K) nu+ = M nu + dt f, a 3x3 solve (Cramer's rule).
   Where a tyre saturates (Dugoff lambda < 1) its frozen secant coefficient depends strongly on
   the velocities, and freezing it at the start understates a sliding tyre's force by
   1/(1 + a dt / v) (6 % in a locked-wheel stop from 1.5 m/s); there the solve is repeated
   with the coefficients at the last iterate (a Picard iteration towards the fully implicit
   step, `max_implicit_passes` solves at most, until the iterate moves < 1e-4). Each iterate is
   itself a damped implicit step, so the iteration cannot overshoot a stop. (Unsaturated, the
   braking-side slip denominator |u| also varies, by a relative dv/v per step on a force that
   is itself small: not iterated.)
4. the pose moves along the arc of constant body twist nu+ (the exact SE(2) exponential: chord
   direction at mid-step yaw, length v dt sinc(r dt / 2)), so a steady circle is exact.

Its fixed points are the model's exact steady states (the frozen coefficients equal the actual
ones there), it is unconditionally stable on the tyre dynamics, first order in the transients.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl.errors import PlantInputError, SettingsError

#: (dh/dnorth, dh/deast) of the ground at (north_m, east_m), e.g. `LocalTerrain.gradient`.
TerrainGradient = Callable[[float, float], tuple[float, float]]

Quad = tuple[float, float, float, float]
#: a state or input: a numpy array or any sequence of floats
Vector = Sequence[float] | np.ndarray
STANDARD_GRAVITY_M_S2 = 9.80665


class Rover4wsState(NamedTuple):
    """The plant state; the order is the one in the module docstring."""

    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    delta_front_rad: float = 0.0
    delta_rear_rad: float = 0.0
    omega_fl_rad_s: float = 0.0
    omega_fr_rad_s: float = 0.0
    omega_rl_rad_s: float = 0.0
    omega_rr_rad_s: float = 0.0


class Rover4wsInput(NamedTuple):
    """The plant input: axle steering commands and wheel speed commands (fl, fr, rl, rr)."""

    delta_front_cmd_rad: float = 0.0
    delta_rear_cmd_rad: float = 0.0
    omega_fl_cmd_rad_s: float = 0.0
    omega_fr_cmd_rad_s: float = 0.0
    omega_rl_cmd_rad_s: float = 0.0
    omega_rr_cmd_rad_s: float = 0.0


class WheelSlip(NamedTuple):
    """Per-wheel slip, each a (fl, fr, rl, rr) tuple.

    ratio: longitudinal slip ratio (omega R - u) / max(|u|, |omega R|, v_eps): > 0 when the
    wheel spins faster than it travels (driving), < 0 when it skids (braking), -1 locked.
    angle_rad: lateral slip angle atan2(v_lat, |u|), > 0 when the wheel slides to its right.
    (u, v_lat: the wheel centre's velocity along and across the wheel; v_eps the model's
    `slip_low_speed_m_s`.) The simulated autopilot publishes both, per wheel, as
    NAMED_VALUE_FLOAT SLIP_FL..SLIP_RR and SLIPA_FL..SLIPA_RR at 10 Hz.
    """

    ratio: Quad
    angle_rad: Quad

    def max_abs_ratio(self) -> float:
        return max(abs(s) for s in self.ratio)

    def max_abs_angle_rad(self) -> float:
        return max(abs(a) for a in self.angle_rad)


@dataclass(frozen=True)
class Rover4wsParams:
    """The DiSAFA 4WS UGV. Paper (§1, docs/paper.md): 1.5 m long, 1.0 m wide, front axle 0.75 m
    ahead of the CoG, +-23 deg steering, ~2 rad/s steering rate, ~8 rad/s wheel speed, one motor per
    wheel. The rest is not in the paper and is chosen here (marked "assumed").
    """

    length_m: float = 1.5
    #: lateral distance between the left and right wheel centres; the paper's 1.0 m width
    track_m: float = 1.0
    #: CoG to front axle (paper: 0.75 m)
    front_axle_m: float = 0.75
    #: CoG to rear axle; assumed symmetric (wheels at the body's corners: a + b = length)
    rear_axle_m: float = 0.75
    #: assumed: a 0.4 m wheel, which makes 8 rad/s = 1.6 m/s (5.8 km/h), a plausible
    #: in-row working speed
    wheel_radius_m: float = 0.2
    #: assumed: an electric field robot of this size with batteries for 8 h
    mass_kg: float = 150.0
    #: assumed: a uniform 1.5 x 1.0 m box, m (l^2 + w^2) / 12 = 40.6 kg m^2
    yaw_inertia_kg_m2: float = 40.6
    max_steer_rad: float = math.radians(23.0)
    max_steer_rate_rad_s: float = 2.0
    max_wheel_speed_rad_s: float = 8.0
    #: assumed: the wheel motors' speed loop as a first-order lag
    motor_time_constant_s: float = 0.1
    #: longitudinal slip stiffness / normal load (N per N per unit slip); assumed, a soft
    #: off-road tyre on soil (road tyres are ~15-20)
    long_stiffness_per_load: float = 8.0
    #: cornering stiffness / normal load (N per N per rad); assumed, as above
    cornering_stiffness_per_load: float = 6.0
    #: tyre-ground friction coefficient; assumed, grass / dry soil
    friction_coeff: float = 0.6
    #: rolling resistance coefficient (Wong 2008 gives ~0.05-0.1 for small tyres on soil); 0 by
    #: default so that wheel speeds on the ICR give zero slip on flat ground
    rolling_resistance_coeff: float = 0.0
    #: slip denominators never go below this speed (the tyre model's low-speed regularisation).
    #: Small, because a slip-velocity tyre is a damper, not a spring, at standstill: a rover
    #: parked on a slope of grade g creeps at about g v_eps / stiffness (~0.5 mm/s at 25 %)
    slip_low_speed_m_s: float = 0.01
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2
    dt_s: float = 0.01
    #: backward-Euler solves per step at most (module docstring, step 3); 1 = plain
    #: linearly implicit Euler
    max_implicit_passes: int = 3

    def __post_init__(self) -> None:
        positive = (
            "length_m", "track_m", "wheel_radius_m", "mass_kg", "yaw_inertia_kg_m2",
            "max_steer_rad", "max_steer_rate_rad_s", "max_wheel_speed_rad_s",
            "motor_time_constant_s", "long_stiffness_per_load", "cornering_stiffness_per_load",
            "friction_coeff", "slip_low_speed_m_s", "gravity_m_s2", "dt_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise SettingsError(f"Rover4wsParams.{name} must be finite and > 0, got {value!r}")
        for name in ("front_axle_m", "rear_axle_m", "rolling_resistance_coeff"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise SettingsError(f"Rover4wsParams.{name} must be finite and >= 0, got {value!r}")
        if not (isinstance(self.max_implicit_passes, int) and self.max_implicit_passes >= 1):
            raise SettingsError("Rover4wsParams.max_implicit_passes must be an int >= 1")
        if self.wheelbase_m <= 0.0:
            raise SettingsError("Rover4wsParams: front_axle_m + rear_axle_m must be > 0")
        if self.max_steer_rad >= math.pi / 2.0:
            raise SettingsError("Rover4wsParams.max_steer_rad must be below 90 deg")
        # The ICR must stay outside the track, or the Ackermann formula's denominator vanishes.
        if math.tan(self.max_steer_rad) * self.track_m >= self.wheelbase_m:
            raise SettingsError(
                "Rover4wsParams: tan(max_steer_rad) * track_m must be < wheelbase_m "
                "(the ICR would fall between the wheels)"
            )

    @property
    def wheelbase_m(self) -> float:
        return self.front_axle_m + self.rear_axle_m

    @property
    def max_ground_speed_m_s(self) -> float:
        return self.max_wheel_speed_rad_s * self.wheel_radius_m

    def wheel_positions_m(self) -> tuple[tuple[float, float], ...]:
        """Body-frame (x forward, y right) wheel centres, in the order fl, fr, rl, rr."""
        a, b, half = self.front_axle_m, self.rear_axle_m, 0.5 * self.track_m
        return ((a, -half), (a, half), (-b, -half), (-b, half))


def ackermann_wheel_angles(
    delta_front_rad: float, delta_rear_rad: float, params: Rover4wsParams
) -> Quad:
    """The four wheel angles (fl, fr, rl, rr) that an ideal Ackermann linkage on each axle gives
    for the axles' virtual angles: every wheel axis through the ICR (module docstring)."""
    tf = math.tan(delta_front_rad)
    tr = math.tan(delta_rear_rad)
    d = (tf - tr) / params.wheelbase_m
    half = 0.5 * params.track_m
    # left wheel at y = -w/2, right at +w/2 (Jazar ch. 7, 4WS Ackermann condition)
    return (
        math.atan(tf / (1.0 + half * d)),
        math.atan(tf / (1.0 - half * d)),
        math.atan(tr / (1.0 + half * d)),
        math.atan(tr / (1.0 - half * d)),
    )


def icr_wheel_speeds(
    v_m_s: float, delta_front_rad: float, delta_rear_rad: float, params: Rover4wsParams
) -> Quad:
    """Wheel speeds (rad/s; fl, fr, rl, rr) with no slip for the CoG speed `v_m_s` (signed:
    negative reverses) and the axle angles: each wheel rolls at its distance from the ICR times
    the yaw rate (paper Eq. 28-29: Omega_ij = v_ij / r_ij equal for all wheels). Not clipped to
    the motor limit. A test reference only: the companion keeps its own.
    """
    tf = math.tan(delta_front_rad)
    tr = math.tan(delta_rear_rad)
    wheelbase = params.wheelbase_m
    # CoG side-slip gamma: tan gamma = (b tan dF + a tan dR) / L (no lateral slip at either axle)
    tan_gamma = (params.rear_axle_m * tf + params.front_axle_m * tr) / wheelbase
    vx = v_m_s / math.sqrt(1.0 + tan_gamma * tan_gamma)
    vy = vx * tan_gamma
    r = vx * (tf - tr) / wheelbase
    angles = ackermann_wheel_angles(delta_front_rad, delta_rear_rad, params)
    speeds = []
    for (px, py), delta in zip(params.wheel_positions_m(), angles, strict=True):
        # wheel-centre velocity (rigid body), projected on the wheel's heading
        u = math.cos(delta) * (vx - r * py) + math.sin(delta) * (vy + r * px)
        speeds.append(u / params.wheel_radius_m)
    return (speeds[0], speeds[1], speeds[2], speeds[3])


def _floats(v: Vector, size: int, name: str) -> list[float]:
    values: list[float] = v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]
    if len(values) != size:
        raise PlantInputError(f"Rover4ws: {name} must have {size} elements, got {len(values)}")
    return values


def _wheel_slip(
    u: float, v_lat: float, rim: float, low_speed: float
) -> tuple[float, float]:
    denom = max(abs(u), abs(rim), low_speed)
    return (rim - u) / denom, math.atan2(v_lat, abs(u))


class Rover4ws:
    """The 4WS UGV plant: ``step(t, x, u) -> x_next`` at ``params.dt_s``.

    `terrain_gradient`, if given, is called once per step with the CoG's (north_m, east_m) and
    returns (dh/dnorth, dh/deast); without it the ground is flat and level.
    """

    def __init__(
        self,
        params: Rover4wsParams | None = None,
        terrain_gradient: TerrainGradient | None = None,
    ) -> None:
        self.params = params if params is not None else Rover4wsParams()
        self.terrain_gradient = terrain_gradient
        p = self.params
        self._dt = p.dt_s
        self._steer_step = p.max_steer_rate_rad_s * p.dt_s
        self._motor_keep = math.exp(-p.dt_s / p.motor_time_constant_s)
        self._inv_l = 1.0 / p.wheelbase_m
        # body-frame wheel centres (px, py), in the order fl, fr, rl, rr
        self._wheels = p.wheel_positions_m()
        self._fz_flat = p.mass_kg * p.gravity_m_s2 / 4.0
        self._passes = p.max_implicit_passes

    @property
    def dt_s(self) -> float:
        return self._dt

    def initial_state(
        self, north_m: float = 0.0, east_m: float = 0.0, yaw_rad: float = 0.0
    ) -> np.ndarray:
        """At rest, wheels straight, at the given pose."""
        return np.array(Rover4wsState(north_m, east_m, yaw_rad), dtype=float)

    def wheel_angles(self, delta_front_rad: float, delta_rear_rad: float) -> Quad:
        return ackermann_wheel_angles(delta_front_rad, delta_rear_rad, self.params)

    def icr_wheel_speeds(
        self, v_m_s: float, delta_front_rad: float, delta_rear_rad: float
    ) -> Quad:
        return icr_wheel_speeds(v_m_s, delta_front_rad, delta_rear_rad, self.params)

    def slip(self, x: Vector) -> WheelSlip:
        """Per-wheel longitudinal slip ratio and lateral slip angle of state `x`."""
        (_, _, _, vx, vy, r, df, dr, w_fl, w_fr, w_rl, w_rr) = _floats(x, 12, "x")
        p = self.params
        angles = ackermann_wheel_angles(df, dr, p)
        ratios: list[float] = []
        slip_angles: list[float] = []
        for (px, py), delta, omega in zip(
            self._wheels, angles, (w_fl, w_fr, w_rl, w_rr), strict=True
        ):
            c, s = math.cos(delta), math.sin(delta)
            wx = vx - r * py
            wy = vy + r * px
            ratio, angle = _wheel_slip(
                c * wx + s * wy, -s * wx + c * wy, omega * p.wheel_radius_m,
                p.slip_low_speed_m_s,
            )
            ratios.append(ratio)
            slip_angles.append(angle)
        return WheelSlip(
            (ratios[0], ratios[1], ratios[2], ratios[3]),
            (slip_angles[0], slip_angles[1], slip_angles[2], slip_angles[3]),
        )

    def _velocity_pass(
        self,
        vx: float, vy: float, r: float,
        lin_x: float, lin_y: float, lin_r: float,
        wheels: tuple[tuple[tuple[float, float], float, float], ...],
        tan_diff: float, fz: float, fgx: float, fgy: float,
    ) -> tuple[float, float, float, bool]:
        """One backward-Euler solve for (vx, vy, r) from (vx, vy, r), with the tyre and Coriolis
        coefficients frozen at (lin_x, lin_y, lin_r). Also says whether a tyre was saturated
        there, where the frozen coefficients depend strongly on the velocities."""
        p = self.params
        dt = self._dt
        m = p.mass_kg
        # tyre forces, linear in nu = (vx, vy, r) with frozen coefficients
        cx = p.long_stiffness_per_load * fz
        cy = p.cornering_stiffness_per_load * fz
        half_mu_fz = 0.5 * p.friction_coeff * fz
        frr_fz = p.rolling_resistance_coeff * fz
        veps = p.slip_low_speed_m_s
        radius = p.wheel_radius_m
        dlat = tan_diff * self._inv_l
        nonlinear = False
        # K = sum over wheels of kx gu gu^T + ky gl gl^T (symmetric), f = sum kx rim gu
        k11 = k12 = k13 = k22 = k23 = k33 = 0.0
        f1 = f2 = f3 = 0.0
        for (px, py), t_axle, omega in wheels:
            tw = t_axle / (1.0 - py * dlat)  # Ackermann, module docstring
            c = 1.0 / math.sqrt(1.0 + tw * tw)
            s = tw * c
            # rows of d(u, v_lat)/d(vx, vy, r) for this wheel
            g3 = s * px - c * py
            h3 = c * px + s * py
            uu = c * lin_x + s * lin_y + g3 * lin_r
            vl = -s * lin_x + c * lin_y + h3 * lin_r
            rim = omega * radius
            au = uu if uu >= 0.0 else -uu
            ar = rim if rim >= 0.0 else -rim
            vref = au if au > ar else ar
            if vref < veps:
                vref = veps
            fx = cx * (rim - uu) / vref
            fy = cy * vl / vref  # magnitude only: the sign is in the -ky gl term below
            fmag2 = fx * fx + fy * fy
            # Dugoff saturation factor (Rajamani 2012 ch. 13), frozen for the step
            # lambda = mu Fz / (2 |F_lin|) < 1  <=>  |F_lin|^2 > (mu Fz / 2)^2
            if fmag2 > half_mu_fz * half_mu_fz:
                lam = half_mu_fz / math.sqrt(fmag2)
                sat = lam * (2.0 - lam)
                nonlinear = True
            else:
                sat = 1.0
            kx = sat * cx / vref
            ky = sat * cy / vref
            # rolling resistance -f Fz u / max(|u|, v_eps), as a damper on u
            kxx = kx + frr_fz / (au if au > veps else veps) if frr_fz != 0.0 else kx
            k11 += kxx * c * c + ky * s * s
            k12 += kxx * c * s - ky * s * c
            k13 += kxx * c * g3 - ky * s * h3
            k22 += kxx * s * s + ky * c * c
            k23 += kxx * s * g3 + ky * c * h3
            k33 += kxx * g3 * g3 + ky * h3 * h3
            kr = kx * rim
            f1 += kr * c
            f2 += kr * s
            f3 += kr * g3

        # backward Euler on nu: (M + dt K + dt C(r)) nu+ = M nu + dt (f + F_gravity)
        iz = p.yaw_inertia_kg_m2
        mr = m * lin_r * dt
        a11 = m + dt * k11
        a12 = dt * k12 - mr
        a13 = dt * k13
        a21 = dt * k12 + mr
        a22 = m + dt * k22
        a23 = dt * k23
        a31 = dt * k13
        a32 = dt * k23
        a33 = iz + dt * k33
        b1 = m * vx + dt * (f1 + fgx)
        b2 = m * vy + dt * (f2 + fgy)
        b3 = iz * r + dt * f3
        # Cramer's rule: cofactors of the first row and the determinant
        m11 = a22 * a33 - a23 * a32
        m12 = a21 * a33 - a23 * a31
        m13 = a21 * a32 - a22 * a31
        inv_det = 1.0 / (a11 * m11 - a12 * m12 + a13 * m13)
        vx_n = (
            b1 * m11 - a12 * (b2 * a33 - a23 * b3) + a13 * (b2 * a32 - a22 * b3)
        ) * inv_det
        vy_n = (
            a11 * (b2 * a33 - a23 * b3) - b1 * m12 + a13 * (a21 * b3 - b2 * a31)
        ) * inv_det
        r_n = (
            a11 * (a22 * b3 - b2 * a32) - a12 * (a21 * b3 - b2 * a31) + b1 * m13
        ) * inv_det
        return vx_n, vy_n, r_n, nonlinear

    def step(
        self, t: float, x: Vector, u: Vector, wind_ned_m_s: Vector | None = None
    ) -> np.ndarray:
        """State after one step of `params.dt_s` from state x under input u, held.

        Time-invariant (`t` is not used). `wind_ned_m_s` is accepted for the plants' common
        signature and ignored: drag at <= 1.6 m/s is negligible next to the tyre forces.
        """
        # plain floats: numpy scalars would make this arithmetic ~3x slower
        (n, e, yaw, vx, vy, r, df, dr, w_fl, w_fr, w_rl, w_rr) = _floats(x, 12, "x")
        (dfc, drc, c_fl, c_fr, c_rl, c_rr) = _floats(u, 6, "u")
        check = (
            dfc + drc + c_fl + c_fr + c_rl + c_rr + n + e + yaw + vx + vy + r + df + dr
            + w_fl + w_fr + w_rl + w_rr
        )
        if check - check != 0.0:  # NaN or infinite somewhere: fail loudly, not silently
            raise PlantInputError(f"Rover4ws.step: non-finite state or input: x={x!r} u={u!r}")
        p = self.params
        dt = self._dt

        # 1. actuators, exactly to the end of the step
        lim = p.max_steer_rad
        ds = self._steer_step
        dfc = lim if dfc > lim else (-lim if dfc < -lim else dfc)
        drc = lim if drc > lim else (-lim if drc < -lim else drc)
        move = dfc - df
        df += ds if move > ds else (-ds if move < -ds else move)
        move = drc - dr
        dr += ds if move > ds else (-ds if move < -ds else move)
        wl = p.max_wheel_speed_rad_s
        keep = self._motor_keep
        c_fl = wl if c_fl > wl else (-wl if c_fl < -wl else c_fl)
        c_fr = wl if c_fr > wl else (-wl if c_fr < -wl else c_fr)
        c_rl = wl if c_rl > wl else (-wl if c_rl < -wl else c_rl)
        c_rr = wl if c_rr > wl else (-wl if c_rr < -wl else c_rr)
        w_fl = c_fl + (w_fl - c_fl) * keep
        w_fr = c_fr + (w_fr - c_fr) * keep
        w_rl = c_rl + (w_rl - c_rl) * keep
        w_rr = c_rr + (w_rr - c_rr) * keep

        # slope: normal load and the horizontal projection of along-slope gravity
        m = p.mass_kg
        cos_yaw = math.cos(yaw)
        sin_yaw = math.sin(yaw)
        if self.terrain_gradient is None:
            fz = self._fz_flat
            fgx = fgy = 0.0
        else:
            gn, ge = self.terrain_gradient(n, e)
            s2 = 1.0 + gn * gn + ge * ge
            fz = self._fz_flat / math.sqrt(s2)
            k = -m * p.gravity_m_s2 / s2
            fgx = k * (gn * cos_yaw + ge * sin_yaw)
            fgy = k * (-gn * sin_yaw + ge * cos_yaw)

        # 2.-3. backward Euler on the body velocities, coefficients frozen at a linearisation
        # point: the start of the step, then (if a tyre saturates) the last iterate: a Picard
        # iteration towards the fully implicit step
        tf = math.tan(df)
        tr = math.tan(dr)
        wheels = (
            (self._wheels[0], tf, w_fl),
            (self._wheels[1], tf, w_fr),
            (self._wheels[2], tr, w_rl),
            (self._wheels[3], tr, w_rr),
        )
        lin_x, lin_y, lin_r = vx, vy, r
        for _ in range(self._passes):
            vx_n, vy_n, r_n, nonlinear = self._velocity_pass(
                vx, vy, r, lin_x, lin_y, lin_r, wheels, tf - tr, fz, fgx, fgy
            )
            if not nonlinear:
                break
            change = abs(vx_n - lin_x) + abs(vy_n - lin_y) + abs(r_n - lin_r)
            lin_x, lin_y, lin_r = vx_n, vy_n, r_n
            if change < 1e-4:  # m/s and rad/s: the frozen coefficients barely moved
                break

        # 4. pose along the arc of constant twist (exact SE(2) exponential)
        half_turn = 0.5 * r_n * dt
        if -1e-4 < half_turn < 1e-4:
            chord = dt * (1.0 - half_turn * half_turn / 6.0)
        else:
            chord = dt * math.sin(half_turn) / half_turn
        if half_turn != 0.0:
            mid = yaw + half_turn
            cos_mid = math.cos(mid)
            sin_mid = math.sin(mid)
        else:
            cos_mid, sin_mid = cos_yaw, sin_yaw
        n += (vx_n * cos_mid - vy_n * sin_mid) * chord
        e += (vx_n * sin_mid + vy_n * cos_mid) * chord
        yaw = (yaw + 2.0 * half_turn + math.pi) % (2.0 * math.pi) - math.pi
        return np.array((n, e, yaw, vx_n, vy_n, r_n, df, dr, w_fl, w_fr, w_rl, w_rr))
