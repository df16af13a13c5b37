"""The flying wing's 12-state (`companion.control.flying_wing`) from one ODOMETRY.

ODOMETRY (common.xml) as the SITL and PX4 send it: position in MAV_FRAME_LOCAL_NED (metres
north/east/down of the local origin), attitude quaternion (w, x, y, z) body -> NED, velocity
and body rates in MAV_FRAME_BODY_FRD. The controller's altitude is metres above mean sea
level: the local origin's altitude is found from HOME_POSITION (its AMSL altitude and its own
local position), so altitude = home_amsl + (home_down - down), whatever the origin is (PX4's
EKF origin need not be home).

The state keeps the velocities relative to the GROUND; `air_relative` subtracts a wind
estimate (NED) rotated into the body, which is what the controller takes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.errors import EstimationError

_FRAME_LOCAL_NED = 1  # MAV_FRAME_LOCAL_NED
_FRAME_BODY_FRD = 12  # MAV_FRAME_BODY_FRD


def rotation_body_to_ned(qw: float, qx: float, qy: float, qz: float) -> tuple[float, ...]:
    """The rotation matrix of a unit quaternion (body -> NED), row-major r11..r33
    (B. L. Stevens, F. L. Lewis, *Aircraft Control and Simulation*, 2nd ed., Eq. 1.8-16)."""
    return (
        1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
        2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
        2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy),
    )


def euler_from_quaternion(qw: float, qx: float, qy: float,
                          qz: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, ZYX Euler angles of a body -> NED quaternion."""
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = math.asin(min(max(2 * (qw * qy - qz * qx), -1.0), 1.0))
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


@dataclass(frozen=True, slots=True)
class FlyingWingState:
    """One state: the 12-vector (ground-relative velocities), and what the wind estimator and
    guidance need beside it."""

    time_s: float
    x: np.ndarray  # (12,) companion.control.flying_wing order, velocities over the ground
    rotation: tuple[float, ...]  # body -> NED, row-major
    velocity_ned_m_s: tuple[float, float, float]

    @property
    def course_rad(self) -> float:
        """The ground track's direction (clockwise from north); NaN when not moving."""
        vn, ve, _ = self.velocity_ned_m_s
        return math.atan2(ve, vn) if math.hypot(vn, ve) > 0.5 else math.nan

    @property
    def body_y_ned(self) -> tuple[float, float, float]:
        r = self.rotation
        return (r[1], r[4], r[7])

    def air_relative(self, wind_ned_m_s: tuple[float, float, float]) -> np.ndarray:
        """The controller's state: body velocities minus the wind in body axes (Rᵀ w)."""
        r = self.rotation
        wn, we, wd = wind_ned_m_s
        out = self.x.copy()
        out[3] -= r[0] * wn + r[3] * we + r[6] * wd
        out[4] -= r[1] * wn + r[4] * we + r[7] * wd
        out[5] -= r[2] * wn + r[5] * we + r[8] * wd
        return out


class FlyingWingStateBuilder:
    """ODOMETRY -> `FlyingWingState`, given where home is (HOME_POSITION)."""

    def __init__(self, home_amsl_m: float, home_ned_m: tuple[float, float, float]) -> None:
        if not (math.isfinite(home_amsl_m) and all(math.isfinite(v) for v in home_ned_m)):
            raise EstimationError("home must be finite")
        self.home_amsl_m = home_amsl_m
        self.home_ned_m = home_ned_m

    def build(self, time_usec: int, frame_id: int, child_frame_id: int,
              position_m: tuple[float, float, float],
              quaternion: tuple[float, float, float, float],
              velocity_m_s: tuple[float, float, float],
              rates_rad_s: tuple[float, float, float]) -> FlyingWingState:
        if frame_id != _FRAME_LOCAL_NED or child_frame_id != _FRAME_BODY_FRD:
            raise EstimationError(f"ODOMETRY in frames {frame_id}/{child_frame_id}: expected "
                                  "MAV_FRAME_LOCAL_NED / MAV_FRAME_BODY_FRD")
        qw, qx, qy, qz = quaternion
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not (math.isfinite(norm) and norm > 1e-6):
            raise EstimationError("ODOMETRY: the attitude quaternion is not a rotation")
        qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
        r = rotation_body_to_ned(qw, qx, qy, qz)
        roll, pitch, yaw = euler_from_quaternion(qw, qx, qy, qz)
        u, v, w = velocity_m_s
        north, east, down = position_m
        x = np.array((north, east, self.home_amsl_m + (self.home_ned_m[2] - down), u, v, w,
                      roll, pitch, yaw, *rates_rad_s), dtype=float)
        if not np.all(np.isfinite(x)):
            raise EstimationError("ODOMETRY: a non-finite value")
        vel = (r[0] * u + r[1] * v + r[2] * w, r[3] * u + r[4] * v + r[5] * w,
               r[6] * u + r[7] * v + r[8] * w)
        return FlyingWingState(time_usec / 1e6, x, r, vel)
