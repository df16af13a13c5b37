"""The 4WS rover's geometry and no-slip kinematics, as the companion's controller models them.

Frame and signs (the planner's, so that its reference needs no conversion): a right-handed
planar frame (x east, y north of one origin), heading ``theta`` counter-clockwise from +x;
body axes x forward, y **left**; yaw rate and steering angles positive counter-clockwise
(**left**) on both axles. `mission_io.rover4ws` counts steering positive to the right: the
command message negates it (`companion.control.rover_command`).

Geometry: `companion.rover4ws.RoverGeometry`, the one definition the planners use too
(re-exported here): CoG to front axle a = 0.75 m (paper); to the rear axle b = 0.75 m and track
1.0 m (assumed); wheel radius 0.2 m (assumed); limits +-23 deg, 2 rad/s steering rate, 8 rad/s
wheel speed (paper).

Kinematics without slip (every wheel rolls along its heading, every wheel axis through one
instantaneous centre of rotation, ICR). The axle angles (dF, dR) leave one degree of freedom:
the front and rear axle centres (x = +a, x = -b) must move along their wheels, i.e.
(-sin d, cos d) . (vx, vy + x r) = 0 at both, whose solution is the twist

    xi = (vx, vy, r) ∝ (L cos dF cos dR,  a cos dF sin dR + b sin dF cos dR,  sin(dF - dR))

(the cross product of the two constraint rows; L = a + b). Its first component never vanishes
for |d| < 90 deg, so there is no singularity at parallel steering (ICR at infinity), and it
gives the paper's Eq. 26 back: sideslip tan(gamma) = vy / vx = (a tan dR + b tan dF) / L and
curvature kappa = r / V (V the CoG speed, signed), hence tan dF = (a kappa + sin gamma) / cos gamma,
tan dR = (sin gamma - b kappa) / cos gamma. The paper writes the second as (b kappa - sin gamma)
/ cos gamma because it counts the rear angle the other way (with kappa = 0 it gives
dF = gamma, dR = -gamma for a crab); here both axles count the same way.

Each wheel ij at (x_i, y_j) then moves, per unit CoG speed, with w_ij = (vx - kappa y_j,
vy + kappa x_i); an ideal Ackermann linkage points it along w_ij (tan d_ij = tan d_i /
(1 - y_j (tan dF - tan dR) / L): Jazar, "Vehicle Dynamics: Theory and Application", Springer
2008, ch. 7, the four-wheel-steering kinematic condition), and its rim speed is
rho_ij = |w_ij| times the CoG speed — the paper's Omega_ij = v_ij / r_ij (Eq. 28-29) equal for
all wheels, written per unit CoG speed (r_ij / r_CoG) so that it stays finite when the ICR is
at infinity. A wheel heading is folded into (-90, 90] deg: if the ICR lies between a left and a
right wheel (impossible within +-23 deg on this body, where |ICR| >= L / (2 tan 23 deg) = 1.77 m
> track / 2), the wheels on its inner side roll backwards (rho < 0), and a wheel exactly at the
ICR turns on the spot (rho = 0).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from companion.rover4ws import RoverGeometry

Quad = tuple[float, float, float, float]
WHEELS = ("fl", "fr", "rl", "rr")


class AxleMotion(NamedTuple):
    """The no-slip motion the axle angles allow, per unit CoG speed (module docstring)."""

    vx: float  # body-x velocity of the CoG per unit CoG speed (> 0)
    vy: float  # body-y (left) velocity per unit CoG speed
    curvature_1_m: float  # kappa = yaw rate / CoG speed (signed speed)
    sideslip_rad: float  # gamma = atan2(vy, vx)
    wheel_angles_rad: Quad  # fl, fr, rl, rr headings, folded into (-90, 90] deg
    rim_factors: Quad  # rho_ij: a wheel's rim speed per unit CoG speed (< 0: rolls backwards)

    @property
    def parallel(self) -> bool:
        """Both axles at the same angle: pure translation (a crab, or straight ahead)."""
        return self.curvature_1_m == 0.0


def axle_motion(delta_front_rad: float, delta_rear_rad: float,
                geometry: RoverGeometry) -> AxleMotion:
    """The twist and per-wheel headings and rim factors of the axle angles (+ left)."""
    cf, sf = math.cos(delta_front_rad), math.sin(delta_front_rad)
    cr, sr = math.cos(delta_rear_rad), math.sin(delta_rear_rad)
    a, b = geometry.front_axle_m, geometry.rear_axle_m
    xi_x = (a + b) * cf * cr
    xi_y = a * cf * sr + b * sf * cr
    xi_r = math.sin(delta_front_rad - delta_rear_rad)
    norm = math.hypot(xi_x, xi_y)
    vx, vy, kappa = xi_x / norm, xi_y / norm, xi_r / norm
    angles: list[float] = []
    rims: list[float] = []
    for px, py in geometry.wheel_positions_m():
        wx, wy = vx - kappa * py, vy + kappa * px
        speed = math.hypot(wx, wy)
        if speed < 1e-12:  # the wheel is at the ICR: it turns on the spot
            angles.append(math.atan2(xi_y, xi_x))
            rims.append(0.0)
        elif wx > 0.0:
            angles.append(math.atan(wy / wx))
            rims.append(speed)
        elif wx < 0.0:  # the ICR between the wheels: this one rolls backwards
            angles.append(math.atan(wy / wx))
            rims.append(-speed)
        else:  # exactly sideways: heading +90 deg, rolling forwards or backwards along it
            angles.append(math.pi / 2.0)
            rims.append(wy)
    return AxleMotion(vx, vy, kappa, math.atan2(vy, vx), (angles[0], angles[1], angles[2],
                      angles[3]), (rims[0], rims[1], rims[2], rims[3]))


def axle_curvature_1_m(delta_front_rad: float, delta_rear_rad: float,
                       geometry: RoverGeometry) -> float:
    """kappa of the axle angles alone (`axle_motion(...).curvature_1_m`, without the wheels)."""
    cf, sf = math.cos(delta_front_rad), math.sin(delta_front_rad)
    cr, sr = math.cos(delta_rear_rad), math.sin(delta_rear_rad)
    a, b = geometry.front_axle_m, geometry.rear_axle_m
    return math.sin(delta_front_rad - delta_rear_rad) / math.hypot((a + b) * cf * cr,
                                                                   a * cf * sr + b * sf * cr)


#: an ICR this far away is a straight line (parallel axles) for every purpose here
ICR_AT_INFINITY_M = 1e9


def icr_m(delta_front_rad: float, delta_rear_rad: float,
          geometry: RoverGeometry) -> tuple[float, float] | None:
    """The ICR in body axes (x forward, y left), or None when the axles are parallel — or so
    nearly parallel that the ICR is more than `ICR_AT_INFINITY_M` away, where its coordinates
    would overflow into inf/nan for no difference to any wheel."""
    tf, tr = math.tan(delta_front_rad), math.tan(delta_rear_rad)
    a, b = geometry.front_axle_m, geometry.rear_axle_m
    if abs(tf - tr) * ICR_AT_INFINITY_M <= a + b:
        return None
    y = (a + b) / (tf - tr)
    return (-(a * tr + b * tf) / (tf - tr), y)


def axle_angles(sideslip_rad: float, curvature_1_m: float,
                geometry: RoverGeometry) -> tuple[float, float]:
    """Paper Eq. 26, both axles counted positive left (module docstring): the axle angles
    that move the CoG at sideslip gamma on a path of curvature kappa."""
    c, s = math.cos(sideslip_rad), math.sin(sideslip_rad)
    k = curvature_1_m
    return (math.atan((geometry.front_axle_m * k + s) / c),
            math.atan((s - geometry.rear_axle_m * k) / c))


def axle_tangents(sideslip_rad: float, curvature_1_m: float,
                  geometry: RoverGeometry) -> tuple[float, float]:
    """tan of `axle_angles` (the steering allocation works in these)."""
    c, s = math.cos(sideslip_rad), math.sin(sideslip_rad)
    k = curvature_1_m
    return (geometry.front_axle_m * k + s) / c, (s - geometry.rear_axle_m * k) / c


def icr_rim_speeds_m_s(speed_m_s: float, delta_front_rad: float, delta_rear_rad: float,
                       geometry: RoverGeometry) -> Quad:
    """The slip-free rim speeds (fl, fr, rl, rr) for the signed CoG speed: Omega_ij r_ij
    with the same Omega for every wheel (paper Eq. 28-29), not limited."""
    rho = axle_motion(delta_front_rad, delta_rear_rad, geometry).rim_factors
    return (speed_m_s * rho[0], speed_m_s * rho[1], speed_m_s * rho[2], speed_m_s * rho[3])


class WheelSlip(NamedTuple):
    """Per-wheel slip (fl, fr, rl, rr) of a body twist against the wheels' rim speeds.

    ratio: (v_rim - u) / max(|u|, |v_rim|, low_speed), u the wheel centre's velocity along the
    wheel (Wong, "Theory of Ground Vehicles", 4th ed. 2008, §1.3: driving and braking slip in
    one formula; the simulator's definition). lateral_m_s: the wheel centre's velocity across
    the wheel (+ left)."""

    ratio: Quad
    lateral_m_s: Quad

    def max_abs_ratio(self) -> float:
        return max(abs(v) for v in self.ratio)


def wheel_slip(vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float, delta_front_rad: float,
               delta_rear_rad: float, rim_speeds_m_s: Quad | tuple[float, ...] | np.ndarray,
               geometry: RoverGeometry, low_speed_m_s: float = 0.01) -> WheelSlip:
    """Slip of each wheel when the body moves with the twist (vx, vy, r) (body axes, + left)
    and the wheels, at the Ackermann headings of the axle angles, roll at `rim_speeds_m_s`."""
    angles = axle_motion(delta_front_rad, delta_rear_rad, geometry).wheel_angles_rad
    ratios: list[float] = []
    lateral: list[float] = []
    for (px, py), delta, rim in zip(geometry.wheel_positions_m(), angles, rim_speeds_m_s,
                                    strict=True):
        wx, wy = vx_m_s - yaw_rate_rad_s * py, vy_m_s + yaw_rate_rad_s * px
        c, s = math.cos(delta), math.sin(delta)
        u = c * wx + s * wy
        rim = float(rim)
        ratios.append((rim - u) / max(abs(u), abs(rim), low_speed_m_s))
        lateral.append(-s * wx + c * wy)
    return WheelSlip((ratios[0], ratios[1], ratios[2], ratios[3]),
                     (lateral[0], lateral[1], lateral[2], lateral[3]))


def fitted_twist(delta_front_rad: float, delta_rear_rad: float,
                 rim_speeds_m_s: Quad | tuple[float, ...] | np.ndarray, geometry: RoverGeometry,
                 lateral_weight: float = 0.75) -> tuple[float, float, float]:
    """The body twist (vx, vy, r) that wheels rolling at `rim_speeds_m_s` give when they do
    not agree: the least-squares "sensed forward solution" of Muir & Neuman ("Kinematic
    modeling of wheeled mobile robots", J. Robotic Systems 4(2), 1987) over every wheel's
    along-wheel (weight 1) and across-wheel (`lateral_weight`) velocity equations, i.e. the
    force balance of linear tyres with equal loads, massless (a quasi-static slip model).
    Speeds that agree (rim_ij = V rho_ij) give the slip-free twist exactly."""
    angles = axle_motion(delta_front_rad, delta_rear_rad, geometry).wheel_angles_rad
    rows: list[tuple[float, float, float]] = []
    rhs: list[float] = []
    wl = math.sqrt(lateral_weight)
    for (px, py), delta, rim in zip(geometry.wheel_positions_m(), angles, rim_speeds_m_s,
                                    strict=True):
        c, s = math.cos(delta), math.sin(delta)
        # along: c (vx - r py) + s (vy + r px); across: -s (vx - r py) + c (vy + r px)
        rows.append((c, s, s * px - c * py))
        rhs.append(float(rim))
        rows.append((-s * wl, c * wl, (c * px + s * py) * wl))
        rhs.append(0.0)
    sol, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    return float(sol[0]), float(sol[1]), float(sol[2])
