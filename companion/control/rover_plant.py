"""The companion's own kinematic model of the 4WS rover, with slip and seeded disturbances: the
plant of the rover controller's closed-loop tests and benchmarks before any SITL.

Not the simulator's plant (`sitl.plants.rover4ws`, tyre dynamics, mass), and deliberately
simpler: massless, quasi-static. Each step of `dt_s`:

1. steering: each axle follows its command (clipped to +-23 deg) with a first-order lag
   (`steering_time_constant_s`) and at most the steering rate (2 rad/s);
2. wheels: each motor follows its speed command (clipped to 8 rad/s) with a first-order lag;
   the speed the wheel actually turns at carries seeded white noise
   (`wheel_speed_noise_rad_s`, std per step) and its true radius differs from the nominal one by
   `wheel_radius_scale` (e.g. 1.02: a 2 % larger wheel);
3. body: the twist is the least-squares fit of the four wheels' along- and across-wheel
   velocity equations at their Ackermann headings (`rover_geometry.fitted_twist`: linear tyres,
   equal loads, no inertia), so wheels that disagree slip and the body moves as the force
   balance says; wheels that agree give the exact no-slip motion;
4. a cross-slope (`crab_per_gradient`, a world-frame 2-vector g): the body also slides
   sideways (body left) at |V| n(theta) . g, n the body's left normal — the crab a slope's side
   force leaves the tyres at (their slip angle, proportional to the slope's component across
   the body: a 24 % cross-slope is ~0.04 rad on the simulator's soft tyres);
5. pose: along the arc of constant twist over the step (the exact SE(2) exponential).

State and signs as the controller's (`rover_geometry`: x east, y north, theta counter-clockwise,
body y left, steering + left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from companion.control.errors import ControlSettingsError
from companion.control.rover_command import RoverCommand
from companion.control.rover_geometry import (
    Quad,
    RoverGeometry,
    WheelSlip,
    fitted_twist,
    wheel_slip,
)


@dataclass(frozen=True)
class KinematicRoverParams:
    geometry: RoverGeometry = field(default_factory=RoverGeometry)
    steering_time_constant_s: float = 0.15
    motor_time_constant_s: float = 0.1
    wheel_radius_scale: Quad = (1.0, 1.0, 1.0, 1.0)
    wheel_speed_noise_rad_s: float = 0.0
    #: the across-wheel equations' weight against the along-wheel ones (cornering over
    #: longitudinal slip stiffness; the simulator's soft off-road tyre: 6 / 8)
    lateral_weight: float = 0.75
    #: world-frame crab per unit speed (rad) at heading theta: n(theta) . crab_per_gradient
    crab_per_gradient: tuple[float, float] = (0.0, 0.0)
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.crab_per_gradient):
            raise ControlSettingsError("KinematicRoverParams.crab_per_gradient must be finite")
        for name in ("steering_time_constant_s", "motor_time_constant_s", "lateral_weight",
                     "dt_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ControlSettingsError(f"KinematicRoverParams.{name} must be finite and "
                                           f"> 0, got {value!r}")
        if not (math.isfinite(self.wheel_speed_noise_rad_s)
                and self.wheel_speed_noise_rad_s >= 0.0):
            raise ControlSettingsError("KinematicRoverParams.wheel_speed_noise_rad_s must be "
                                       ">= 0")
        if len(self.wheel_radius_scale) != 4 or not all(
                math.isfinite(v) and v > 0.0 for v in self.wheel_radius_scale):
            raise ControlSettingsError("KinematicRoverParams.wheel_radius_scale must be four "
                                       "positive factors (fl, fr, rl, rr)")


@dataclass(frozen=True, slots=True)
class KinematicRoverState:
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    vx_m_s: float = 0.0  # body forward
    vy_m_s: float = 0.0  # body left
    yaw_rate_rad_s: float = 0.0
    delta_front_rad: float = 0.0
    delta_rear_rad: float = 0.0
    wheel_speeds_rad_s: Quad = (0.0, 0.0, 0.0, 0.0)

    @property
    def speed_m_s(self) -> float:
        """Signed CoG speed (+ forwards)."""
        return math.copysign(math.hypot(self.vx_m_s, self.vy_m_s), self.vx_m_s)


class KinematicRover:
    """`step(state, command) -> (state, slip)` at `params.dt_s` (module docstring)."""

    def __init__(self, params: KinematicRoverParams | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.params = params if params is not None else KinematicRoverParams()
        if self.params.wheel_speed_noise_rad_s > 0.0 and rng is None:
            raise ControlSettingsError("KinematicRover: wheel-speed noise needs a seeded "
                                       "numpy Generator (rng)")
        self._rng = rng
        p = self.params
        self._steer_keep = math.exp(-p.dt_s / p.steering_time_constant_s)
        self._motor_keep = math.exp(-p.dt_s / p.motor_time_constant_s)

    def step(self, state: KinematicRoverState,
             command: RoverCommand) -> tuple[KinematicRoverState, WheelSlip]:
        p = self.params
        g = p.geometry
        dt = p.dt_s
        lim, room = g.max_steer_rad, g.max_steer_rate_rad_s * dt
        deltas = []
        for now, cmd in ((state.delta_front_rad, command.delta_front_rad),
                         (state.delta_rear_rad, command.delta_rear_rad)):
            target = max(-lim, min(lim, cmd))
            lagged = target + (now - target) * self._steer_keep
            deltas.append(now + max(-room, min(room, lagged - now)))
        df, dr = deltas
        wmax = g.max_wheel_speed_rad_s
        omegas = tuple(max(-wmax, min(wmax, c)) + (w - max(-wmax, min(wmax, c))) * self._motor_keep
                       for w, c in zip(state.wheel_speeds_rad_s, command.wheel_speeds_rad_s,
                                       strict=True))
        turning = np.array(omegas)
        if p.wheel_speed_noise_rad_s > 0.0 and self._rng is not None:
            turning = turning + self._rng.normal(0.0, p.wheel_speed_noise_rad_s, 4)
        rims = turning * g.wheel_radius_m * np.array(p.wheel_radius_scale)
        vx, vy, r = fitted_twist(df, dr, rims, g, p.lateral_weight)
        slip = wheel_slip(vx, vy, r, df, dr, rims, g)
        gx, gy = p.crab_per_gradient
        if gx or gy:
            vy += math.hypot(vx, vy) * (-math.sin(state.theta_rad) * gx
                                        + math.cos(state.theta_rad) * gy)
        # exact SE(2) exponential of the constant twist over dt
        half = 0.5 * r * dt
        chord = dt * (1.0 - half * half / 6.0) if abs(half) < 1e-4 else dt * math.sin(half) / half
        mid = state.theta_rad + half
        c, s = math.cos(mid), math.sin(mid)
        new = replace(state, x_m=state.x_m + (vx * c - vy * s) * chord,
                      y_m=state.y_m + (vx * s + vy * c) * chord,
                      theta_rad=state.theta_rad + 2.0 * half, vx_m_s=vx, vy_m_s=vy,
                      yaw_rate_rad_s=r, delta_front_rad=df, delta_rear_rad=dr,
                      wheel_speeds_rad_s=(omegas[0], omegas[1], omegas[2], omegas[3]))
        return new, slip
