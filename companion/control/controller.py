"""The flying wing's controller: `control(state, reference) -> (inputs, status)` each step.

One MPC per subsystem (`companion.control.mpc`): longitudinal (u, w, q, θ, h; throttle,
elevator) and lateral-directional (v, p, r, φ, ψ; aileron), each in deviations from the
reference's trim: the trim of the reference's airspeed, flight-path angle (the terrain ramp's
climb) and turn rate, interpolated from the design's table, at the reference's altitude and
yaw. Between steps the reference moves along that trim (h by Va·sin γ·dt, ψ by the turn
rate·dt); whatever else it does (a new leg, a new ramp) re-anchors the nominal state.

Reference governor: the model is invariant to a shift of altitude and of yaw (neither enters
the dynamics), so when the altitude or yaw error is beyond what the MPC can start from — a
reference that jumped, a hand-over far from the path — the MPC is given the error clamped to
70 % of its feasible extent along that axis (found at build time by bisection on the QP):
it tracks a reference that approaches the guidance's at the pace the constraints allow,
instead of failing its QP. Likewise the flight-path angle and the turn rate the trim is taken
at are slew-limited (`ReferenceShaping`): a guidance that steps its turn rate (a bank step)
asks for a roll the tightened sets cannot follow in one step. `ControlStatus.
reference_governed` says when either acted.

State in: the 12-vector of `companion.control.flying_wing` with air-relative velocities
(ground velocity minus the wind estimate, `flying_wing.air_relative`). Inputs out:
(throttle 0..1, elevator_rad, aileron_rad), within ±20 % of full travel around the trim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.control.design import (
    ControllerDesign,
    ControllerSettings,
    ModelDesignSettings,
    design_controller,
    design_model,
)
from companion.control.errors import ControlSettingsError
from companion.control.flying_wing import (
    ALTITUDE,
    INPUT_SIZE,
    STATE_SIZE,
    YAW,
    FlyingWingParams,
)
from companion.control.linearize import (
    LATERAL_INPUTS,
    LATERAL_STATES,
    LONGITUDINAL_INPUTS,
    LONGITUDINAL_STATES,
)
from companion.control.mpc import LinearMpc, PlanSource, SubsystemStatus
from companion.control.qp import make_solver

_LON_X = np.array(LONGITUDINAL_STATES)
_LAT_X = np.array(LATERAL_STATES)
_LON_U = np.array(LONGITUDINAL_INPUTS)
_LAT_U = np.array(LATERAL_INPUTS)
_LON_H = LONGITUDINAL_STATES.index(ALTITUDE)
_LAT_YAW = LATERAL_STATES.index(YAW)
GOVERNOR_FRACTION = 0.7


@dataclass(frozen=True, slots=True)
class FlightReference:
    """What guidance asks for: airspeed, altitude, yaw (heading of the nose), and optionally
    the climb of the terrain ramp and a turn rate (both 0: straight and level)."""

    airspeed_m_s: float
    altitude_m: float
    yaw_rad: float
    flight_path_angle_rad: float = 0.0
    turn_rate_rad_s: float = 0.0


@dataclass(frozen=True)
class ReferenceShaping:
    """Slew limits of the trim's flight-path angle and turn rate (see the module doc)."""

    flight_path_rate_rad_s: float = 0.1
    turn_acceleration_rad_s2: float = 0.1

    def __post_init__(self) -> None:
        if not (self.flight_path_rate_rad_s > 0 and self.turn_acceleration_rad_s2 > 0):
            raise ControlSettingsError("ReferenceShaping: rates must be > 0")


@dataclass(frozen=True, slots=True)
class ControlStatus:
    """One step of the controller: both subsystems' MPC status."""

    longitudinal: SubsystemStatus
    lateral: SubsystemStatus
    reference_clamped: bool  # the reference was outside the trim table and was clamped
    reference_governed: bool  # the altitude or yaw error was clamped (see the module doc)
    # the trim this step was taken about: its flight-path angle and turn rate (after the
    # slew limits), its state (at the reference's altitude and yaw, before the governor) and
    # its inputs; what the constraints of docs/control.md §2 are relative to
    flight_path_angle_rad: float = math.nan
    turn_rate_rad_s: float = math.nan
    reference_state: np.ndarray | None = None
    trim_inputs: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        """Both QPs solved (no fallback this step)."""
        return (self.longitudinal.plan is not PlanSource.SHIFTED_PLAN
                and self.lateral.plan is not PlanSource.SHIFTED_PLAN)

    @property
    def solve_time_s(self) -> float:
        return self.longitudinal.solve_time_s + self.lateral.solve_time_s


def wrap_angle(angle_rad: float) -> float:
    """An angle in [−π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class FlyingWingController:
    """TRMPC (or, with `ControllerSettings(tube=False)`, the plain MPC) of the flying wing."""

    def __init__(self, design: ControllerDesign,
                 shaping: ReferenceShaping | None = None) -> None:
        self.design = design
        self.shaping = shaping or ReferenceShaping()
        s = design.settings
        self._lon = LinearMpc(design.longitudinal, make_solver(s.solver), s.qp_form,
                              s.nominal_reset)
        self._lat = LinearMpc(design.lateral, make_solver(s.solver), s.qp_form, s.nominal_reset)
        self._h_limit = GOVERNOR_FRACTION * self._lon.feasible_extent(
            _LON_H, float(design.longitudinal.z_bounds[_LON_H]))
        self._yaw_limit = GOVERNOR_FRACTION * self._lat.feasible_extent(
            _LAT_YAW, float(design.lateral.z_bounds[_LAT_YAW]))
        self._table = design.model.trim_table
        self._dt = design.model.settings.dt_s
        self._ref_pred: np.ndarray | None = None  # last step's reference, moved one step on
        self._shaped: tuple[float, float] | None = None  # last (γ, turn rate) used
        self._u = np.zeros(INPUT_SIZE)

    @classmethod
    def build(cls, params: FlyingWingParams | None = None,
              model_settings: ModelDesignSettings | None = None,
              settings: ControllerSettings | None = None,
              cache_dir: Path | None = None) -> FlyingWingController:
        """Design (the offline part from the disk cache when it was computed before) and
        build the controller."""
        model = design_model(params, model_settings, cache_dir)
        return cls(design_controller(model, settings, cache_dir))

    @property
    def fallbacks(self) -> int:
        """Steps (per subsystem, summed) that applied the shifted previous plan."""
        return self._lon.fallbacks + self._lat.fallbacks

    def reset(self) -> None:
        """Forget the nominal state and the plans (when the loop starts over)."""
        self._lon.reset()
        self._lat.reset()
        self._ref_pred = None
        self._shaped = None

    def reference_state(self, reference: FlightReference,
                        flight_path_angle_rad: float | None = None,
                        turn_rate_rad_s: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray, bool]:
        """(state, inputs, clamped) of the reference: its trim at its altitude and yaw (at the
        given flight-path angle and turn rate instead of the reference's, if given)."""
        gamma = reference.flight_path_angle_rad if flight_path_angle_rad is None else (
            flight_path_angle_rad)
        turn = reference.turn_rate_rad_s if turn_rate_rad_s is None else turn_rate_rad_s
        vals, clamped = self._table.lookup(reference.airspeed_m_s, gamma, turn)
        x_ref = vals[:STATE_SIZE].copy()
        x_ref[ALTITUDE] = reference.altitude_m
        x_ref[YAW] = reference.yaw_rad
        return x_ref, vals[STATE_SIZE:], clamped

    def feasible(self, state: np.ndarray, reference: FlightReference) -> bool:
        """Whether both subsystems' QPs have a solution from `state` for `reference` (its
        trim, the altitude and yaw errors clamped as the reference governor would): whether
        the controller can take over here. An MPC can only start inside its feasible set, and
        the plain MPC's fallback (the shifted plan, open loop) does not bring it back; no side
        effect on the controller."""
        if state.shape != (STATE_SIZE,):
            raise ControlSettingsError(f"state: shape {state.shape}, expected ({STATE_SIZE},)")
        x_ref, _, _ = self.reference_state(reference)
        dev = state - x_ref
        dev[YAW] = wrap_angle(float(dev[YAW]))
        for index, limit in ((ALTITUDE, self._h_limit), (YAW, self._yaw_limit)):
            dev[index] = min(max(float(dev[index]), -limit), limit)
        return self._lon.feasible(dev[_LON_X]) and self._lat.feasible(dev[_LAT_X])

    def control(self, state: np.ndarray,
                reference: FlightReference) -> tuple[np.ndarray, ControlStatus]:
        """Inputs (throttle, elevator_rad, aileron_rad) for this step, and what happened."""
        if state.shape != (STATE_SIZE,):
            raise ControlSettingsError(f"state: shape {state.shape}, expected ({STATE_SIZE},)")
        gamma, turn = reference.flight_path_angle_rad, reference.turn_rate_rad_s
        governed = False
        if self._shaped is not None:
            g0, t0 = self._shaped
            dg = self.shaping.flight_path_rate_rad_s * self._dt
            dt = self.shaping.turn_acceleration_rad_s2 * self._dt
            shaped = (min(max(gamma, g0 - dg), g0 + dg), min(max(turn, t0 - dt), t0 + dt))
            governed = shaped != (gamma, turn)
            gamma, turn = shaped
        self._shaped = (gamma, turn)
        x_ref, u_ref, clamped = self.reference_state(reference, gamma, turn)
        x_ref_guidance = x_ref.copy()
        dev = state - x_ref
        dev[YAW] = wrap_angle(float(dev[YAW]))
        for index, limit in ((ALTITUDE, self._h_limit), (YAW, self._yaw_limit)):
            if abs(dev[index]) > limit:  # move the reference towards the state (exact shift)
                governed = True
                excess = dev[index] - math.copysign(limit, dev[index])
                x_ref[index] += excess
                dev[index] -= excess
        shift_lon = shift_lat = None
        if self._ref_pred is not None:
            shift = self._ref_pred - x_ref
            shift[YAW] = wrap_angle(float(shift[YAW]))
            shift_lon, shift_lat = shift[_LON_X], shift[_LAT_X]
        du_lon, st_lon = self._lon.step(dev[_LON_X], shift_lon)
        du_lat, st_lat = self._lat.step(dev[_LAT_X], shift_lat)
        # where the reference will be next step if it keeps to its trim
        pred = x_ref.copy()  # the governed reference: the nominal lives in its coordinates
        pred[ALTITUDE] += self._dt * reference.airspeed_m_s * math.sin(gamma)
        pred[YAW] += self._dt * turn
        self._ref_pred = pred
        u = u_ref.copy()
        u[_LON_U] += du_lon
        u[_LAT_U] += du_lat
        return u, ControlStatus(st_lon, st_lat, clamped, governed, gamma, turn, x_ref_guidance,
                                u_ref)




