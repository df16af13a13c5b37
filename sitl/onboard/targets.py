"""What the simulated autopilot's mode logic asks of its onboard controllers.

The autopilot endpoint (`sitl.autopilot`) turns modes, mission items and offboard setpoints into
one `NavTarget` per control tick; the vehicle's onboard controller (`sitl.onboard.plane`,
`.copter`, `.rover`) turns the target and the plant state into the plant input `u`. This is the
SITL's own stand-in for ArduPilot/PX4's flight code: simple, robust, not the companion's.

Positions are local NED metres about the vehicle's home (`down` negative above home); speeds
m/s; angles rad. `None` means "the vehicle's default" (cruise speed, current yaw, ...).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

Vector3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class FlyTo:
    """Go to `target_ned_m`. With `origin_ned_m` (the previous waypoint) track the leg from it
    (plane: L1 on the line; copter/rover: cross-track correction); else head straight there."""

    target_ned_m: Vector3
    origin_ned_m: Vector3 | None = None
    speed_m_s: float | None = None


@dataclass(frozen=True, slots=True)
class Loiter:
    """Circle `center_ned_m` at `radius_m` (plane), hold at the centre (copter, rover)."""

    center_ned_m: Vector3
    radius_m: float = 60.0
    clockwise: bool = True


@dataclass(frozen=True, slots=True)
class Hold:
    """Stay here: copter hovers, rover stops, plane loiters around it at its default radius."""

    position_ned_m: Vector3
    yaw_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Climb to `altitude_down_m` (NED down, negative) above `position_ned_m`'s north/east:
    copter vertically; plane along its heading at full throttle until the altitude, its pitch
    at least `pitch_min_rad` (None: the controller's default; ArduPlane NAV_TAKEOFF param1,
    TKOFF_LVL_PITCH)."""

    position_ned_m: Vector3
    altitude_down_m: float
    pitch_min_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Land:
    """Descend and touch down at `position_ned_m`'s north/east; `ground_down_m` is the terrain
    there in NED down (the endpoint knows the DEM). Plane: a glide slope from `origin_ned_m`
    (the final approach's start, with its altitude; None: where the plane is when Land
    arrives) aimed so that the flare ends at the point, flare at `flare_height_m` above the
    point's ground or `flare_time_s` before reaching it (ArduPlane LAND_FLARE_ALT,
    LAND_FLARE_SEC; None: the controller's defaults)."""

    position_ned_m: Vector3
    ground_down_m: float
    origin_ned_m: Vector3 | None = None
    flare_height_m: float | None = None
    flare_time_s: float | None = None


@dataclass(frozen=True, slots=True)
class VelocityTarget:
    """Offboard velocity (NED) with optional yaw or yaw rate."""

    velocity_ned_m_s: Vector3
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True, slots=True)
class PositionTarget:
    """Offboard position with optional velocity feed-forward and yaw."""

    position_ned_m: Vector3
    velocity_ned_m_s: Vector3 | None = None
    yaw_rad: float | None = None


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """Offboard attitude: quaternion (w, x, y, z, body->NED) and thrust in [0, 1]
    (copter: collective; plane: throttle), optional body rates."""

    quaternion: tuple[float, float, float, float]
    thrust: float
    body_rates_rad_s: Vector3 | None = None


@dataclass(frozen=True, slots=True)
class ActuatorTarget:
    """Direct actuator level, normalised as SET_ACTUATOR_CONTROL_TARGET group 0: plane
    [aileron, elevator, rudder, throttle] per `mission_io.flying_wing`; copter [roll, pitch,
    yaw torque, thrust] per `mission_io.quadrotor`; rover per `mission_io.rover4ws`."""

    controls: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Idle:
    """Disarmed (or on the ground with motors stopped): zero thrust, surfaces centred, wheels
    stopped."""


NavTarget = (FlyTo | Loiter | Hold | Takeoff | Land | VelocityTarget | PositionTarget
             | AttitudeTarget | ActuatorTarget | Idle)


class NavStatus(NamedTuple):
    """What an onboard controller aimed at on its last update: MAVLink NAV_CONTROLLER_OUTPUT's
    fields in SI units (angles rad, bearings from north clockwise, errors target - actual)."""

    nav_roll_rad: float
    nav_pitch_rad: float
    nav_bearing_rad: float
    target_bearing_rad: float
    wp_dist_m: float
    alt_error_m: float
    aspd_error_m_s: float
    xtrack_error_m: float


class OnboardController(Protocol):
    """One vehicle's onboard control: called once per plant step (its own dt_s)."""

    def update(self, t: float, x: np.ndarray, target: NavTarget,
               wind_ned_m_s: np.ndarray | None = None) -> np.ndarray:
        """The plant input for state `x` at time `t` (the wind is what the real autopilot
        would estimate; passing the truth is allowed in the SITL)."""
        ...

    def reset(self) -> None:
        """Forget integrator states (on a mode change)."""
        ...
