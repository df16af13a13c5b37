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

5. With a work order (`work`, `companion.coop.work`): the route is planned over exactly its
   lanes, in its order, from their entry sides, and cut so that the rover parks in its last
   lane short of that lane's exit headland; every headland it enters is passed through the
   headland gate (`rover_gate`: asked ahead, a smooth stop short of it until granted, released
   inside the next lane), the gate's record in the report (`gate`).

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
from shapely.geometry import Point

from companion.control.rover import RoverController, RoverControllerSettings
from companion.control.rover_reference import RoverReference
from companion.coop.client import GateLostError
from companion.coop.gate import HeadlandGate, OpenGate
from companion.coop.work import WorkOrder
from companion.errors import CompanionError
from companion.jobs.rover_frames import MapFrames, local_origin
from companion.jobs.rover_gate import (
    GateSettings,
    HeadlandGating,
    HeadlandGeometryError,
    Visit,
    headland_visits,
)
from companion.jobs.rover_link import (
    WHEEL_MODES,
    RoverFeedback,
    RoverLinkController,
    RoverStepLog,
)
from companion.jobs.rover_route import RoverRoute
from companion.planning.cooperative import Headland, HeadlandKey, read_headlands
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
    #: with a work order: the headland gate's geometry and speeds (`rover_gate`)
    gate: GateSettings = field(default_factory=GateSettings)
    #: the ramp to rest where a route is cut (its last lanes, or parked in the last lane)
    controller_accel_m_s2: float = 0.5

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
    #: the headland gate's record (`rover_gate.HeadlandGating.summary`), None without a work
    #: order
    gate: dict[str, Any] | None = None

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


def plan_from(vmap: VineyardMap, pose_map: tuple[float, float, float], seed: int,
              work: WorkOrder | None = None) -> tuple[RoverRoute, dict[str, Any], Any]:
    """Plan the whole route from a map-CRS pose (blocking: run it in a thread) — over the
    work order's lanes in its order and entry sides when given, else over every lane in the
    planner's order. Returns the route, its route.json content and the plan (for
    `companion.planning.write_outputs`)."""
    from companion.planning.outputs import route_json
    from companion.planning.route import plan_route

    start = np.array([pose_map[0] - vmap.origin_xy[0], pose_map[1] - vmap.origin_xy[1],
                      pose_map[2]])
    order = None if work is None else list(zip(work.lanes, work.entry_sides, strict=True))
    plan = plan_route(vmap, np.random.default_rng(seed), start, lane_order=order)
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
                      on_planned: Any = None, mission: Mission | None = None,
                      work: WorkOrder | None = None, gate: HeadlandGate | None = None
                      ) -> RoverReport:
    """The job (module docstring). `route`: a planned route to drive (else one is planned from
    where the rover is) and `mission` its route.waypoints (uploaded before the drive; with a
    planned route, the plan's own); `on_planned(data, plan)` hears a route planned here (to
    write its files). `work`: plan over the work order's lanes (`companion.coop.work`), park
    at the end of the last one short of its headland, and pass every headland through `gate`
    (`rover_gate`; None: `OpenGate`). Raises `RoverJobError` when it cannot start; after the
    start everything ends in the report."""
    s = settings if settings is not None else RoverJobSettings()
    if vmap.crs is None:
        raise RoverJobError(f"{vmap.source}: the map has no CRS (local metres): the rover's "
                            "position cannot be put on it")
    if work is not None and route is not None:
        raise RoverJobError("a work order is driven on a route planned from where the rover "
                            "stands, not on a given route")
    state = await _first_state(vehicle, s.state_wait_s)
    frames = await _frames(vehicle, vmap)
    pose = _pose_on_map(frames, state)
    headlands: tuple[Headland, ...] = ()
    if work is not None:
        gate = gate if gate is not None else OpenGate()
        try:
            headlands = read_headlands(vmap)
        except PlanningError as exc:
            raise RoverJobError(str(exc)) from None
        # standing in a headland: ask for it before planning (sim time runs meanwhile)
        here = _headland_at(headlands, vmap, pose, s.gate.margin_m)
        if here is not None:
            gate.request(here)
            await _sync(gate)
    planned = route is None
    planning_s = None
    if route is None:
        t0 = time.perf_counter()
        try:
            planned_route, data, plan = await asyncio.to_thread(plan_from, vmap, pose, s.seed,
                                                                work)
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
    gating: HeadlandGating | None = None
    if work is not None:
        assert gate is not None
        try:
            route, ref, local_s, visits = _park_in_last_lane(route, frames, vmap, headlands,
                                                             s, local_s)
        except HeadlandGeometryError as exc:
            raise RoverJobError(f"the route planned for the work order: {exc}") from None
        gating = HeadlandGating(visits, gate, s.gate, float(np.abs(route.speed_m_s).max()))
    feedback = RoverFeedback()
    slip = _SlipLog()
    link = RoverLinkController(RoverController(ref, s.controller), feedback, wheels=s.wheels,
                               gating=gating)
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
        path = default_path(vehicle.flavour, vehicle.kind)
        if gating is None:
            job = await runner.run(link, path, HandBack(mode))
        else:
            assert gate is not None
            syncer = _GateSync(runner, gate)
            gating.on_sync = syncer.wake
            try:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(syncer.serve())
                    try:
                        job = await runner.run(link, path, HandBack(mode))
                    finally:
                        syncer.stop()
            except ExceptionGroup as group_error:  # the job's own (e.g. the controller's)
                raise group_error.exceptions[0] from None
    lanes = lanes_driven(route, local_s, link.log, s)
    outcome, reason = job.outcome, job.reason
    missing = [ln for ln in lanes if not ln.driven]
    if gating is not None and gating.failure is not None:
        outcome, reason = JobOutcome.ABORTED, f"{gating.failure}; stopped short of it"
    elif outcome is JobOutcome.DONE and missing:
        outcome = JobOutcome.ABORTED
        reason = (f"{len(missing)} of {len(lanes)} lane(s) not driven: " + "; ".join(
            f"lane {ln.lane}: {ln.reason}" for ln in missing[:3]))
    elif outcome is JobOutcome.DONE:
        reason = (f"{len(lanes)} lane(s) driven, {route.length_m:.0f} m; back in {mode}")
    gate_record = None
    if gating is not None:
        gate_record = gating.summary([_lane_of(route, v.i_in) for v in gating.visits])
    return RoverReport(outcome, reason, route, planned, planning_s, pose, frames, local_s,
                       link.log.array(), slip.array(), lanes, job, gate_record)


def _headland_at(headlands: tuple[Headland, ...], vmap: VineyardMap,
                 pose: tuple[float, float, float], margin_m: float) -> HeadlandKey | None:
    x, y = pose[0] - vmap.origin_xy[0], pose[1] - vmap.origin_xy[1]
    for h in headlands:
        if h.area.buffer(margin_m).contains(Point(x, y)):
            return h.key
    return None


#: how long a held state waits for the gate's answer: less than the loop runner's 3 s without
#: a state (RunnerSettings.state_timeout_s), after which it would give the job up
SYNC_WAIT_S = 2.0


async def _sync(gate: HeadlandGate) -> None:
    """A networked gate's round trip (`GateClient.sync`; OpenGate has none); a gate that does
    not answer is lost, which the rover's gating turns into a stop short of the headland."""
    sync = getattr(gate, "sync", None)
    if sync is not None:
        with contextlib.suppress(GateLostError):
            await sync(SYNC_WAIT_S)


def _park_in_last_lane(route: RoverRoute, frames: MapFrames, vmap: VineyardMap,
                       headlands: tuple[Headland, ...], s: RoverJobSettings,
                       local_s: FloatArray
                       ) -> tuple[RoverRoute, RoverReference, FloatArray, tuple[Visit, ...]]:
    """The route's headland visits; the route cut where the last lane would enter its exit
    headland (`stop_short_m` before it, at rest), so that the rover parks in its last lane and
    holds no headland at the end."""
    visits = headland_visits(route.x_m, route.y_m, local_s, vmap.origin_xy, headlands, s.gate)
    last_lane = route.lanes[-1]
    if visits and visits[-1].i_in > last_lane.i0:
        stop = visits[-1].stop_s_m
        end = int(np.searchsorted(local_s, stop, side="right")) - 1
        route = route.cut(max(end, last_lane.i0 + 1), s.controller_accel_m_s2,
                          parked="in its last lane, short of its exit headland")
        ref, local_s = local_reference(route, frames)
        visits = visits[:-1]
    else:
        ref, _ = local_reference(route, frames)
    return route, ref, local_s, visits


def _lane_of(route: RoverRoute, index: int) -> dict[str, Any] | None:
    """The lane a visit leads into (the first lane segment at or after `index`)."""
    for seg in route.segments:
        if seg.kind == "lane" and seg.i1 >= index:
            return {"parcel": seg.parcel, "lane": seg.lane}
    return None


class _GateSync:
    """Holds the answer to the SITL's next state while the gate is asked (`rover_gate`'s
    determinism): `wake` from the step (the receive callback) reserves the hold; `serve`
    takes it over at once and keeps it until `gate.sync()` has answered."""

    def __init__(self, runner: OffboardRunner, gate: HeadlandGate) -> None:
        self.runner = runner
        self.gate = gate
        self._event = asyncio.Event()
        self._reserved = False
        self._stopped = False
        self.holds = 0

    def wake(self) -> None:
        if not self._reserved and not self._stopped:
            self.runner.reserve_hold()
            self._reserved = True
            self._event.set()

    def stop(self) -> None:
        self._stopped = True
        self._event.set()

    async def serve(self) -> None:
        while True:
            await self._event.wait()
            self._event.clear()
            if self._reserved:
                async with self.runner.hold():  # takes the reservation over
                    self._reserved = False
                    self.holds += 1
                    if not self._stopped:
                        await _sync(self.gate)
            if self._stopped:
                return


__all__ = ["LaneResult", "RoverJobError", "RoverJobSettings", "RoverReport",
           "RoverRouteMismatch", "drive_route", "hold_mode", "lanes_driven",
           "local_reference", "plan_from"]
