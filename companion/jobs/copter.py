"""The quadrotor's in-row flight under the companion's linear MPC (issue 10; paper §4.2).

`fly_copter_map`: the vehicle's home → the flight planned over the map folder
(`copter_plan.plan_copter_flight`: route, DEM, canopy, reference, the return checked) → armed
on the ground at home → offboard through the loop runner, one MPC step per ODOMETRY state:

* PX4 flavour: OFFBOARD, `SET_ACTUATOR_CONTROL_TARGET` group 0 — the wrench itself, normalised
  torques and thrust (`copter_setpoints.actuator_control_target`; PX4 before 1.14 and our SITL);
* ArduPilot flavour: GUIDED, `SET_ATTITUDE_TARGET` — the same wrench through the autopilot's
  attitude and rate loops (`copter_setpoints.RateBridge`: the attitude it has, the body-rate
  feed-forward that makes its rate loop give the MPC's torque) and the collective normalised
  to the four motors' maximum (a real ArduCopter reads that thrust as thrust only with
  GUID_OPTIONS bit 3 set, see docs/control_copter.md §6);

from take-off at home through the lanes, the climb and the diagonal return to the landing at
home; then handed back to the autopilot's landing mode (LAND / AUTO.LAND: on the ground it
holds the motors at idle) and disarmed. Done once disarmed within `home_tolerance_m` of home.
Aborted with the reason when the runner's job was (the pilot took over, the link went quiet),
or the vehicle ends up elsewhere.

The MPC's input is the ODOMETRY state (position in the local NED frame, whose origin is home;
velocity and body rates in the body frame, FRD, rotated here into NED for the velocity).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.control.copter_mpc import CopterController, CopterPlanSource
from companion.control.copter_setpoints import (
    RateBridge,
    actuator_control_target,
    attitude_target_via_rates,
)
from companion.coop.gate import HeadlandGate, OpenGate
from companion.coop.work import WorkOrder
from companion.errors import CompanionError, VehicleTimeoutError
from companion.guidance.copter_reference import CopterReferenceSettings
from companion.jobs.copter_gate import (
    GateCursor,
    GateEvent,
    GateSettings,
    ReferenceBook,
    build_book,
    headlands_in_frame,
)
from companion.jobs.copter_plan import CopterPlan, plan_copter_flight
from companion.planning.cooperative import read_headlands
from companion.planning.copter import CopterProfile
from companion.planning.errors import MapFolderError
from companion.services.offboard import (
    HandBack,
    JobOutcome,
    OdometryState,
    OffboardRunner,
    ardupilot_guided,
    px4_offboard,
)
from companion.vehicle import Vehicle
from mission_io.geo import GeoPoint
from mission_io.modes import Flavour, VehicleKind

Message = Any


class CopterJobError(CompanionError, ValueError):
    """A copter job that cannot be flown as asked (the wrong vehicle kind)."""


@dataclass(frozen=True)
class CopterJobSettings:
    """- `profile`, `reference`: the route's and the reference's settings;
    - `home_tolerance_m`: the landing counts as at home within this (horizontal);
    - `disarm_timeout_s`: how long (wall clock) the autopilot may take to disarm;
    - `gate`: where and how it holds short of a headland (`copter_gate`)."""

    profile: CopterProfile = field(default_factory=CopterProfile)
    reference: CopterReferenceSettings = field(default_factory=CopterReferenceSettings)
    home_tolerance_m: float = 0.5
    disarm_timeout_s: float = 30.0
    gate: GateSettings = field(default_factory=GateSettings)

    def __post_init__(self) -> None:
        for name in ("home_tolerance_m", "disarm_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise CopterJobError(f"CopterJobSettings.{name} must be > 0, got {value!r}")


def state_vector(state: OdometryState) -> np.ndarray:
    """The MPC's 12-state (`companion/control/quadrotor.py`: NED position, NED velocity, ZYX
    Euler angles, body rates) from an ODOMETRY state."""
    w, x, y, z = state.quaternion
    norm = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    v = np.asarray(state.velocity_m_s, float)
    if state.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:
        # body -> NED: the rotation matrix of the unit quaternion
        r = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        v = r @ v
    return np.array([*state.position_m, *v, roll, pitch, yaw, *state.rates_rad_s], float)


@dataclass(eq=False)
class CopterSteps:
    """Every commanded step, as the companion saw and commanded it."""

    times_s: list[float] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)
    inputs: list[np.ndarray] = field(default_factory=list)
    reference_index: list[int] = field(default_factory=list)  # of the nominal reference
    #: off the nominal's timing: braking for, hovering short of, or leaving a held headland
    holding: list[bool] = field(default_factory=list)
    plans: list[CopterPlanSource] = field(default_factory=list)
    solve_times_s: list[float] = field(default_factory=list)
    #: this process's CPU time (s) at the first and the last commanded step
    cpu_first_s: float | None = None
    cpu_last_s: float | None = None


class CopterMpcController:
    """The runner's controller: one MPC step per state, the messages for the flavour; done
    once the reference has ended (on the ground at home). With a `GateCursor`, the sample
    the MPC tracks is the cursor's (`copter_gate`: holding short of a headland until the gate
    grants it); without one, the nominal reference's, by time."""

    def __init__(self, mpc: CopterController, plan: CopterPlan, flavour: Flavour,
                 target: tuple[int, int], cursor: GateCursor | None = None) -> None:
        self.mpc = mpc
        self.plan = plan
        self.flavour = flavour
        self.target = target
        self.cursor = cursor
        self.steps = CopterSteps()
        self._start_s: float | None = None
        self._samples = plan.reference.trajectory.samples
        self._dt_s = plan.reference.trajectory.dt_s
        self._done = False
        p = mpc.design.params
        self.bridge = RateBridge(inertia_kg_m2=(p.jx_kg_m2, p.jy_kg_m2, p.jz_kg_m2))

    @property
    def done(self) -> bool:
        return self._done

    def step(self, state: OdometryState) -> Sequence[Message]:
        t = state.time_s
        c = self.cursor
        if self._start_s is None:
            self._start_s = t
            trajectory = (self.plan.reference.trajectory if c is None
                          else c.book.trajectory)
            self.mpc.set_trajectory(trajectory, start_time_s=t)
        s = self.steps
        s.cpu_last_s = time.process_time()
        if s.cpu_first_s is None:
            s.cpu_first_s = s.cpu_last_s
        x = state_vector(state)
        count = round((t - self._start_s) / self._dt_s)
        if c is None:
            index, nominal, holding = count, count, False
        else:
            index, nominal, holding = c.step(count, t, float(x[0]), float(x[1]))
        command, status = self.mpc.control(x, self._start_s + index * self._dt_s)
        s.times_s.append(t)
        s.states.append(x)
        s.inputs.append(command.inputs)
        s.reference_index.append(min(nominal, self._samples - 1) if c is not None
                                 else status.reference_index)
        s.holding.append(holding)
        s.plans.append(status.plan)
        s.solve_times_s.append(status.solve_time_s)
        if not holding and nominal >= self._samples:
            self._done = True
        if self.flavour is Flavour.PX4:
            return [actuator_control_target(command, state.time_usec, *self.target)]
        return [attitude_target_via_rates(command, state.quaternion, state.rates_rad_s,
                                          state.time_usec // 1000, *self.target,
                                          self.bridge)]


@dataclass(frozen=True, eq=False)
class CopterReport:
    """How the flight ended (vehicle times, s) and what was flown."""

    outcome: JobOutcome
    reason: str
    plan: CopterPlan | None
    steps: CopterSteps
    fallbacks: int
    started_s: float | None
    ended_s: float | None
    landed_from_home_m: float | None
    gate_events: tuple[GateEvent, ...] = ()


async def _disarm(vehicle: Vehicle, runner: OffboardRunner, timeout_s: float) -> None:
    """Disarmed on the ground after the hand-back to the landing mode: that mode finishes the
    touch-down and disarms by itself (ArduCopter LAND, PX4 COM_DISARM_LAND) — the map's DEM
    the reference lands on may stand a little above the ground the vehicle meets, where an
    immediate DISARM is refused ("in flight") — and only if it has not within `timeout_s`
    is the disarm asked for."""
    try:
        await vehicle.wait_heartbeat(lambda hb: not hb.armed, "disarmed", timeout_s=timeout_s)
    except VehicleTimeoutError:
        async with runner.hold():
            await vehicle.disarm(confirm=False)
        await vehicle.wait_heartbeat(lambda hb: not hb.armed, "disarmed", timeout_s=timeout_s)


def landing_mode(vehicle: Vehicle) -> str:
    return "AUTO.LAND" if vehicle.flavour is Flavour.PX4 else "LAND"


async def fly_copter_map(vehicle: Vehicle, runner: OffboardRunner, map_dir: str | Path,
                         settings: CopterJobSettings | None = None,
                         on_planned: Callable[[CopterPlan], None] | None = None,
                         work: WorkOrder | None = None,
                         gate: HeadlandGate | None = None) -> CopterReport:
    """Plan over `map_dir` from the vehicle's home (the lanes of the work order `work`, or
    every lane), fly it, land and disarm (module docstring), holding short of each headland
    until `gate` grants it (`copter_gate`; default `OpenGate`: alone in the field). The
    planner's errors (`CopterPlanError`, `PlanningError`, `CopterGateError`) propagate: bad
    input, raised before anything is armed."""
    s = settings or CopterJobSettings()
    if vehicle.kind is not VehicleKind.COPTER:
        raise CopterJobError(f"the copter's job cannot fly a {vehicle.kind.value}")
    if work is not None and work.vehicle != "copter":
        raise CopterJobError(f"the work order is the {work.vehicle}'s, not the copter's")
    the_gate: HeadlandGate = gate if gate is not None else OpenGate()
    home = await vehicle.home()
    where = GeoPoint(home.lat_deg, home.lon_deg, home.alt_amsl_m)
    order = None if work is None else list(zip(work.lanes, work.entry_sides, strict=True))
    # the reference starts at the yaw the vehicle stands on (a hand-over from the current
    # state; docs/control_copter.md §11), its first leg's heading when no state came yet
    odometry = vehicle.latest("ODOMETRY")
    yaw0 = None if odometry is None else float(
        state_vector(OdometryState.from_message(odometry))[8])
    plan = await asyncio.to_thread(plan_copter_flight, map_dir, where, s.profile, s.reference,
                                   order, initial_yaw_rad=yaw0)
    if on_planned is not None:
        on_planned(plan)
    mpc = await asyncio.to_thread(CopterController.build)
    book = await asyncio.to_thread(headland_book, plan, mpc.design.settings.horizon, s.gate,
                                   isinstance(the_gate, OpenGate))
    cursor = None if book is None else GateCursor(book, the_gate)
    controller = CopterMpcController(mpc, plan, vehicle.flavour, vehicle.target, cursor)
    path = px4_offboard() if vehicle.flavour is Flavour.PX4 else ardupilot_guided()
    async with runner.hold():
        if vehicle.flavour is Flavour.ARDUPILOT:
            await vehicle.set_mode("GUIDED")
        await vehicle.arm()
    report = await runner.run(controller, path, HandBack(landing_mode(vehicle)))
    steps = controller.steps
    fallbacks = sum(p is not CopterPlanSource.QP for p in steps.plans)
    landed = None
    if report.outcome is JobOutcome.DONE:
        if vehicle.armed:
            await _disarm(vehicle, runner, s.disarm_timeout_s)
        last = vehicle.latest("ODOMETRY")
        if last is not None:
            landed = math.hypot(last.x, last.y)
    outcome, reason = report.outcome, report.reason
    if outcome is JobOutcome.DONE:
        if landed is None:
            outcome, reason = JobOutcome.ABORTED, "no state after the landing"
        elif landed > s.home_tolerance_m:
            outcome, reason = JobOutcome.ABORTED, (
                f"landed {landed:.2f} m from home (more than {s.home_tolerance_m:g} m)")
        else:
            lanes = len(plan.route.passes)
            reason = (f"{lanes} lane(s) flown, back home and landed {landed:.2f} m from it, "
                      "disarmed")
        if cursor is not None and cursor.held is not None:  # home in a headland: left now
            the_gate.release(cursor.held)
            cursor.events.append(GateEvent(report.ended_s or 0.0, "release", cursor.held))
            cursor.held = None
    return CopterReport(outcome, reason, plan, steps, fallbacks, report.started_s,
                        report.ended_s, landed, () if cursor is None else tuple(cursor.events))


def headland_book(plan: CopterPlan, horizon: int, settings: GateSettings, open_gate: bool
          ) -> ReferenceBook | None:
    """The reference book of the plan's headland entries; None when the map has no headland
    polygons and the gate is the open one (a map folder from before the headlands, flown
    alone: nothing to hold for)."""
    try:
        headlands = read_headlands(plan.map)
    except MapFolderError:
        if open_gate:
            return None
        raise
    grown = headlands_in_frame(plan.map, headlands, plan.frame, settings.margin_m)
    return build_book(plan.reference.trajectory, grown, horizon, settings)


__all__ = ["CopterJobError", "CopterJobSettings", "CopterMpcController", "CopterReport",
           "CopterSteps", "fly_copter_map", "headland_book", "landing_mode", "state_vector"]
