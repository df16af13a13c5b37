"""The 4WS rover's path-following controller: the paper's cascade (Mammarella et al.,
Biosystems Eng. 223 (2022), §4.1.1) behind one call per state.

    controller = RoverController(RoverReference.from_arrays(t, x, y, theta, v, curvature))
    command, status = controller.step(RoverState(time_s, x, y, theta, v, yaw_rate, dF, dR))
    message = actuator_control_target(command, time_usec)     # companion.control.rover_command

Per step:

1. the closest point of the reference (`rover_reference.ReferenceTracker`: monotone, piece by
   piece), the lateral and heading errors there;
2. the steering law (`rover_steering`, Eq. 24-26 with the reference as feed-forward and the
   world-frame lateral integral, limits, rate limit);
3. the desired CoG speed: the reference's |v| at the closest point (read `speed_preview_s`
   ahead, the wheel motors' lag) in the piece's direction,
   at least `creep_speed_m_s` so that the end of a piece whose speed ramps to 0 is reached;
   0 once the end of the last piece is reached (`done`), and 0 at the start of a piece
   (the route's start, after a cusp) until the measured steering is within `settle_rad` of
   its target and the rover at rest (`rest_speed_m_s`), so that it does not drive off with
   the steering still swinging nor reverse while still rolling;
4. the wheel-speed QP (`rover_wheels`) on the *measured* axle angles for that speed and the
   yaw rate the commanded steering asks (kappa(command) x V): wheel speeds that agree with
   where the wheels point now, whatever the steering command.

State and reference share one planar frame, x east / y north, theta counter-clockwise from +x
(`rover_geometry`; `RoverState.from_ned` converts ODOMETRY's NED / FRD axes). The measured
speed decides only when a piece may start, the yaw rate not at all: the wheel motors hold the
speeds, the steering law the path; the status reports both errors (slip shows as a yaw-rate
error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from companion.control.errors import ControlSettingsError
from companion.control.rover_command import RoverCommand
from companion.control.rover_geometry import RoverGeometry, axle_curvature_1_m
from companion.control.rover_reference import Projection, ReferenceTracker, RoverReference
from companion.control.rover_steering import SteeringAllocator, SteeringGains, steering_law
from companion.control.rover_wheels import WheelQpSettings, WheelSpeedQp, WheelSpeeds

#: the lateral integral integrates only above this speed (rover_steering docstring)
_INTEGRATE_ABOVE_M_S = 0.05


class RoverState(NamedTuple):
    """What the controller needs of the rover each step (frame: module docstring). The
    measured axle angles (+ left) may be None (no feedback): the QP then takes the previous
    command for them."""

    time_s: float
    x_m: float
    y_m: float
    theta_rad: float
    speed_m_s: float  # signed CoG speed, + forwards
    yaw_rate_rad_s: float  # + counter-clockwise
    delta_front_rad: float | None = None
    delta_rear_rad: float | None = None

    @classmethod
    def from_ned(cls, time_s: float, north_m: float, east_m: float, yaw_rad: float,
                 vx_body_m_s: float, vy_body_m_s: float, yaw_rate_frd_rad_s: float,
                 delta_front_right_rad: float | None = None,
                 delta_rear_right_rad: float | None = None) -> RoverState:
        """From NED position, yaw clockwise from north, FRD body velocity and rate, and the
        contract's axle angles (+ right, `mission_io.rover4ws`): x = east, y = north,
        theta = pi/2 - yaw, yaw rate and steering negated, speed = sign(vx) |(vx, vy)|."""
        speed = math.copysign(math.hypot(vx_body_m_s, vy_body_m_s), vx_body_m_s)
        return cls(time_s, east_m, north_m, math.pi / 2.0 - yaw_rad, speed, -yaw_rate_frd_rad_s,
                   None if delta_front_right_rad is None else -delta_front_right_rad,
                   None if delta_rear_right_rad is None else -delta_rear_right_rad)


@dataclass(frozen=True)
class RoverControllerSettings:
    geometry: RoverGeometry = field(default_factory=RoverGeometry)
    gains: SteeringGains = field(default_factory=SteeringGains)
    wheels: WheelQpSettings = field(default_factory=WheelQpSettings)
    #: the control period: the first step's rate-limit interval; a longer gap between two
    #: states counts as at most `max_gap_s` for the rate limit
    period_s: float = 0.02
    max_gap_s: float = 0.1
    #: the reference speed is read this far ahead (times |v|): the wheel motors' lag
    speed_preview_s: float = 0.1
    search_window_m: float = 2.0
    creep_speed_m_s: float = 0.05
    #: a piece is finished this close to its end (arc length)
    arrival_m: float = 0.02
    settle_rad: float = math.radians(3.0)
    #: ... and until the rover is this slow (a cusp reverses the direction)
    rest_speed_m_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("period_s", "max_gap_s", "search_window_m", "creep_speed_m_s",
                     "arrival_m", "settle_rad", "rest_speed_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ControlSettingsError(f"RoverControllerSettings.{name} must be finite and "
                                           f"> 0, got {value!r}")
        if not (math.isfinite(self.speed_preview_s) and self.speed_preview_s >= 0.0):
            raise ControlSettingsError("RoverControllerSettings.speed_preview_s must be finite "
                                       f"and >= 0, got {self.speed_preview_s!r}")
        if self.creep_speed_m_s > self.geometry.max_rim_speed_m_s:
            raise ControlSettingsError("RoverControllerSettings.creep_speed_m_s exceeds the "
                                       "rover's top speed")


class RoverStatus(NamedTuple):
    time_s: float
    projection: Projection
    sideslip_cmd_rad: float  # gamma_c (Eq. 24 + feed-forward), before the limits
    curvature_cmd_1_m: float  # kappa_c (Eq. 25 + feed-forward), before the limits
    steering_saturated: bool
    steering_rate_limited: bool
    waiting_for_steering: bool  # stopped at a piece's start until the steering settles
    speed_cmd_m_s: float  # the CoG speed asked of the wheel QP (signed)
    yaw_rate_cmd_rad_s: float
    wheels: WheelSpeeds
    speed_error_m_s: float  # measured - the wheels' speed
    yaw_rate_error_rad_s: float  # measured - what the wheels give on the measured steering
    done: bool
    sideslip_integral_rad: float = 0.0  # gamma_I, the integral's part of gamma_c

    @property
    def lateral_error_m(self) -> float:
        return self.projection.lateral_error_m

    @property
    def heading_error_rad(self) -> float:
        return self.projection.heading_error_rad


class RoverController:
    """One reference, followed step by step (module docstring)."""

    def __init__(self, reference: RoverReference,
                 settings: RoverControllerSettings | None = None) -> None:
        self.settings = settings if settings is not None else RoverControllerSettings()
        s = self.settings
        self._steering = SteeringAllocator(s.geometry)
        self._wheels = WheelSpeedQp(s.geometry, s.wheels)
        self.follow(reference)

    @property
    def reference(self) -> RoverReference:
        return self._tracker.reference

    @property
    def done(self) -> bool:
        return self._done

    def follow(self, reference: RoverReference) -> None:
        """Follow a new reference from its start."""
        self._tracker = ReferenceTracker(reference, self.settings.search_window_m)
        self.reset()

    def reset(self) -> None:
        """Start over: the search from the reference's start, the rate limit from the next
        measured steering, a cold QP."""
        self._tracker.reset()
        self._steering.reset()
        self._wheels.forget()
        self._t_prev: float | None = None
        self._settling = True
        self._done = False
        self._integral = [0.0, 0.0]  # p, world frame (rover_steering docstring)

    def step(self, state: RoverState) -> tuple[RoverCommand, RoverStatus]:
        """The command for this state. A non-finite time, pose, speed or yaw rate is a
        `ControlSettingsError` (naming the field); a non-finite measured steering angle counts
        as not measured."""
        s = self.settings
        g = s.geometry
        check = (state.time_s + state.x_m + state.y_m + state.theta_rad + state.speed_m_s
                 + state.yaw_rate_rad_s)
        if check - check != 0.0:
            bad = next(name for name in ("time_s", "x_m", "y_m", "theta_rad", "speed_m_s",
                                         "yaw_rate_rad_s")
                       if not math.isfinite(getattr(state, name)))
            raise ControlSettingsError(f"RoverController.step: state.{bad} is not finite "
                                       f"({getattr(state, bad)!r}) at time_s={state.time_s!r}")
        if not (state.delta_front_rad is not None and state.delta_rear_rad is not None
                and math.isfinite(state.delta_front_rad + state.delta_rear_rad)):
            state = state._replace(delta_front_rad=None, delta_rear_rad=None)
        if self._t_prev is None:
            dt = s.period_s
            if state.delta_front_rad is not None and state.delta_rear_rad is not None:
                self._steering.reset(state.delta_front_rad, state.delta_rear_rad)
        else:
            dt = min(max(state.time_s - self._t_prev, 0.0), s.max_gap_s)
        self._t_prev = state.time_s

        proj = self._tracker.project(state.x_m, state.y_m, state.theta_rad)
        if proj.remaining_m <= s.arrival_m:
            if self._tracker.next_piece():
                self._settling = True
                proj = self._tracker.project(state.x_m, state.y_m, state.theta_rad)
            else:
                self._done = True

        # feed-forward read ahead by the distance the steering's lag covers (rover_steering)
        ahead = proj.s_m + proj.speed_m_s * s.gains.preview_s
        ff_sideslip, ff_curvature, _ = self._tracker.feed_forward(ahead)
        # the speed too, by the wheel motors' lag: a reference that stops at a cusp is met
        # at rest there, not overshot
        _, _, ref_speed = self._tracker.feed_forward(proj.s_m + proj.speed_m_s
                                                     * s.speed_preview_s)
        # the lateral integral (rover_steering docstring): gamma_I = sigma n(theta) . p
        nx, ny = -math.sin(state.theta_rad), math.cos(state.theta_rad)
        p = self._integral
        sigma = proj.direction
        gamma_i = sigma * (nx * p[0] + ny * p[1])
        gamma, kappa = steering_law(proj.lateral_error_m, proj.heading_error_rad,
                                    ff_sideslip + gamma_i, ff_curvature, sigma, s.gains)
        # arrived: the steering holds (no rate-limit room) while the wheels stop
        steer = self._steering.step(ff_sideslip, gamma, kappa, 0.0 if self._done else dt)

        meas_f, meas_r = state.delta_front_rad, state.delta_rear_rad
        if meas_f is None or meas_r is None:
            meas_f, meas_r = steer.delta_front_rad, steer.delta_rear_rad
        waiting = False
        if self._done:
            speed = 0.0
        else:
            speed = proj.direction * max(ref_speed, s.creep_speed_m_s)
            if self._settling:
                off = max(abs(meas_f - steer.target_front_rad),
                          abs(meas_r - steer.target_rear_rad))
                if off > s.settle_rad or abs(state.speed_m_s) > s.rest_speed_m_s:
                    speed, waiting = 0.0, True
                else:
                    self._settling = False
        ki = s.gains.lateral_integral_1_m2
        if ki > 0.0 and not (waiting or self._done or steer.saturated) and abs(
                state.speed_m_s) > _INTEGRATE_ABOVE_M_S:
            k = -ki * sigma * proj.lateral_error_m * abs(state.speed_m_s) * dt
            p[0] += k * nx
            p[1] += k * ny
            norm = math.hypot(p[0], p[1])
            if norm > s.gains.integral_limit_rad:
                scale = s.gains.integral_limit_rad / norm
                p[0] *= scale
                p[1] *= scale
        yaw_rate = axle_curvature_1_m(steer.delta_front_rad, steer.delta_rear_rad, g) * speed
        wheels = self._wheels.solve(meas_f, meas_r, speed, yaw_rate)
        status = RoverStatus(
            state.time_s, proj, gamma, kappa, steer.saturated, steer.rate_limited, waiting,
            speed, yaw_rate, wheels, state.speed_m_s - wheels.speed_m_s,
            state.yaw_rate_rad_s - wheels.curvature_1_m * wheels.speed_m_s, self._done,
            gamma_i)
        return (RoverCommand(steer.delta_front_rad, steer.delta_rear_rad,
                             wheels.wheel_speeds_rad_s), status)
