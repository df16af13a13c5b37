"""The 4WS rover over MAVLink: its feedback in, its actuator command out, one answer per state.

In (`RoverFeedback`, from the vehicle's messages; `rover_state`):

- ODOMETRY: position in the local NED frame, attitude quaternion, body (FRD) velocity and rates:
  the pose (x = east, y = north, theta = pi/2 - yaw: `companion.control.rover`'s frame), the
  signed speed (the horizontal velocity, its sign from the heading) and the yaw rate;
- ACTUATOR_OUTPUT_STATUS: the measured axle angles and wheel speeds, in the order and scaling of
  `mission_io.rover4ws` (steering positive right, full scale 23 deg; wheels 8 rad/s);
- WHEEL_DISTANCE: each wheel's distance rolled (fl, fr, rl, rr), recorded.

The autopilot sends each step's ACTUATOR_OUTPUT_STATUS after that step's ODOMETRY (the SITL
puts both in one datagram, ODOMETRY first), so when a state is answered the newest measured
steering is one state period old. The steering the QP needs is the one *now*: the measurement
is carried forward to the state's time along the steering actuator's own law — a slew towards
the command sent meanwhile at the steering rate limit (2 rad/s, docs/rover_control.md §1) —
which is what the actuator does in that interval when it follows its command.

Out: SET_ACTUATOR_CONTROL_TARGET, group 0, through `mission_io.rover4ws`
(`companion.control.actuator_control_target`), stamped with the state's time_usec by the loop
runner, which sends it in the state's receive callback.

`RoverLinkController` is the loop runner's `Controller` for the rover: it records every step
(`RoverStepLog`) and is done once the reference's end is reached and the rover stands still.
Its `wheels` setting chooses the wheel speeds: the wheel-speed QP (`"qp"`, the paper's) or
every wheel at the commanded CoG speed (`"equal"`, the baseline the QP is compared with: a
conventional drive without per-wheel speeds).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.rover import RoverController, RoverState, RoverStatus
from companion.control.rover_command import RoverCommand, actuator_control_target
from companion.errors import CompanionError
from companion.jobs.rover_gate import HeadlandGating
from companion.rover4ws import RoverGeometry
from companion.services.offboard import OdometryState
from mission_io.rover4ws import Rover4wsCommand

Message = Any
FloatArray = NDArray[np.float64]
WHEEL_MODES = ("qp", "equal")
#: the columns of one step's record, in order (RoverStepLog.array)
STEP_COLUMNS = (
    "time_s", "east_m", "north_m", "theta_rad", "speed_m_s", "yaw_rate_rad_s",
    "delta_front_meas_rad", "delta_rear_meas_rad", "steer_age_s",
    "delta_front_cmd_rad", "delta_rear_cmd_rad",
    "wheel_fl_cmd_rad_s", "wheel_fr_cmd_rad_s", "wheel_rl_cmd_rad_s", "wheel_rr_cmd_rad_s",
    "wheel_fl_rad_s", "wheel_fr_rad_s", "wheel_rl_rad_s", "wheel_rr_rad_s",
    "dist_fl_m", "dist_fr_m", "dist_rl_m", "dist_rr_m",
    "s_m", "piece", "lateral_error_m", "heading_error_rad", "speed_cmd_m_s",
    "qp_spread", "qp_fallback", "steer_saturated", "steer_rate_limited", "waiting",
    "step_cpu_us", "step_wall_us",
)


class RoverLinkError(CompanionError, ValueError):
    """A setting of the rover's MAVLink interface out of its range."""


@dataclass(slots=True)
class RoverFeedback:
    """The newest ACTUATOR_OUTPUT_STATUS and WHEEL_DISTANCE of the rover (module docstring);
    angles here positive left (the controller's sense). Feed it every message with
    `on_message`, in the link's receive callback."""

    actuators_usec: int | None = None
    delta_front_rad: float = 0.0
    delta_rear_rad: float = 0.0
    wheel_speeds_rad_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    distance_usec: int | None = None
    distances_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def on_message(self, msg: Message) -> None:
        kind = msg.get_type()
        if kind == "ACTUATOR_OUTPUT_STATUS":
            t = int(msg.time_usec)
            if self.actuators_usec is not None and t < self.actuators_usec:
                return  # reordered: an older one
            c = Rover4wsCommand.from_controls(list(msg.actuator[:6]))
            self.actuators_usec = t
            self.delta_front_rad, self.delta_rear_rad = -c.delta_front_rad, -c.delta_rear_rad
            self.wheel_speeds_rad_s = (c.omega_fl_rad_s, c.omega_fr_rad_s, c.omega_rl_rad_s,
                                       c.omega_rr_rad_s)
        elif kind == "WHEEL_DISTANCE":
            t = int(msg.time_usec)
            if int(msg.count) < 4 or (self.distance_usec is not None
                                      and t < self.distance_usec):
                return
            d = msg.distance
            self.distance_usec = t
            self.distances_m = (float(d[0]), float(d[1]), float(d[2]), float(d[3]))


def _yaw(q: tuple[float, float, float, float]) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _slew(angle: float, target: float, step: float) -> float:
    move = target - angle
    return angle + (step if move > step else -step if move < -step else move)


def rover_state(state: OdometryState, delta_front_rad: float | None = None,
                delta_rear_rad: float | None = None) -> RoverState:
    """The controller's state (local frame: x east, y north, theta counter-clockwise from
    east) of an ODOMETRY (NED position, FRD body velocity and rates): the velocity rotated
    into NED and taken horizontally, signed by its component along the heading; the yaw rate
    the body z rate, counter-clockwise. Axle angles positive left, or None."""
    w, x, y, z = state.quaternion
    vx, vy, vz = state.velocity_m_s
    # body -> NED rotation of the quaternion, the first two rows
    vn = ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz)
    ve = (2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz)
    yaw = _yaw(state.quaternion)
    forward = math.cos(yaw) * vn + math.sin(yaw) * ve
    speed = math.copysign(math.hypot(vn, ve), forward)
    north, east, _ = state.position_m
    return RoverState(state.time_s, east, north, math.pi / 2.0 - yaw, speed,
                      -state.rates_rad_s[2], delta_front_rad, delta_rear_rad)


class RoverStepLog:
    """Every control step's record (STEP_COLUMNS), appended in the loop, as one array at the
    end."""

    def __init__(self) -> None:
        self._rows: list[tuple[float, ...]] = []

    def append(self, row: tuple[float, ...]) -> None:
        self._rows.append(row)

    def __len__(self) -> int:
        return len(self._rows)

    def array(self) -> FloatArray:
        if not self._rows:
            return np.zeros((0, len(STEP_COLUMNS)))
        return np.asarray(self._rows, float)

    def column(self, name: str) -> FloatArray:
        return np.asarray(self.array()[:, STEP_COLUMNS.index(name)], float)


class RoverLinkController:
    """The loop runner's controller for the 4WS rover (module docstring)."""

    def __init__(self, controller: RoverController, feedback: RoverFeedback, *,
                 wheels: str = "qp", rest_speed_m_s: float = 0.02,
                 rest_wheel_rad_s: float = 0.05, gating: HeadlandGating | None = None
                 ) -> None:
        if wheels not in WHEEL_MODES:
            raise RoverLinkError(f"wheels must be one of {', '.join(WHEEL_MODES)}, got "
                                 f"{wheels!r}")
        for name, value in (("rest_speed_m_s", rest_speed_m_s),
                            ("rest_wheel_rad_s", rest_wheel_rad_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise RoverLinkError(f"{name} must be > 0, got {value!r}")
        self.controller = controller
        self.feedback = feedback
        self.wheels = wheels
        self.geometry: RoverGeometry = controller.settings.geometry
        self.log = RoverStepLog()
        self.last_status: RoverStatus | None = None
        self._rest_speed = rest_speed_m_s
        self._rest_wheel = rest_wheel_rad_s
        self._last_cmd: RoverCommand | None = None
        self._done = False
        #: the headland gate's speed limit (`rover_gate`), None: no gate
        self.gating = gating

    @property
    def done(self) -> bool:
        return self._done

    def measured_steering(self, time_usec: int) -> tuple[float | None, float | None, float]:
        """The axle angles at `time_usec` (module docstring) and the measurement's age (s);
        (None, None, inf) before any ACTUATOR_OUTPUT_STATUS."""
        fb = self.feedback
        if fb.actuators_usec is None:
            return None, None, math.inf
        age_s = max(time_usec - fb.actuators_usec, 0) / 1e6
        df, dr = fb.delta_front_rad, fb.delta_rear_rad
        cmd = self._last_cmd
        if cmd is not None and age_s > 0.0:
            step = self.geometry.max_steer_rate_rad_s * age_s
            lim = self.geometry.max_steer_rad
            df = _slew(df, min(max(cmd.delta_front_rad, -lim), lim), step)
            dr = _slew(dr, min(max(cmd.delta_rear_rad, -lim), lim), step)
        return df, dr, age_s

    def step(self, state: OdometryState) -> Sequence[Message]:
        t_wall = time.perf_counter_ns()
        t_cpu = time.thread_time_ns()
        df, dr, age_s = self.measured_steering(state.time_usec)
        seen = rover_state(state, df, dr)
        command, status = self.controller.step(seen)
        if self.wheels == "equal":
            omega = status.speed_cmd_m_s / self.geometry.wheel_radius_m
            command = command._replace(wheel_speeds_rad_s=(omega, omega, omega, omega))
        gating = self.gating
        if gating is not None:
            # held short of a headland: every wheel scaled by one factor, which keeps the
            # QP's slip-free ratios (its solution is linear in the speed asked,
            # companion.control.rover_wheels) while the steering tracks the reference
            limit = gating.step(seen.time_s, status.projection.s_m, seen.speed_m_s)
            asked = abs(status.speed_cmd_m_s)
            if asked > limit:
                c = limit / asked
                fl, fr, rl, rr = command.wheel_speeds_rad_s
                command = command._replace(wheel_speeds_rad_s=(fl * c, fr * c, rl * c,
                                                               rr * c))
                status = status._replace(speed_cmd_m_s=status.speed_cmd_m_s * c)
        msg = actuator_control_target(command, state.time_usec)
        self._last_cmd = command
        self.last_status = status
        fb = self.feedback
        at_rest = abs(seen.speed_m_s) < self._rest_speed and max(
            abs(w) for w in fb.wheel_speeds_rad_s) < self._rest_wheel
        if at_rest and (status.done or (gating is not None and gating.failure is not None)):
            self._done = True
        cpu_us = (time.thread_time_ns() - t_cpu) / 1e3
        wall_us = (time.perf_counter_ns() - t_wall) / 1e3
        p = status.projection
        wheels = status.wheels
        nan = math.nan
        self.log.append((
            seen.time_s, seen.x_m, seen.y_m, seen.theta_rad, seen.speed_m_s,
            seen.yaw_rate_rad_s, nan if df is None else df, nan if dr is None else dr, age_s,
            command.delta_front_rad, command.delta_rear_rad, *command.wheel_speeds_rad_s,
            *fb.wheel_speeds_rad_s, *fb.distances_m, p.s_m, p.piece, p.lateral_error_m,
            p.heading_error_rad, status.speed_cmd_m_s, wheels.spread, float(wheels.fallback),
            float(status.steering_saturated), float(status.steering_rate_limited),
            float(status.waiting_for_steering), cpu_us, wall_us))
        return [msg]


__all__ = ["STEP_COLUMNS", "WHEEL_MODES", "RoverFeedback", "RoverLinkController",
           "RoverLinkError", "RoverStepLog", "rover_state"]
