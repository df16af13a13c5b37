"""The DiSAFA 4WS rover as the planners see it: its kinematics. Its dimensions, footprint and
limits are `companion.rover4ws.RoverGeometry` (one definition for the planners and the
controller), re-exported here.

Planning frame: the map's projected CRS (x east, y north, metres), heading `theta` counter-
clockwise from +x. Steering angles here are positive to the LEFT (counter-clockwise), on both
axles; `mission_io.rover4ws` counts them positive to the right (so delta_right = -delta_left).

Kinematics without slip (the bicycle model of the paper's Fig. 17, every wheel axis through one
instantaneous centre of rotation): the CoG moves with body velocity (u, w) and yaw rate r, the
front and rear axle centres at x = +a and x = -b, so that

    tan(delta_F) = (w + a r) / u,   tan(delta_R) = (w - b r) / u
    =>  w = u (b tan dF + a tan dR) / L,   r = u (tan dF - tan dR) / L,   L = a + b

(the geometry the SITL's plant documents too). The CoG's sideslip (crab angle) is
beta = atan(w / u), its path curvature kappa = r / V with V = u / cos(beta). Counter-phase
steering (dR = -dF, a = b) turns with beta = 0 and kappa = 2 tan(dF) / L: at 23 deg the radius is
L / (2 tan 23 deg) = 1.77 m. Parallel steering (dR = dF) crabs at beta = dF without turning.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.rover4ws import RoverGeometry

FloatArray = NDArray[np.float64]


def steer_kinematics(tan_front: FloatArray, tan_rear: FloatArray, geometry: RoverGeometry
                     ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per unit forward body speed u = 1: lateral speed w, path curvature kappa, sideslip beta
    for axle angles given by their tangents (positive left; module docstring)."""
    a, b = geometry.front_axle_m, geometry.rear_axle_m
    L = a + b
    w = (b * tan_front + a * tan_rear) / L
    r = (tan_front - tan_rear) / L
    beta = np.arctan(w)
    kappa = r * np.cos(beta)  # r / V with V = u / cos(beta), u = 1
    return w, kappa, beta


def counter_phase_steer_rad(kappa_1_m: FloatArray | float, geometry: RoverGeometry
                            ) -> FloatArray:
    """The axle angle (front; rear is its negative) that turns the CoG on curvature kappa
    without sideslip, for a = b (Eq. 26 of the paper with gamma = 0)."""
    return np.arctan(0.5 * geometry.wheelbase_m * np.asarray(kappa_1_m, float))


def wheel_speed_ratio(tan_front: FloatArray, tan_rear: FloatArray, geometry: RoverGeometry
                      ) -> FloatArray:
    """max over wheels of |wheel ground speed| / |u| (rigid body, no slip): what the fastest
    wheel does per unit forward body speed of the CoG."""
    w, _, _ = steer_kinematics(tan_front, tan_rear, geometry)
    r = (tan_front - tan_rear) / geometry.wheelbase_m
    pos = np.asarray(geometry.wheel_positions_m())
    # wheel ground velocity = (u - r y_i, w + r x_i) with u = 1
    vx = 1.0 - np.multiply.outer(r, pos[:, 1])
    vy = w[..., None] + np.multiply.outer(r, pos[:, 0])
    return np.asarray(np.sqrt(vx * vx + vy * vy).max(axis=-1), float)


__all__ = ["RoverGeometry", "counter_phase_steer_rad", "steer_kinematics", "wheel_speed_ratio"]
