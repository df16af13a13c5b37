"""The 4WS rover's actuator interface over MAVLink, written down once for both sides.

The companion drives the DiSAFA four-wheel-steering rover (docs/paper.md) with per-axle steering
angles and per-wheel speeds, sent as SET_ACTUATOR_CONTROL_TARGET (common.xml, id 139),
group_mlx 0, controls[0..7] normalised to [-1, 1]:

    index  meaning                                  full scale
    0      front axle steering angle, + = right     STEER_FULL_SCALE_RAD (23 deg)
    1      rear axle steering angle, + = right      STEER_FULL_SCALE_RAD
    2..5   wheel speed fl, fr, rl, rr, + = forward  WHEEL_FULL_SCALE_RAD_S (8 rad/s)
    6, 7   unused (0)

Axle angles are the "virtual centre wheel" angles of each Ackermann axle. Both are positive to
the right, so equal angles crab and opposite angles turn (the paper's Eq. 26 counts the rear
angle the other way: delta_R(paper) = -delta_R(here)). The SITL feeds back the measured state in
ACTUATOR_OUTPUT_STATUS (same order and scaling), WHEEL_DISTANCE (fl, fr, rl, rr in metres) and
ODOMETRY.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

STEER_FULL_SCALE_RAD = math.radians(23.0)
WHEEL_FULL_SCALE_RAD_S = 8.0


def _clip(value: float) -> float:
    return -1.0 if value < -1.0 else 1.0 if value > 1.0 else value


@dataclass(frozen=True, slots=True)
class Rover4wsCommand:
    """Axle steering angles (rad, + right) and wheel speeds (rad/s, + forward)."""

    delta_front_rad: float
    delta_rear_rad: float
    omega_fl_rad_s: float
    omega_fr_rad_s: float
    omega_rl_rad_s: float
    omega_rr_rad_s: float

    def to_controls(self) -> list[float]:
        """The 8 normalised controls of SET_ACTUATOR_CONTROL_TARGET (clipped to [-1, 1])."""
        s, w = STEER_FULL_SCALE_RAD, WHEEL_FULL_SCALE_RAD_S
        return [_clip(self.delta_front_rad / s), _clip(self.delta_rear_rad / s),
                _clip(self.omega_fl_rad_s / w), _clip(self.omega_fr_rad_s / w),
                _clip(self.omega_rl_rad_s / w), _clip(self.omega_rr_rad_s / w), 0.0, 0.0]

    @classmethod
    def from_controls(cls, controls: list[float] | tuple[float, ...]) -> Rover4wsCommand:
        """Inverse of `to_controls`; NaN (MAVSDK sends NaN as 0, others may not) becomes 0."""
        c = [0.0 if not math.isfinite(v) else _clip(v) for v in list(controls)[:6]]
        c += [0.0] * (6 - len(c))
        s, w = STEER_FULL_SCALE_RAD, WHEEL_FULL_SCALE_RAD_S
        return cls(c[0] * s, c[1] * s, c[2] * w, c[3] * w, c[4] * w, c[5] * w)
