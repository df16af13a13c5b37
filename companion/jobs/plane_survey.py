"""The plane's job: a terrain-following survey flown by the companion's tube MPC.

    upload (or download) -> arm -> AUTO: the autopilot takes off and climbs
    -> on the first lane's run-in the companion takes over: guidance -> TRMPC (or plain
       MPC) at the ODOMETRY rate, over PX4 OFFBOARD + SET_ACTUATOR_CONTROL_TARGET or ArduPlane
       MANUAL + RC_CHANNELS_OVERRIDE
    -> past the last NAV_WAYPOINT before DO_LAND_START: set current = DO_LAND_START, AUTO:
       the autopilot lands -> done once landed and disarmed.

Take-over: once the autopilot's mission is on the first lane's run-in (MISSION_CURRENT shows
the route's second waypoint), the aircraft aligned with it, and the controller's QPs are
feasible from its state (or a few seconds later, `SurveyJobSettings`): the take-off and the
climb are the autopilot's, the survey the companion's, the landing the autopilot's again.
Everything the companion sends to change who flies goes out while the runner holds a state
(`OffboardRunner.reserve_hold`, set from the receive callback), so on a lockstep SITL the
take-over and the hand-back happen at the same simulated instant in every run.

Aborted, with the reason, when the vehicle disarms before landing, reports a crash, someone
else changes the mode (the pilot wins: the runner stops commanding at once), the link goes
quiet, or the flight runs past its time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.control import (
    ConstraintSettings,
    ControllerSettings,
    FlyingWingController,
    ModelDesignSettings,
    design_controller,
    design_model,
)
from companion.errors import CompanionError, VehicleError
from companion.estimation.state import FlyingWingStateBuilder
from companion.estimation.wind import WindEstimator, WindEstimatorSettings
from companion.guidance import GuidanceSettings, Waypoint, WaypointGuidance
from companion.guidance.route import Lane, RoutePoint, route_from_mission, survey_lanes
from companion.jobs.survey_control import (
    ActuatorEncoder,
    ArduPlaneRcEncoder,
    CameraStretch,
    HeadingShaping,
    Px4ActuatorEncoder,
    StepRecord,
    SurveyController,
)
from companion.services.offboard import (
    STATE_MESSAGE,
    CommandPath,
    HandBack,
    JobOutcome,
    JobReport,
    OdometryState,
    OffboardRunner,
    ardupilot_manual_rc,
    px4_offboard,
)
from companion.vehicle import Vehicle
from mission_io.ardupilot_rc import ArduPlaneRcMapping, RcMappingError
from mission_io.geo import GeoPoint
from mission_io.mission import CMD_NAV_WAYPOINT, Mission
from mission_io.modes import Flavour
from mission_io.terrain import Terrain

Message = Any
_OPTIONAL_RC = {"MIXING_OFFSET": 0.0, "MAN_EXPO_ROLL": 0.0, "MAN_EXPO_PITCH": 0.0}


class SurveyJobError(CompanionError, ValueError):
    """A mission or vehicle this job cannot fly (no survey route, no DO_LAND_START, an RC
    calibration it cannot use)."""


@dataclass(frozen=True)
class SurveyJobSettings:
    """- `tube`: the TRMPC (True) or the plain MPC baseline.
    - `guidance`, `wind`: their settings; the guidance's speed is the survey's V_ref. The
      CTE rule aims 80 m ahead on the leg (the guidance's default is 40 m): the shaped
      turn's roll-in takes ~3-4 s, some 40-50 m at 12 m/s, and with 40 m the lateral loop
      overshot a lane by up to ±40 m in S-curves (measured on the SITL). Fly-by turns
      (`GuidanceSettings.fly_by_radius_m`) with a converging turn: the survey's lanes are
      40 m apart at 150 m, less than the turn's diameter, and the paper's rules (turn at
      the acceptance circle, then parallel to the leg) left lane 2 of Parcel F flown 26 m
      RMS off its line; with these, 1.5 m (PX4 SITL, no wind).
    - `takeover_route_index`: the route waypoint the autopilot's mission must be heading
      for before the companion takes over (1: on the first lane's run-in), and there
      `takeover_cross_track_m` / `takeover_course_error_rad`: how well aligned with the
      run-in the aircraft must be (no gate once the autopilot is past the run-in); then
      the take-over waits up to `takeover_feasible_wait_s` for a state from which the QPs
      are feasible, and takes over anyway after that: in the paper's 1 m/s turbulence the
      autopilot's airspeed wanders 1-3 m/s off the survey's (the slow part of the gusts),
      outside the tightened sets for tens of seconds (measured: no feasible state until the
      second lane). The controller's first steps are then its robust tube feedback
      K (x - x_ref) alone, clipped to the input bounds (`LinearMpc.step`, counted as
      fallbacks), until the state enters the feasible set. The plain MPC has no such
      feedback (its fallback without a plan is the trim: it crashed so in 3 m/s turbulence,
      measured), so it waits for a feasible state however long that takes.
    - `airspeed_rate_hz`: VFR_HUD's rate (the wind estimator's airspeed; fused when new).
    - `shaping`: the heading reference's turn (bank, roll-in), `HeadingShaping`.
    - `max_duration_s`: vehicle time from the start to the landing.
    - `parameter_timeout_s`: per parameter read (ArduPlane's RC calibration).
    """

    tube: bool = True
    guidance: GuidanceSettings = field(default_factory=lambda: GuidanceSettings(
        lookahead_m=80.0, crab_time_constant_s=6.0, max_bank_rad=math.radians(28.0),
        fly_by_radius_m=15.0, turn_lookahead_m=50.0))
    wind: WindEstimatorSettings = field(default_factory=lambda: WindEstimatorSettings())
    shaping: HeadingShaping = field(default_factory=lambda: HeadingShaping(
        max_bank_rad=math.radians(28.0), turn_acceleration_rad_s2=0.1))
    takeover_route_index: int = 1
    takeover_cross_track_m: float = 5.0
    takeover_course_error_rad: float = math.radians(15.0)
    takeover_feasible_wait_s: float = 3.0
    airspeed_rate_hz: float = 10.0
    max_duration_s: float = 3600.0
    parameter_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_duration_s) and self.max_duration_s > 0):
            raise SurveyJobError(f"max_duration_s must be > 0, got {self.max_duration_s!r}")
        if self.takeover_route_index < 0:
            raise SurveyJobError("takeover_route_index must be >= 0, got "
                                 f"{self.takeover_route_index}")


@dataclass(frozen=True)
class SurveyPlan:
    """What the job flies, worked out from the mission before anything moves."""

    mission: Mission
    route: tuple[RoutePoint, ...]
    lanes: tuple[Lane, ...]
    land_start_seq: int
    height_above_terrain_m: float  # the survey's (median over the route), for the constraints
    local_waypoints: tuple[Waypoint, ...]  # the route in the ODOMETRY frame


@dataclass
class SurveyReport:
    """How the job went; times are vehicle time (s)."""

    outcome: JobOutcome
    reason: str
    plan: SurveyPlan
    flavour: str
    path: str
    controller: str
    started_s: float | None = None
    takeover_s: float | None = None
    handback_s: float | None = None
    ended_s: float | None = None
    records: list[StepRecord] = field(default_factory=list)
    fallbacks: int = 0
    limited_steps: int = 0
    job: JobReport | None = None
    wind_fused: dict[str, int] = field(default_factory=dict)
    reached: list[int] = field(default_factory=list)
    rc_mapping: dict[str, float] | None = None
    takeover_target: int | None = None  # the route index guidance started towards
    controller_model: FlyingWingController | None = None
    home: GeoPoint | None = None
    home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_commands: list[tuple[float, float]] = field(default_factory=list)  # (time, m)


def check_survey_mission(mission: Mission) -> None:
    """What can be checked before connecting: a DO_LAND_START with NAV_WAYPOINTs before it
    (SurveyJobError otherwise)."""
    body = mission.body
    land = [i for i, item in enumerate(body) if item.command == mavlink.MAV_CMD_DO_LAND_START]
    if not land:
        raise SurveyJobError("the mission has no DO_LAND_START: the companion hands the "
                             "landing back to the autopilot there, so it needs one")
    waypoints = [item for item in body[:land[0]] if item.command == CMD_NAV_WAYPOINT]
    if len(waypoints) < 2:
        raise SurveyJobError(f"the mission has {len(waypoints)} NAV_WAYPOINT before its "
                             f"DO_LAND_START (item {body[land[0]].seq}): the survey route "
                             "needs at least 2")


def plan_survey(mission: Mission, home_lat_deg: float, home_lon_deg: float, home_amsl_m: float,
                home_ned_m: tuple[float, float, float], terrain: Terrain | None) -> SurveyPlan:
    """The route (NAV_WAYPOINTs before DO_LAND_START), its lanes, and the survey height."""
    check_survey_mission(mission)
    land_start = [i.seq for i in mission.body if i.command == mavlink.MAV_CMD_DO_LAND_START]
    terrain_fn: Callable[[float, float], float] | None = (
        None if terrain is None else terrain.height_m)
    try:
        route = route_from_mission(mission, GeoPoint(home_lat_deg, home_lon_deg, home_amsl_m),
                                   home_amsl_m=home_amsl_m, terrain_amsl_m=terrain_fn)
    except CompanionError as exc:
        raise SurveyJobError(str(exc)) from None
    if len(route) < 2:
        raise SurveyJobError("the survey route needs at least 2 NAV_WAYPOINTs before "
                             "DO_LAND_START")
    heights = []
    for point in route:
        item = mission.items[point.seq]
        ground = terrain.height_m(item.x, item.y) if terrain is not None else home_amsl_m
        heights.append(point.waypoint.height_m - ground)
    heights.sort()
    agl = heights[len(heights) // 2]
    if not agl > 5.0:
        raise SurveyJobError(f"the survey flies {agl:.1f} m above the ground: too low for "
                             "its constraints (10 % of the height)")
    hn, he, _ = home_ned_m
    local = tuple(Waypoint(p.waypoint.north_m + hn, p.waypoint.east_m + he,
                           p.waypoint.height_m) for p in route)
    return SurveyPlan(mission, route, survey_lanes(mission, route), land_start[0], agl, local)


def build_controller(plan: SurveyPlan, settings: SurveyJobSettings) -> FlyingWingController:
    """The TRMPC (or plain MPC) with the survey's constraints: its height bound is 10 % of
    the survey's height above the terrain (docs/control.md §2)."""
    model_settings = ModelDesignSettings(
        cruise_airspeed_m_s=settings.guidance.speed_m_s,
        constraints=ConstraintSettings(height_above_terrain_m=plan.height_above_terrain_m))
    model = design_model(settings=model_settings)
    return FlyingWingController(design_controller(model, ControllerSettings(tube=settings.tube)))


async def read_rc_mapping(vehicle: Vehicle, timeout_s: float) -> ArduPlaneRcMapping:
    """ArduPlane's MANUAL chain from the vehicle's own parameters (RCMAP_*, RCn_*,
    MIXING_*, MAN_EXPO_*; the last three may be missing on older firmware: 0)."""
    values: dict[str, float] = {}

    async def read(name: str) -> float:
        if name not in values:
            value = await vehicle.get_parameter(name, timeout_s=timeout_s)
            if value is None:
                if name not in _OPTIONAL_RC:
                    raise VehicleError(f"the autopilot did not answer for parameter {name}: "
                                       "the RC override needs its RC calibration")
                value = _OPTIONAL_RC[name]
            values[name] = value
        return values[name]

    for name in ArduPlaneRcMapping.parameter_names():
        await read(name)
    for ch in {round(values[n]) for n in ("RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_THROTTLE")}:
        for name in ArduPlaneRcMapping.channel_parameter_names(ch):
            await read(name)
    try:
        return ArduPlaneRcMapping.from_parameters(values.__getitem__)
    except RcMappingError as exc:
        raise VehicleError(f"the autopilot's RC calibration: {exc}") from None


class _Watch:
    """The flight's progress from the autopilot's messages (receive callback): resolves
    `takeover` when the mission reaches the route's first waypoint, `finished` at the end."""

    def __init__(self, vehicle: Vehicle, runner: OffboardRunner, survey: SurveyController,
                 route_wire_seqs: tuple[int, ...], last_wire_seq: int, auto_mode: int,
                 max_duration_s: float, takeover_route_index: int = 0,
                 alignment: tuple[float, float] | None = None,
                 feasible_wait_s: float = 0.0) -> None:
        loop = asyncio.get_running_loop()
        self.vehicle = vehicle
        self.runner = runner
        self.survey = survey
        self.route_wire_seqs = route_wire_seqs
        self.first_wire_seq = route_wire_seqs[min(takeover_route_index,
                                                  len(route_wire_seqs) - 1)]
        self.alignment = alignment
        self.feasible_wait_us = feasible_wait_s * 1e6
        self.eligible_usec: int | None = None  # when on the run-in, aligned
        self.last_wire_seq = last_wire_seq
        self.auto_mode = auto_mode
        self.max_duration_us = max_duration_s * 1e6
        self.takeover: asyncio.Future[None] = loop.create_future()
        self.finished: asyncio.Future[tuple[JobOutcome, str]] = loop.create_future()
        self.phase = "takeoff"  # takeoff -> survey -> landing
        self.started = False
        self.current = 0
        self.reached: list[int] = []
        self.first_usec: int | None = None
        self.last_usec: int | None = None
        self.takeover_usec: int | None = None
        self.takeover_target: int | None = None
        self.ended_usec: int | None = None

    def finish(self, outcome: JobOutcome, reason: str) -> None:
        if not self.finished.done():
            self.ended_usec = self.last_usec
            self.finished.set_result((outcome, reason))
        if not self.takeover.done():
            self.takeover.cancel()

    def on_message(self, msg: Message) -> None:
        kind = msg.get_type()
        if kind == STATE_MESSAGE:
            t = int(msg.time_usec)
            if self.first_usec is None:
                self.first_usec = t
            self.last_usec = t
            if t - self.first_usec > self.max_duration_us:
                self.finish(JobOutcome.ABORTED, "the flight ran past "
                            f"{self.max_duration_us / 1e6:g} s of vehicle time")
            elif self.phase == "takeoff" and not self.takeover.done():
                self._before_takeover(t, msg)
        elif kind == "MISSION_CURRENT":
            self.current = max(self.current, int(msg.seq))
        elif kind == "MISSION_ITEM_REACHED":
            seq = int(msg.seq)
            self.reached.append(seq)
            self.current = max(self.current, seq + 1)
        elif kind == "STATUSTEXT":
            text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
            if msg.severity == mavlink.MAV_SEVERITY_EMERGENCY or text.startswith("CRASH"):
                self.finish(JobOutcome.ABORTED, f"the vehicle reported {text.strip()!r}")
        elif kind == "HEARTBEAT":
            self._on_heartbeat(msg)

    def _before_takeover(self, t: int, msg: Message) -> None:
        state = OdometryState.from_message(msg)
        self.survey.observe(state)
        if not self.started or self.current < self.first_wire_seq:
            return
        if self.current > self.route_wire_seqs[-1]:
            self.finish(JobOutcome.ABORTED, "the autopilot flew past the survey's last "
                        "waypoint before the state entered the controller's feasible set")
            return
        target = next(i for i, seq in enumerate(self.route_wire_seqs) if seq >= self.current)
        # aligned on the run-in, unless the autopilot is already past it
        if (self.alignment is not None and self.current == self.first_wire_seq
                and not self.survey.aligned(state, target, self.alignment)):
            return  # not yet: the autopilot is still turning onto the run-in
        if self.eligible_usec is None:
            self.eligible_usec = t
        if (not self.survey.can_take_over(state, target)
                and t - self.eligible_usec < self.feasible_wait_us):
            return  # not yet: e.g. still in the take-off's climb, or a gust
        # hold the next state: the take-over's mode change goes out before it is answered
        self.runner.reserve_hold()
        self.survey.start_at(target)
        self.takeover_usec = t
        self.takeover_target = target
        self.takeover.set_result(None)

    def _on_heartbeat(self, msg: Message) -> None:
        mode = int(msg.custom_mode)
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if not self.started:
            self.started = mode == self.auto_mode and armed
            return
        if self.phase == "survey":
            if not armed:
                self.finish(JobOutcome.ABORTED, "disarmed during the survey")
            return  # the runner watches its own mode (the pilot wins)
        if not armed:
            if self.phase == "landing" and (self.last_wire_seq in self.reached
                                            or self.current >= self.last_wire_seq):
                self.finish(JobOutcome.DONE, "survey flown; landed and disarmed")
            else:
                self.finish(JobOutcome.ABORTED, f"disarmed during the {self.phase}")
        elif mode != self.auto_mode:
            self.finish(JobOutcome.ABORTED, "the mode was changed to "
                        f"{self.vehicle.modes.describe(mode)} during the {self.phase}")

    def on_quiet(self, quiet: bool) -> None:
        if quiet:
            self.finish(JobOutcome.ABORTED, "the link went quiet: no heartbeat for "
                        f"{self.vehicle.settings.quiet_after_s:g} s")


def _seconds(usec: int | None) -> float | None:
    return None if usec is None else usec / 1e6


async def _survey(runner: OffboardRunner, survey: SurveyController, path: CommandPath,
                  handback: HandBack,
                  finished: asyncio.Future[tuple[JobOutcome, str]]) -> JobReport | None:
    """The companion's part, from the held take-over state to the hand-back; cut short
    (None) when the flight ends meanwhile (a crash, a disarm, the link)."""
    try:
        async with asyncio.TaskGroup() as group:
            task = group.create_task(runner.run(survey, path, handback, held=True))
            await asyncio.wait((task, finished), return_when=asyncio.FIRST_COMPLETED)
            if not task.done():  # the flight ended under the companion: stop commanding
                task.cancel()
    except ExceptionGroup as group_error:  # the job's own error (e.g. the controller's)
        raise group_error.exceptions[0] from None
    return None if task.cancelled() else task.result()


async def fly_survey(vehicle: Vehicle, runner: OffboardRunner, mission: Mission | None,
                     terrain: Terrain | None, settings: SurveyJobSettings,
                     on_step: Callable[[StepRecord], None] | None = None) -> SurveyReport:
    """The job of the module docstring. `mission` None: fly the one on board."""
    flavour = vehicle.flavour
    home = await vehicle.home()
    home_msg = vehicle.latest("HOME_POSITION")
    home_ned = (0.0, 0.0, 0.0) if home_msg is None else (
        float(home_msg.x), float(home_msg.y), float(home_msg.z))
    upload = mission is not None
    if mission is None:
        mission = await vehicle.download_mission()
    plan = plan_survey(mission, home.lat_deg, home.lon_deg, home.alt_amsl_m, home_ned, terrain)
    controller = build_controller(plan, settings)
    encoder: ActuatorEncoder
    path: CommandPath
    rc: ArduPlaneRcMapping | None = None
    if flavour is Flavour.PX4:
        encoder, path, auto = Px4ActuatorEncoder(), px4_offboard(), "AUTO.MISSION"
    else:
        rc = await read_rc_mapping(vehicle, settings.parameter_timeout_s)
        encoder, path, auto = ArduPlaneRcEncoder(rc), ardupilot_manual_rc(), "AUTO"

    last_hud: list[Message] = []

    def airspeed() -> float | None:
        """VFR_HUD's true airspeed when a new one came since the last step, else None."""
        hud = vehicle.latest("VFR_HUD")
        if hud is None or (last_hud and last_hud[0] is hud):
            return None
        last_hud[:] = [hud]
        return float(hud.airspeed)

    survey = SurveyController(controller, WaypointGuidance(plan.local_waypoints,
                                                           settings.guidance),
                              FlyingWingStateBuilder(home.alt_amsl_m, home_ned),
                              WindEstimator(settings.wind), encoder, airspeed, on_step,
                              settings.shaping,
                              [CameraStretch(lane.first, lane.last, lane.trigger_distance_m)
                               for lane in plan.lanes])
    report = SurveyReport(JobOutcome.ABORTED, "", plan, flavour.value, path.name,
                          "trmpc" if settings.tube else "mpc", records=survey.records,
                          controller_model=controller,
                          home=GeoPoint(home.lat_deg, home.lon_deg, home.alt_amsl_m),
                          home_ned_m=home_ned)
    if rc is not None:
        report.rc_mapping = {"mixing_gain": rc.mixing_gain, "roll_channel": rc.roll_channel,
                             "pitch_channel": rc.pitch_channel,
                             "throttle_channel": rc.throttle_channel}
    wire_of = {p.seq: vehicle.wire_seq(plan.mission, p.seq) for p in plan.route}
    land_wire = vehicle.wire_seq(plan.mission, plan.land_start_seq)
    last_wire = vehicle.wire_seq(plan.mission, len(plan.mission.items) - 1)
    watch = _Watch(vehicle, runner, survey, tuple(wire_of[p.seq] for p in plan.route),
                   last_wire, vehicle.modes.number(auto), settings.max_duration_s,
                   settings.takeover_route_index,
                   (settings.takeover_cross_track_m, settings.takeover_course_error_rad),
                   # the plain MPC has no tube feedback to capture an infeasible start
                   # (its fallback is the trim alone): it waits for a feasible state
                   settings.takeover_feasible_wait_s if settings.tube else math.inf)
    types = ["MISSION_ITEM_REACHED", "MISSION_CURRENT", "HEARTBEAT", "STATUSTEXT",
             STATE_MESSAGE]
    with contextlib.ExitStack() as stack:
        async with runner.hold():
            await vehicle.set_message_rate("VFR_HUD", settings.airspeed_rate_hz)
            if upload:
                await vehicle.upload_mission(plan.mission)
            stack.enter_context(vehicle.link.listen(types, watch.on_message,
                                                    source=vehicle.target))
            stack.callback(vehicle.add_quiet_callback(watch.on_quiet))
            await vehicle.arm()
            await vehicle.start_mission()
        bound_s = 2 * settings.max_duration_s + 60.0
        try:
            await asyncio.wait((watch.takeover, watch.finished), timeout=bound_s,
                               return_when=asyncio.FIRST_COMPLETED)
            if watch.takeover.done() and not watch.takeover.cancelled():
                watch.phase = "survey"
                job = await _survey(runner, survey, path, HandBack(auto, mission_item=land_wire),
                                    watch.finished)
                report.job = job
                watch.phase = "landing"
                if job is not None and (job.outcome is not JobOutcome.DONE
                                        or not job.handed_back):
                    watch.finish(JobOutcome.ABORTED, job.reason)
            done, _ = await asyncio.wait((watch.finished,), timeout=bound_s)
            if not done:
                watch.finish(JobOutcome.ABORTED, f"no end within {bound_s:g} s of wall time")
        finally:
            if not watch.finished.done():
                watch.finished.cancel()
            if not watch.takeover.done():
                watch.takeover.cancel()
    outcome, reason = watch.finished.result()
    report.outcome, report.reason = outcome, reason
    report.started_s = _seconds(watch.first_usec)
    report.takeover_s = _seconds(watch.takeover_usec)
    report.takeover_target = watch.takeover_target
    if report.job is not None:
        report.handback_s = report.job.ended_s
    report.ended_s = _seconds(watch.ended_usec)
    report.fallbacks = controller.fallbacks
    report.limited_steps = survey.limited_steps
    report.wind_fused = {"airspeed": survey.wind.fused_airspeed,
                         "sideslip": survey.wind.fused_sideslip,
                         "rejected": survey.wind.rejected}
    report.reached = list(watch.reached)
    report.camera_commands = list(survey.camera_commands)
    return report


__all__ = [
    "SurveyJobError",
    "SurveyJobSettings",
    "SurveyPlan",
    "SurveyReport",
    "build_controller",
    "check_survey_mission",
    "fly_survey",
    "plan_survey",
    "read_rc_mapping",
]

