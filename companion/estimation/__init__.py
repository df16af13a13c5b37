"""State estimation on the companion from what the autopilot streams: the wind (so that the
flying wing's controller gets velocities relative to the air) and the 12-state of
`companion.control.flying_wing` from ODOMETRY."""

from companion.estimation.state import FlyingWingStateBuilder, euler_from_quaternion
from companion.estimation.wind import WindEstimate, WindEstimator, WindEstimatorSettings

__all__ = [
    "FlyingWingStateBuilder",
    "WindEstimate",
    "WindEstimator",
    "WindEstimatorSettings",
    "euler_from_quaternion",
]
