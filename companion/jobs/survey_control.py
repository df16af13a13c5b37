"""The flying wing's control step on the companion: one ODOMETRY in, one actuator command out.

Per state (the offboard runner calls `step` in the link's receive callback, `Controller`):

1. the 12-state from ODOMETRY (`companion.estimation.state`), altitude above mean sea level;
2. the wind, estimated from the ground velocity, the attitude and VFR_HUD's true airspeed
   (`companion.estimation.wind`), subtracted to give the controller its air-relative
   velocities (docs/control.md: the controller needs them);
3. guidance (`companion.guidance`, Capello et al. 2013 with the terrain ramp): V_ref, h_ref,
   and the heading its rules choose; the ramp's climb angle picks the trim's flight-path
   angle. The heading reference is then shaped into a turn the controller can follow
   (`HeadingShaper`): a coordinated turn at most `max_bank_rad` (turn rate g tan(phi) / V),
   entered and left at most `turn_acceleration_rad_s2` — the roll-in the TRMPC's lateral tube
   leaves room for (docs/control.md §9: a fast roll-in is tracked late and leaves the phi
   bound). The shaped turn rate is the trim's turn rate, so reference and trim agree;
4. the TRMPC (or the plain MPC) of `companion.control`: (throttle, elevator, aileron); a QP
   that fails falls back as the controller does (the shifted plan with the tube feedback) and
   is counted;
5. the command as the flavour takes it (`ActuatorEncoder`): PX4 SET_ACTUATOR_CONTROL_TARGET
   group 0 (`mission_io.flying_wing`), or ArduPlane RC_CHANNELS_OVERRIDE pulses through its
   MANUAL chain (`mission_io.ardupilot_rc`);
6. the camera: MAV_CMD_DO_SET_CAM_TRIGG_DIST on (with the lane's trigger distance) as
   guidance passes a lane's camera-on waypoint, off as it passes its camera-off waypoint.

Every step is recorded (`StepRecord`) for metrics.json, telemetry.csv and the plots.
`done` once guidance has passed the route's last waypoint (the one before DO_LAND_START).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.control import (
    ControlSettingsError,
    FlightReference,
    FlyingWingController,
    PlanSource,
    wrap_angle,
)
from companion.estimation.state import FlyingWingState, FlyingWingStateBuilder
from companion.estimation.wind import WindEstimator
from companion.guidance import Phase, WaypointGuidance
from companion.guidance.waypoints import cross_track_m
from companion.services.offboard import OdometryState
from mission_io.ardupilot_rc import PWM_IGNORE, ArduPlaneRcMapping
from mission_io.flying_wing import ELEVON_FULL_SCALE_RAD, FlyingWingCommand

Message = Any
NOMINAL_DT_S = 0.02  # the controller's model step (docs/control.md: 50 Hz)
GRAVITY_M_S2 = 9.80665


class ActuatorEncoder(Protocol):
    """The command messages for one set of surfaces and throttle; `limited` says whether the
    command had to be limited on the way (None: never)."""

    name: str

    def encode(self, command: FlyingWingCommand) -> tuple[list[Message], bool]: ...


class Px4ActuatorEncoder:
    """SET_ACTUATOR_CONTROL_TARGET group 0, normalised as `mission_io.flying_wing` writes it
    (time, target: the runner stamps and addresses it)."""

    name = "px4-actuator-controls"

    def encode(self, command: FlyingWingCommand) -> tuple[list[Message], bool]:
        controls = command.to_controls()  # clipped to the normalised ranges
        full = ELEVON_FULL_SCALE_RAD
        limited = (abs(command.aileron_rad) > full or abs(command.elevator_rad) > full
                   or not 0.0 <= command.throttle <= 1.0)
        return [mavlink.MAVLink_set_actuator_control_target_message(0, 0, 0, 0, controls)], \
            limited


class ArduPlaneRcEncoder:
    """RC_CHANNELS_OVERRIDE for ArduPlane's MANUAL: roll, pitch and throttle pulses from the
    vehicle's own calibration and mixer (`ArduPlaneRcMapping`); every other channel of 1-8
    ignored (UINT16_MAX), 9-18 ignored (0 there means ignore)."""

    name = "ardupilot-rc-override"

    def __init__(self, mapping: ArduPlaneRcMapping) -> None:
        self.mapping = mapping

    def encode(self, command: FlyingWingCommand) -> tuple[list[Message], bool]:
        pwm, limited = self.mapping.pwm(command)
        channels = [pwm.get(n, PWM_IGNORE) for n in range(1, 9)]
        return [mavlink.MAVLink_rc_channels_override_message(0, 0, *channels, *[0] * 10)], \
            limited


@dataclass(frozen=True)
class HeadingShaping:
    """- `max_bank_rad`: the shaped turn's bank (its rate is g tan(bank) / V); below the
      controller's trim table's 30 deg so that the tube has room.
    - `turn_acceleration_rad_s2`: how fast the turn rate may change (below the controller's
      own 0.1 rad/s² slew limit, `ReferenceShaping`, so that the two agree).
    - `time_constant_s`: the last part of a heading change is closed at 1/time constant.
    - `leash_rad`: the shaped heading never leads the aircraft's by more than this."""

    max_bank_rad: float = math.radians(25.0)
    turn_acceleration_rad_s2: float = 0.08
    time_constant_s: float = 2.0
    leash_rad: float = 0.3

    def __post_init__(self) -> None:
        if not 0 < self.max_bank_rad < math.radians(60):
            raise ControlSettingsError("HeadingShaping.max_bank_rad must be in (0, 60 deg)")
        for name in ("turn_acceleration_rad_s2", "time_constant_s", "leash_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ControlSettingsError(f"HeadingShaping.{name} must be > 0")


class HeadingShaper:
    """A second-order heading reference towards guidance's heading: the turn rate slews at
    most `turn_acceleration_rad_s2` towards the braking curve min(r_max, sqrt(2 a |e|),
    |e| / tau) (the fastest rate from which the turn can still be stopped on the target),
    the heading integrates it."""

    def __init__(self, shaping: HeadingShaping, speed_m_s: float) -> None:
        self.shaping = shaping
        self.max_rate_rad_s = GRAVITY_M_S2 * math.tan(shaping.max_bank_rad) / speed_m_s
        self._yaw: float | None = None
        self._rate = 0.0

    def reset(self, yaw_rad: float, yaw_rate_rad_s: float) -> None:
        self._yaw = yaw_rad
        m = self.max_rate_rad_s
        self._rate = min(max(yaw_rate_rad_s, -m), m)

    def update(self, target_yaw_rad: float, yaw_rad: float, dt_s: float) -> tuple[float, float]:
        """(shaped heading, its turn rate) after `dt_s`."""
        if self._yaw is None:
            self.reset(yaw_rad, 0.0)
        assert self._yaw is not None
        s = self.shaping
        a = s.turn_acceleration_rad_s2
        error = wrap_angle(target_yaw_rad - self._yaw)
        wanted = math.copysign(min(self.max_rate_rad_s, math.sqrt(2.0 * a * abs(error)),
                                   abs(error) / s.time_constant_s), error)
        step = a * dt_s
        self._rate += min(max(wanted - self._rate, -step), step)
        yaw = wrap_angle(self._yaw + self._rate * dt_s)
        lead = wrap_angle(yaw - yaw_rad)
        if abs(lead) > s.leash_rad:  # the aircraft lags: keep the reference within reach
            yaw = wrap_angle(yaw_rad + math.copysign(s.leash_rad, lead))
        self._yaw = yaw
        return yaw, self._rate


@dataclass(frozen=True, slots=True)
class CameraStretch:
    """A lane's camera stretch on the route: on from route waypoint `first`, off at `last`,
    a photo every `distance_m` of ground."""

    first: int
    last: int
    distance_m: float


@dataclass(frozen=True, slots=True)
class StepRecord:
    """One controlled state: what was seen, asked for and sent."""

    time_s: float
    x: np.ndarray  # (12,) over the ground (altitude AMSL)
    x_air: np.ndarray  # (12,) what the controller got
    wind_ned_m_s: tuple[float, float]
    airspeed_m_s: float  # VFR_HUD's, NaN without one
    speed_ref_m_s: float
    height_ref_m: float  # AMSL
    yaw_ref_rad: float
    flight_path_ref_rad: float  # the trim's, as the controller used it (slew-limited)
    turn_rate_ref_rad_s: float  # likewise
    phase: str
    target: int  # the route index flown towards
    cross_track_m: float
    inputs: np.ndarray  # (3,) throttle, elevator_rad, aileron_rad as the controller gave them
    trim_inputs: np.ndarray  # (3,) the reference's trim inputs
    reference_state: np.ndarray  # (12,) the reference's trim state at h_ref, psi_ref
    plans: tuple[str, str]  # lon, lat: the plan applied
    qp_ok: bool
    reference_governed: bool
    reference_clamped: bool
    limited: bool  # the command was limited on its way out
    solve_time_s: float  # both QPs, as the solver reports
    step_s: float  # this whole step (wall clock: on a loaded machine, waits count)


class SurveyController:
    """The per-state controller of the module docstring (the runner's `Controller`)."""

    def __init__(self, controller: FlyingWingController, guidance: WaypointGuidance,
                 state_builder: FlyingWingStateBuilder, wind: WindEstimator,
                 encoder: ActuatorEncoder, airspeed: Callable[[], float | None],
                 on_step: Callable[[StepRecord], None] | None = None,
                 shaping: HeadingShaping | None = None,
                 camera: Sequence[CameraStretch] = ()) -> None:
        self.controller = controller
        self.camera = tuple(camera)
        self.camera_commands: list[tuple[float, float]] = []  # (time_s, distance_m) sent
        self._camera_on: CameraStretch | None = None
        self._last_target: int | None = None
        self.guidance = guidance
        self.shaper = HeadingShaper(shaping or HeadingShaping(), guidance.settings.speed_m_s)
        self.state_builder = state_builder
        self.wind = wind
        self.encoder = encoder
        self.airspeed = airspeed
        self.on_step = on_step
        self.records: list[StepRecord] = []
        self._last_time_s: float | None = None
        self._yaw_ref: float | None = None
        self.limited_steps = 0
        self.failed_steps = 0
        controller.reset()

    @property
    def done(self) -> bool:
        return self.guidance.done

    def observe(self, state: OdometryState) -> None:
        """A state before the take-over: the wind estimate runs from the start, so that it
        has converged when the controller needs it."""
        st = self._state(state)
        self.wind.update(self._dt(st.time_s), st.velocity_ned_m_s, st.body_y_ned,
                         self.airspeed())

    def aligned(self, state: OdometryState, target: int,
                alignment: tuple[float, float]) -> bool:
        """Whether the aircraft is on the leg into route waypoint `target`: within
        `alignment` (metres, radians) of its line and of its direction (ground course). The
        autopilot's turn onto the first lane's run-in is then over: taken over mid-turn, the
        companion's slower roll-in overshot the short run-in by 16 m (measured on the SITL)."""
        if target == 0:
            return True
        x = self._state(state).x
        start, end = self.guidance.waypoints[target - 1], self.guidance.waypoints[target]
        leg_yaw = math.atan2(end.east_m - start.east_m, end.north_m - start.north_m)
        off = cross_track_m(start, end, float(x[0]), float(x[1]))
        course = self._state(state).course_rad
        return abs(off) <= alignment[0] and not abs(wrap_angle(course - leg_yaw)) > alignment[1]

    def can_take_over(self, state: OdometryState, target: int) -> bool:
        """Whether the controller's QPs are feasible from `state` for the first reference
        it would fly towards route waypoint `target` (its speed and height, the aircraft's
        heading and turn rate): `FlyingWingController.feasible`."""
        st = self._state(state)
        x = st.x
        waypoint = self.guidance.waypoints[target]
        reference = FlightReference(self.guidance.settings.speed_m_s, waypoint.height_m,
                                    float(x[8]), 0.0, _yaw_rate(x))
        return self.controller.feasible(st.air_relative(self.wind.estimate.ned_m_s), reference)

    def start_at(self, target: int) -> None:
        """Guidance starts towards route waypoint `target` (see `WaypointGuidance.start_at`)."""
        self.guidance.start_at(target)

    def _state(self, state: OdometryState) -> FlyingWingState:
        return self.state_builder.build(state.time_usec, state.frame_id, state.child_frame_id,
                                        state.position_m, state.quaternion, state.velocity_m_s,
                                        state.rates_rad_s)

    def _dt(self, time_s: float) -> float:
        dt = NOMINAL_DT_S if self._last_time_s is None else max(time_s - self._last_time_s, 0.0)
        self._last_time_s = time_s
        return dt

    def _leg_climb_rad(self) -> float:
        g = self.guidance
        if g.phase in (Phase.TURN, Phase.STRAIGHT) and g.target > 0:
            a, b = g.waypoints[g.target - 1], g.waypoints[g.target]
            length = math.hypot(b.north_m - a.north_m, b.east_m - a.east_m)
            if length > 0:
                return math.atan2(b.height_m - a.height_m, length)
        return 0.0

    def step(self, state: OdometryState) -> Sequence[Message]:
        started = time.perf_counter()
        st = self._state(state)
        dt = self._dt(st.time_s)
        airspeed = self.airspeed()
        wind = self.wind.update(dt, st.velocity_ned_m_s, st.body_y_ned, airspeed)
        x = st.x
        # guidance's crab filter is fed the heading REFERENCE, not the measured heading: it
        # then learns the heading to command for the course it wants (wind crab plus the
        # controller's steady heading error, which the MPC, without integral action, leaves;
        # docs/control.md §9), instead of turning that error into a standing cross-track
        # error of look-ahead x tan(error)
        heading = float(x[8]) if self._yaw_ref is None else self._yaw_ref
        ref = self.guidance.update(float(x[0]), float(x[1]), heading, dt, st.course_rad)
        if len(self.records) == 0:  # the take-over: the shaped turn starts as the aircraft's
            self.shaper.reset(float(x[8]), _yaw_rate(x))
        yaw_ref, turn_rate = self.shaper.update(ref.target_yaw_rad, float(x[8]), dt)
        self._yaw_ref = yaw_ref
        gamma = self._leg_climb_rad()
        x_air = st.air_relative(wind.ned_m_s)
        reference = FlightReference(ref.speed_m_s, ref.height_m, yaw_ref, gamma, turn_rate)
        u, status = self.controller.control(x_air, reference)
        assert status.trim_inputs is not None and status.reference_state is not None
        command = FlyingWingCommand(aileron_rad=float(u[2]), elevator_rad=float(u[1]),
                                    throttle=float(u[0]))
        messages, limited = self.encoder.encode(command)
        if limited:
            self.limited_steps += 1
        if not status.ok:
            self.failed_steps += 1
        record = StepRecord(
            st.time_s, x, x_air, (wind.north_m_s, wind.east_m_s),
            math.nan if airspeed is None else airspeed, ref.speed_m_s, ref.height_m,
            yaw_ref, status.flight_path_angle_rad, status.turn_rate_rad_s, ref.phase.value,
            ref.target, ref.cross_track_m, np.asarray(u, dtype=float).copy(),
            status.trim_inputs, status.reference_state,
            (status.longitudinal.plan.value, status.lateral.plan.value), status.ok,
            status.reference_governed, status.reference_clamped, limited, status.solve_time_s,
            time.perf_counter() - started)
        self.records.append(record)
        if self.on_step is not None:
            self.on_step(record)
        camera = self._camera(st.time_s, ref.target, ref.phase)
        return messages if camera is None else [*messages, camera]

    def _camera(self, time_s: float, target: int, phase: Phase) -> Message | None:
        """The camera command due this step, if any: on (a photo at once, then every
        `distance_m` of ground) when guidance passes a stretch's first waypoint, off when it
        passes its last, as the mission's DO_SET_CAM_TRIGG_DIST items would have done had
        the autopilot flown them (the companion flies past them: the autopilot's mission is
        not executing those items meanwhile)."""
        previous, self._last_target = self._last_target, target
        if phase is Phase.DONE:
            target = len(self.guidance.waypoints)  # past the last waypoint
        if previous is not None and target == previous:
            return None
        on = self._camera_on
        if on is not None and target > on.last:
            self._camera_on = None
            return self._camera_command(time_s, 0.0, False)
        if on is None:
            for stretch in self.camera:
                # passing its first waypoint now (or taken over within the stretch)
                if stretch.first < target <= stretch.last:
                    self._camera_on = stretch
                    return self._camera_command(time_s, stretch.distance_m,
                                                previous is not None or target == stretch.first + 1)
        return None

    def _camera_command(self, time_s: float, distance_m: float, now: bool) -> Message:
        self.camera_commands.append((time_s, distance_m))
        return mavlink.MAVLink_command_long_message(
            0, 0, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 0, distance_m, 0, 1.0 if now else 0.0,
            0, 0, 0, 0)


def _yaw_rate(x: np.ndarray) -> float:
    """The heading's rate of the 12-state: (q sin(phi) + r cos(phi)) / cos(theta)."""
    roll, pitch = float(x[6]), float(x[7])
    return (float(x[10]) * math.sin(roll) + float(x[11]) * math.cos(roll)) / max(
        math.cos(pitch), 0.1)


SHIFTED = PlanSource.SHIFTED_PLAN.value

__all__ = [
    "NOMINAL_DT_S",
    "SHIFTED",
    "ActuatorEncoder",
    "ArduPlaneRcEncoder",
    "CameraStretch",
    "HeadingShaper",
    "HeadingShaping",
    "Px4ActuatorEncoder",
    "StepRecord",
    "SurveyController",
]
