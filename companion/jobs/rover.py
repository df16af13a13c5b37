"""The 4WS rover's job: plan a route from wherever the rover is (or take a planned one), drive
it offboard through the rows, stop, and hand the rover back to its autopilot's HOLD.

1. Where the rover is: its first ODOMETRY, in the autopilot's local NED frame, whose origin
   comes from HOME_POSITION (home's lat/lon and its local position); the map's CRS and that
   frame are converted through lat/lon (`rover_frames`).
2. The route: planned here from that pose (`companion.planning.plan_route`, in a worker thread
   while the loop runner answers every state stamp-only, so a lockstep SITL keeps stepping; the
   rover stands disarmed meanwhile), or read from a `companion plan` folder (`--route`), whose
   start must then be where the rover is. Optionally only its first lanes (`lanes`), the speed
   ramped to rest at the last one's end.
3. The route's mission (route.waypoints: the reference thinned to a 5 cm corridor, speed
   changes and reversing, `companion.planning.outputs.route_mission`) uploaded, so that the
   autopilot and any ground station show where the rover is going (the whole route, also when
   only its first lanes are driven); the autopilot does not fly it: the companion drives.
   Arming in the autopilot's HOLD (ArduPilot HOLD, PX4 AUTO.LOITER), inside the runner's
   `hold()`, then the drive: the runner enters offboard as the flavour takes it (ArduPilot
   GUIDED; PX4 OFFBOARD after half a second of setpoints) and answers every ODOMETRY with
   SET_ACTUATOR_CONTROL_TARGET from `rover_link.RoverLinkController` (the paper's steering law
   and wheel-speed QP, `companion.control`), until the end of the route is reached and the rover
   stands still; then back to HOLD. The pilot wins: another mode on the heartbeat ends it at once.
4. Which lanes were driven: a lane counts when the rover's projection on the reference went from
   the lane's start to its end (`end_tolerance_m`) staying within `lane_tolerance_m` of it. Done
   when every lane of the route (as driven: the first `lanes` with that option) was.

Every time is the vehicle's (the states' time_usec); nothing here reads the wall clock except
to report how long planning took.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.rover import RoverController, RoverControllerSettings
from companion.control.rover_reference import RoverReference
from companion.errors import CompanionError
from companion.jobs.rover_frames import MapFrames, local_origin
from companion.jobs.rover_link import (
    WHEEL_MODES,
    RoverFeedback,
    RoverLinkController,
    RoverStepLog,
)
from companion.jobs.rover_route import RoverRoute
from companion.planning.errors import PlanningError
from companion.planning.mapdata import VineyardMap
from companion.planning.outputs import route_mission
from companion.services.offboard import (
    STATE_MESSAGE,
    HandBack,
    JobOutcome,
    JobReport,
    OdometryState,
    OffboardRunner,
    default_path,
)
from companion.vehicle import Vehicle
from mission_io.errors import LinkTimeoutError
from mission_io.mission import Mission
from mission_io.modes import Flavour

Message = Any
FloatArray = NDArray[np.float64]
FEEDBACK = ("ACTUATOR_OUTPUT_STATUS", "WHEEL_DISTANCE")
SLIP_NAMES = ("SLIP_FL", "SLIP_FR", "SLIP_RL", "SLIP_RR")


class RoverJobError(CompanionError, RuntimeError):
    """The rover's job cannot start: no state from the vehicle, a route that does not start
    where the rover is, a start the planner refuses (the reason in one line)."""


class RoverRouteMismatch(RoverJobError, ValueError):
    """`--route` does not start where the rover is (bad input: plan from here instead)."""


@dataclass(frozen=True)
class RoverJobSettings:
    """- `wheels`: "qp" (the wheel-speed QP) or "equal" (every wheel at the CoG speed: the
      baseline);
    - `seed`: the planner's random seed;
    - `lanes`: drive only the route's first `lanes` lanes (None: all);
    - `lane_tolerance_m`, `end_tolerance_m`: when a lane counts as driven (module docstring);
    - `start_tolerance_m`, `start_heading_tolerance_deg`: how far from a `--route`'s start the
      rover may stand (the controller joins the reference from there);
    - `feedback_rate_hz`: ACTUATOR_OUTPUT_STATUS is asked for at this rate (the measured
      steering the QP needs, every state);
    - `state_wait_s`: how long to wait for the first state and HOME_POSITION (wall clock).
    """

    wheels: str = "qp"
    seed: int = 1
    lanes: int | None = None
    lane_tolerance_m: float = 0.5
    end_tolerance_m: float = 0.1
    start_tolerance_m: float = 1.0
    start_heading_tolerance_deg: float = 30.0
    feedback_rate_hz: float = 50.0
    state_wait_s: float = 5.0
    controller: RoverControllerSettings = field(default_factory=RoverControllerSettings)

    def __post_init__(self) -> None:
        if self.wheels not in WHEEL_MODES:
            raise RoverJobError(f"wheels must be one of {', '.join(WHEEL_MODES)}, got "
                                f"{self.wheels!r}")
        if self.lanes is not None and (isinstance(self.lanes, bool) or self.lanes < 1):
            raise RoverJobError(f"lanes must be >= 1, got {self.lanes!r}")
        for name in ("lane_tolerance_m", "end_tolerance_m", "start_tolerance_m",
                     "start_heading_tolerance_deg", "feedback_rate_hz", "state_wait_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise RoverJobError(f"{name} must be > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class LaneResult:
    lane: int
    parcel: int | None
    driven: bool
    reason: str


@dataclass(frozen=True, eq=False)
class RoverReport:
    """How the drive went. `route` is what was driven (map CRS), `local_s_m` its arc length in
    the local frame at every sample (what the controller's projection counts), `log` every
    control step (`rover_link.STEP_COLUMNS`, local frame), `slip` the vehicle's own slip
    figures if it sends them (time_s and SLIP_FL..RR per row)."""

    outcome: JobOutcome
    reason: str
    route: RoverRoute
    planned: bool
    planning_s: float | None
    planned_from: tuple[float, float, float]  # map CRS x, y and theta where the rover stood
    frames: MapFrames
    local_s_m: FloatArray
    log: FloatArray
    slip: FloatArray
    lanes: tuple[LaneResult, ...]
    job: JobReport | None

    @property
    def lanes_driven(self) -> int:
        return sum(1 for ln in self.lanes if ln.driven)


class _SlipLog:
    """SLIP_FL..SLIP_RR NAMED_VALUE_FLOATs (the vehicle's own per-wheel slip ratio), one row per
    time_boot_ms with every wheel's latest value."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float, float, float]] = []
        self._t: int | None = None
        self._values: dict[str, float] = {}

    def on_message(self, msg: Message) -> None:
        name = msg.name
        name = (name.decode(errors="replace") if isinstance(name, bytes) else str(name)).rstrip(
            "\x00")
        if name not in SLIP_NAMES:
            return
        t = int(msg.time_boot_ms)
        if self._t is not None and t != self._t:
            self._flush()
        self._t = t
        self._values[name] = float(msg.value)

    def _flush(self) -> None:
        if self._t is not None and len(self._values) == len(SLIP_NAMES):
            v = self._values
            self.rows.append((self._t / 1e3, v["SLIP_FL"], v["SLIP_FR"], v["SLIP_RL"],
                              v["SLIP_RR"]))
        self._values = {}

    def array(self) -> FloatArray:
        self._flush()
        self._t = None
        return np.asarray(self.rows, float).reshape(-1, 5)


def hold_mode(vehicle: Vehicle) -> str:
    """The rover's HOLD: ArduRover HOLD, PX4 AUTO.LOITER."""
    return "AUTO.LOITER" if vehicle.flavour is Flavour.PX4 else "HOLD"


async def _first_state(vehicle: Vehicle, wait_s: float) -> OdometryState:
    msg = vehicle.latest(STATE_MESSAGE)
    if msg is None:
        try:
            msg = await vehicle.link.wait_message([STATE_MESSAGE], source=vehicle.target,
                                                  timeout_s=wait_s)
        except LinkTimeoutError:
            raise RoverJobError(f"no {STATE_MESSAGE} from the rover within {wait_s:g} s: "
                                "where it is is not known") from None
    return OdometryState.from_message(msg)


async def _frames(vehicle: Vehicle, vmap: VineyardMap) -> MapFrames:
    msg = vehicle.latest("HOME_POSITION")
    if msg is None:
        msg = await vehicle.request_message("HOME_POSITION")
    origin = local_origin(msg.latitude / 1e7, msg.longitude / 1e7, float(msg.x), float(msg.y),
                          msg.altitude / 1000.0)
    assert vmap.crs is not None  # checked by the caller
    return MapFrames(vmap.crs, origin)


def _pose_on_map(frames: MapFrames, state: OdometryState) -> tuple[float, float, float]:
    north, east, _ = state.position_m
    w, x, y, z = state.quaternion
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    e, n = np.array([east]), np.array([north])
    mx, my = frames.map_from_local(e, n)
    th = frames.map_heading(e, n, np.array([math.pi / 2.0 - yaw]))
    return float(mx[0]), float(my[0]), float(th[0])


def plan_from(vmap: VineyardMap, pose_map: tuple[float, float, float], seed: int
              ) -> tuple[RoverRoute, dict[str, Any], Any]:
    """Plan the whole route from a map-CRS pose (blocking: run it in a thread). Returns the
    route, its route.json content and the plan (for `companion.planning.write_outputs`)."""
    from companion.planning.outputs import route_json
    from companion.planning.route import plan_route

    start = np.array([pose_map[0] - vmap.origin_xy[0], pose_map[1] - vmap.origin_xy[1],
                      pose_map[2]])
    plan = plan_route(vmap, np.random.default_rng(seed), start)
    data = route_json(plan)
    return RoverRoute.from_json(data, "planned from where the rover stood"), data, plan


def _check_start(route: RoverRoute, pose: tuple[float, float, float],
                 settings: RoverJobSettings) -> None:
    off = math.hypot(route.x_m[0] - pose[0], route.y_m[0] - pose[1])
    turn = abs(math.degrees((route.theta_rad[0] - pose[2] + math.pi) % (2 * math.pi) - math.pi))
    if off > settings.start_tolerance_m or turn > settings.start_heading_tolerance_deg:
        raise RoverRouteMismatch(
            f"--route {route.source}: it starts {off:.1f} m and {turn:.0f} deg from where the "
            f"rover stands (at most {settings.start_tolerance_m:g} m and "
            f"{settings.start_heading_tolerance_deg:g} deg): leave --route out to plan from "
            "here")


def local_reference(route: RoverRoute, frames: MapFrames) -> tuple[RoverReference, FloatArray]:
    """The route's reference in the local frame (x east, y north) and its arc length there."""
    east, north = frames.local_from_map(route.x_m, route.y_m)
    theta = frames.local_heading(route.x_m, route.y_m, route.theta_rad)
    ref = RoverReference.from_arrays(route.t_s, east, north, theta, route.speed_m_s,
                                     route.curvature_1_m, route.sideslip_rad)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(east), np.diff(north)))])
    return ref, s


def lanes_driven(route: RoverRoute, local_s_m: FloatArray, log: RoverStepLog | FloatArray,
                 settings: RoverJobSettings) -> tuple[LaneResult, ...]:
    """Which lanes of `route` the logged steps drove (module docstring, step 4)."""
    from companion.jobs.rover_link import STEP_COLUMNS

    rows = log.array() if isinstance(log, RoverStepLog) else log
    s = rows[:, STEP_COLUMNS.index("s_m")] if len(rows) else np.zeros(0)
    lat = rows[:, STEP_COLUMNS.index("lateral_error_m")] if len(rows) else np.zeros(0)
    out = []
    for seg in route.lanes:
        s0, s1 = float(local_s_m[seg.i0]), float(local_s_m[seg.i1])
        inside = (s >= s0) & (s <= s1)
        reached = bool(s.size) and float(s.max()) >= s1 - settings.end_tolerance_m
        worst = float(np.abs(lat[inside]).max()) if inside.any() else math.inf
        if not reached:
            done_m = float(np.clip(s.max() if s.size else s0, s0, s1) - s0)
            out.append(LaneResult(int(seg.lane or 0), seg.parcel, False,
                                  f"{done_m:.1f} of {s1 - s0:.1f} m driven"))
        elif worst > settings.lane_tolerance_m:
            out.append(LaneResult(int(seg.lane or 0), seg.parcel, False,
                                  f"left the lane's line by {worst:.2f} m"))
        else:
            out.append(LaneResult(int(seg.lane or 0), seg.parcel, True,
                                  f"driven, at most {worst:.3f} m off"))
    return tuple(out)


async def drive_route(vehicle: Vehicle, runner: OffboardRunner, vmap: VineyardMap,
                      route: RoverRoute | None = None,
                      settings: RoverJobSettings | None = None,
                      on_planned: Any = None, mission: Mission | None = None) -> RoverReport:
    """The job (module docstring). `route`: a planned route to drive (else one is planned from
    where the rover is) and `mission` its route.waypoints (uploaded before the drive; with a
    planned route, the plan's own); `on_planned(data, plan)` hears a route planned here (to
    write its files). Raises `RoverJobError` when it cannot start; after the start everything
    ends in the report."""
    s = settings if settings is not None else RoverJobSettings()
    if vmap.crs is None:
        raise RoverJobError(f"{vmap.source}: the map has no CRS (local metres): the rover's "
                            "position cannot be put on it")
    state = await _first_state(vehicle, s.state_wait_s)
    frames = await _frames(vehicle, vmap)
    pose = _pose_on_map(frames, state)
    planned = route is None
    planning_s = None
    if route is None:
        t0 = time.perf_counter()
        try:
            planned_route, data, plan = await asyncio.to_thread(plan_from, vmap, pose, s.seed)
        except PlanningError as exc:
            raise RoverJobError(f"no route from where the rover stands ({pose[0]:.2f}, "
                                f"{pose[1]:.2f} in {frames.crs.to_string()}): {exc}") from None
        planning_s = time.perf_counter() - t0
        route = planned_route
        mission = route_mission(plan)
        if on_planned is not None:
            on_planned(data, plan)
    else:
        _check_start(route, pose, s)
    if s.lanes is not None:
        route = route.first_lanes(min(s.lanes, len(route.lanes)))
    ref, local_s = local_reference(route, frames)
    feedback = RoverFeedback()
    slip = _SlipLog()
    link = RoverLinkController(RoverController(ref, s.controller), feedback, wheels=s.wheels)
    mode = hold_mode(vehicle)
    job: JobReport | None = None
    with contextlib.ExitStack() as stack:
        stack.enter_context(vehicle.link.listen(list(FEEDBACK), feedback.on_message,
                                                source=vehicle.target))
        stack.enter_context(vehicle.link.listen(["NAMED_VALUE_FLOAT"], slip.on_message,
                                                source=vehicle.target))
        async with runner.hold():
            if mission is not None:
                await vehicle.upload_mission(mission)
            await vehicle.set_message_rate("ACTUATOR_OUTPUT_STATUS", s.feedback_rate_hz)
            await vehicle.set_mode(mode)
            await vehicle.arm()
        job = await runner.run(link, default_path(vehicle.flavour, vehicle.kind),
                               HandBack(mode))
    lanes = lanes_driven(route, local_s, link.log, s)
    outcome, reason = job.outcome, job.reason
    missing = [ln for ln in lanes if not ln.driven]
    if outcome is JobOutcome.DONE and missing:
        outcome = JobOutcome.ABORTED
        reason = (f"{len(missing)} of {len(lanes)} lane(s) not driven: " + "; ".join(
            f"lane {ln.lane}: {ln.reason}" for ln in missing[:3]))
    elif outcome is JobOutcome.DONE:
        reason = (f"{len(lanes)} lane(s) driven, {route.length_m:.0f} m; back in {mode}")
    return RoverReport(outcome, reason, route, planned, planning_s, pose, frames, local_s,
                       link.log.array(), slip.array(), lanes, job)


__all__ = ["LaneResult", "RoverJobError", "RoverJobSettings", "RoverReport",
           "RoverRouteMismatch", "drive_route", "hold_mode", "lanes_driven",
           "local_reference", "plan_from"]
