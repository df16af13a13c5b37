"""Onboard control of the simulated MH900 flying wing (`sitl.plants.fixed_wing.FixedWing`).

The SITL's stand-in for ArduPlane's navigation and attitude code, written for this plant:

* Lateral guidance (`sitl.onboard.l1`): the L1 law of S. Park, J. Deyst & J. P. How, "A new
  nonlinear guidance logic for trajectory tracking", AIAA GNC 2004 (AIAA 2004-4900), in the
  form of ArduPilot's ``libraries/AP_L1_Control`` (period/damping parameterisation, waypoint,
  loiter and course modes): lateral acceleration a = K_L1 V² sin(η) / L1, K_L1 = 4ζ²,
  L1 = ζ T V / π, from the ground velocity (so it flies the track over the ground in wind).
  It becomes a demanded turn rate ω = a / V_ground, limited by the bank limit
  (`bank_limit_rad`, lowered at low airspeed as ArduPlane's stall prevention does: load factor
  1/cos φ ≤ (Va / stall_airspeed)²).
* Lateral inner loop (why not ArduPlane's roll PID): the plant's lateral-directional
  coefficients are B&M 2012 Table E.2's Zagi, with C_nβ = -0.0004 /rad (no weathercock
  stability) and no rudder. On that airframe a bank-holding aileron loop makes the sideslip
  diverge (closed-loop pole ≈ +0.25 1/s for a 0.6 rad/rad bank gain at 12 m/s) and the
  aileron-to-course response has a right-half-plane zero at ≈ +0.4 rad/s, so the roll PID of
  AP_RollController cannot fly it. The inner loop (`sitl.onboard.lateral_lqr`) is therefore a
  linear-quadratic regulator (B. D. O. Anderson & J. B. Moore, *Optimal Control: Linear
  Quadratic Methods*, 1990) on the lateral states (body-y air velocity, roll rate, yaw rate,
  bank, ∫yaw-rate error), designed at construction on the plant's lateral dynamics linearised
  at its level trims and interpolated in airspeed (`lateral_gain_schedule`), about the
  reference of the steady coordinated turn at the demanded rate (φ = atan(V ω / g),
  r = ω cos φ cos θ), the turn rate slewed at `max_turn_acceleration_rad_s2`. On a
  weathercock-stable airframe (C_nβ ≳ +0.003 /rad) this tracks the L1 demand closely
  (tests/test_onboard_plane.py). On an unstable one (`LateralSchedule.weathercock_stable`
  false, as the plant's default) a brisk turn departs into a spin through the right-half-plane
  zero's wrong-way transient, so the controller falls back to gentle turns
  (`unstable_turn_acceleration_rad_s2`, L1 period at least `unstable_l1_period_s`): it holds
  height and speed and does not depart, but it tracks legs and loiter circles poorly (tens to
  hundreds of metres).
* Longitudinal (`sitl.onboard.tecs`): a total energy controller (TECS; A. A. Lambregts,
  "Vertical flight path and speed control autopilot design using total energy principles",
  AIAA 83-2239, 1983; in the form of ArduPilot's ``libraries/AP_TECS``, P. Riseborough 2013):
  throttle sets the rate of the specific total energy E = g h + V²/2, pitch the energy balance
  B = g h - V²/2, each a proportional law on the energy error with time constant
  `tecs_time_constant_s`, the demand's rate as feed-forward, a damping term on the energy-rate
  error (TECS_THR_DAMP, TECS_PTCH_DAMP) and an integrator. Height and speed demands are rate
  limited (climb/sink/acceleration limits, AP_TECS ``_update_height_demand``/
  ``_update_speed_demand``). Underspeed protection as AP_TECS ``_detect_underspeed``: below
  0.9·Va_min at full throttle, throttle stays at maximum and pitch controls speed only until
  Va ≥ 1.15·Va_min. The minimum airspeed is raised by √(load factor) in turns (AP_TECS stall
  prevention).
* Feed-forward from the airframe model (what a tuned autopilot's TRIM_THROTTLE, TRIM_PITCH and
  its throttle-to-energy-rate gain encode): the trim angle of attack and elevator of the linear
  lift and pitching-moment equations at the current airspeed and load factor, the drag of the
  quadratic polar, and the throttle that gives the required thrust by inverting the propeller
  model (B&M 2012 Eqs. 4.9-4.11, 4.18; the plant's own equations, linearised).
* Pitch: pitch → pitch rate (plus the coordinated-turn pitch rate g tan φ sin φ / V) →
  elevator by a PI rate loop about the trim elevator: the successive loop closure of
  R. W. Beard & T. W. McLain, *Small Unmanned Aircraft*, 2012 ("B&M 2012"), ch. 6, with the
  rate-loop structure of ArduPilot's ``AP_PitchController``; the rate gains scale with 1/Va²
  (the elevons' effectiveness goes with the dynamic pressure), the feed-forward with 1/Va.
  Elevon mixing limits |elevator| + |aileron| to the elevon limit, keeping at least a third
  of the travel for roll.

What each `NavTarget` does (angles rad, NED metres, `down` < 0 above home):

* FlyTo: L1 on the line origin → target (without an origin, on the line from where the plane
  was when the target first arrived), altitude -target.down, airspeed `speed_m_s` or cruise.
  Past the target L1 turns back to it (AP_L1_Control); the endpoint sequences the mission.
* Loiter: L1 loiter circle (AP_L1_Control ``update_loiter``: capture, then a PD on the radial
  error plus the centripetal term) at the centre's altitude. Hold: loiter of
  `loiter_radius_m` around the point, clockwise. PositionTarget: the same (ArduPlane GUIDED:
  fly there, then circle it).
* VelocityTarget: course of the horizontal velocity (L1 course mode), airspeed its magnitude
  (clamped to the airspeed limits), climb rate -v_down.
* Takeoff: the plane is already flying (hand launch: `launch_state`, the model's trim of a
  climb). Wings level on the course it had when the takeoff started (bank within
  `level_bank_limit_rad`), throttle `takeoff_throttle` (ArduPlane TKOFF_THR_MAX; full power
  would climb at ~18 m/s), pitch at least the target's `pitch_min_rad` (else
  `takeoff_pitch_rad`) with TECS pitch controlling airspeed (AP_TECS TAKEOFF stage: speed
  weighting 2), until the altitude; then it holds the altitude on that course.
* Land: the final approach as ArduPlane's slope landing flies it (AP_Landing_Slope), the
  geometry planned by `_glide_slope`: track the line from the target's `origin_ned_m` (the
  previous waypoint; without one, where the plane was when Land arrived) through the point,
  extended past it; airspeed `land_airspeed_m_s`; the height demand on a straight glide from
  the origin's height to an aim point short of the land point by the flare's length (taken
  ahead by the TECS height filter's lag, as AP_TECS predicts ahead on the approach). Once on
  the approach (lined up, or past half of it), at the flare height (LAND_FLARE_ALT, or
  LAND_FLARE_SEC before the ground at the glide's sink rate): flare, bank within
  `level_bank_limit_rad`, pitch following an exponential height demand (`flare_shape`: it
  starts at the glide's sink rate and touches down at `flare_sink_rate_m_s` on the point, TECS
  height priority) while the throttle holds `min_airspeed_m_s`: a powered flare, because the
  propeller model (B&M Eq. 4.18) brakes hard at zero throttle, which would stall the MH900
  within a second of cutting power. The autopilot (`sitl.autopilot.navigation.PlaneLanding`)
  loiters down first when the approach is too steep and cuts the motor at touchdown.
* AttitudeTarget: pitch of the quaternion (3-2-1 Euler) through the pitch loop; its roll as
  the bank of the reference turn (ω = g tan φ / V), through the lateral loop; throttle =
  thrust (yaw and body rates ignored: no rudder).
* ActuatorTarget: [aileron, elevator, rudder, throttle] as `mission_io.flying_wing` writes
  down SET_ACTUATOR_CONTROL_TARGET group 0 (+ roll right, + pitch nose up, full scale
  ELEVON_FULL_SCALE_RAD; the plant's positive elevator pitches nose down), rudder ignored,
  throttle controls[3] in [0, 1].
* Idle: throttle 0, surfaces centred.

The plant input returned is [aileron_rad, elevator_rad, throttle]. The controller runs at the
plant's `dt_s` (it is called once per plant step), reads airspeed from the state and the wind it
is given (None: still air), and uses plain Python floats (~12 µs per update; the gain
schedule costs ~35 ms once per parameter set, cached).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from mission_io.flying_wing import FlyingWingCommand
from sitl.errors import ControllerInputError, SettingsError, UnknownTargetError
from sitl.onboard.l1 import L1Guidance, L1Output
from sitl.onboard.lateral_lqr import LateralLqr, LateralSchedule, lateral_gain_schedule
from sitl.onboard.plane_settings import PlaneControlSettings
from sitl.onboard.scalar import clip
from sitl.onboard.targets import (
    ActuatorTarget,
    AttitudeTarget,
    FlyTo,
    Hold,
    Idle,
    Land,
    Loiter,
    NavStatus,
    NavTarget,
    PositionTarget,
    Takeoff,
    VelocityTarget,
)
from sitl.onboard.tecs import Tecs
from sitl.plants.fixed_wing import STATE_SIZE, FixedWing, FixedWingParams
from sitl.plants.rigid_body import STANDARD_GRAVITY_M_S2, rotation_body_to_ned

__all__ = ["LateralSchedule", "PlaneControlSettings", "PlaneController",
           "lateral_gain_schedule"]

G = STANDARD_GRAVITY_M_S2
# A leg's far end for "track this line past its end" (Land): far enough to never be reached.
_FAR_M = 1.0e5


def flare_shape(height_m: float, sink_m_s: float, touchdown_sink_m_s: float
                ) -> tuple[float, float]:
    """The exponential flare from `height_m` at `sink_m_s` down to the ground at
    `touchdown_sink_m_s`: h(t) = (h + h0) e^(-t/tau) - h0 with h0 = tau v_td and
    tau = h / (S - v_td) (the sink rate is continuous at its start); returns (tau s, the time
    to touch down s). tau is kept within 0.5..6 s (a glide barely steeper than v_td would
    flare for ever)."""
    v = max(touchdown_sink_m_s, 0.05)
    tau = min(max(height_m / max(sink_m_s - v, 1e-3), 0.5), 6.0)
    return tau, tau * math.log1p(height_m / (tau * v))


#: What the current target asks of the laws this step (`PlaneController._demands`): lateral
#: acceleration (m/s², + right), an AttitudeTarget's (bank rad, pitch rad, throttle) or None,
#: height and airspeed targets, bank limit, AP_TECS's speed weighting (0 height only, 1 both,
#: 2 speed only), full throttle, pitch floor, flare. A plain tuple: built once per step.
_Demands = tuple[float, tuple[float, float, float] | None, float, float, float, float, bool,
                 float, bool]


class PlaneController:
    """`OnboardController` of the `FixedWing` plant: NavTarget + state -> [aileron, elevator,
    throttle]. See the module docstring for the laws and what each target does."""

    def __init__(self, plant_params: FixedWingParams | None = None,
                 settings: PlaneControlSettings = PlaneControlSettings()) -> None:
        p = plant_params if plant_params is not None else FixedWingParams()
        if p.k_motor_m_s <= 0.0 or p.c_prop <= 0.0:
            raise SettingsError("the throttle feed-forward needs k_motor_m_s > 0 and c_prop > 0")
        self.plant_params = p
        self.settings = s = settings
        self._dt = p.dt_s
        # airframe model numbers for the feed-forward (B&M 2012 ch. 4, linear in alpha, de)
        self._half_rho_s = 0.5 * p.air_density_kg_m3 * p.wing_area_m2
        self._weight_n = p.mass_kg * G
        self._mass = p.mass_kg
        cla, clde, cma, cmde = p.c_L_alpha, p.c_L_delta_e, p.c_m_alpha, p.c_m_delta_e
        det = cla * cmde - clde * cma
        if abs(det) < 1e-9:
            raise SettingsError("lift/moment equations are singular in (alpha, elevator)")
        self._trim_inv = (cmde / det, -clde / det, -cma / det, cla / det)
        self._cl0, self._cm0, self._cla = p.c_L_0, p.c_m_0, cla
        self._k_ind = 1.0 / (math.pi * p.oswald_efficiency * p.aspect_ratio)
        self._cdp, self._cdde = p.c_D_p, p.c_D_delta_e
        self._prop_k = 0.5 * p.air_density_kg_m3 * p.prop_area_m2 * p.c_prop
        self._inv_k_motor = 1.0 / p.k_motor_m_s
        self._de_lim = p.elevon_limit_rad
        self._alpha_max = 0.8 * p.stall_alpha_rad
        self._v_ref2 = s.cruise_airspeed_m_s ** 2
        schedule = lateral_gain_schedule(p, s)
        self.weathercock_stable = schedule.weathercock_stable
        # A weathercock-unstable airframe (the plant's default Zagi C_nβ < 0) departs into a
        # spin when turned briskly (the wrong-way transient of its right-half-plane zero):
        # fly gentle turns there. It stays airborne but tracks poorly (module docstring).
        if schedule.weathercock_stable:
            turn_accel = s.max_turn_acceleration_rad_s2
            l1_period = s.l1_period_s
        else:
            turn_accel = min(s.max_turn_acceleration_rad_s2,
                             s.unstable_turn_acceleration_rad_s2)
            l1_period = max(s.l1_period_s, s.unstable_l1_period_s)
        self._l1 = L1Guidance(l1_period, s.l1_damping)
        self._lateral = LateralLqr(schedule, turn_accel, p.dt_s)
        self._tecs = Tecs(s, p.dt_s, self._throttle_for)
        self.reset()

    # ------------------------------------------------------------------ public API

    def reset(self) -> None:
        """Forget integrators, filters and the per-target memory (on a mode change)."""
        self._target: NavTarget | None = None
        self._origin_n = self._origin_e = 0.0
        self._hold_course = 0.0
        self._takeoff_climbing = True
        self._flaring = False
        self._flare_tau = 1.0
        self._flare_sink = self.settings.flare_sink_rate_m_s
        self._land_start_height = 0.0
        self._tecs.reset()
        self._lateral.reset()
        self._i_pitch = 0.0
        self._vel_target_h = 0.0
        # NAV_CONTROLLER_OUTPUT material
        self._nav_roll = self._nav_pitch = 0.0
        self._nav_bearing = self._target_bearing = 0.0
        self._wp_dist = self._alt_err = self._aspd_err = self._xtrack = 0.0

    def launch_state(self, position_ned_m: tuple[float, float, float] | np.ndarray,
                     heading_rad: float, airspeed_m_s: float | None = None,
                     flight_path_rad: float = 0.0) -> np.ndarray:
        """A hand-launched plane: the still-air trim of the model at `airspeed_m_s` (None:
        cruise) climbing at `flight_path_rad`, at the position and heading (the state the
        endpoint starts a takeoff from)."""
        va = self.settings.cruise_airspeed_m_s if airspeed_m_s is None else float(airspeed_m_s)
        pos = (float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2]))
        x, _ = FixedWing(self.plant_params).trim(va, float(flight_path_rad), position_ned_m=pos,
                                                 heading_rad=float(heading_rad))
        return x

    def nav_status(self) -> NavStatus:
        """What the last update aimed at (MAVLink NAV_CONTROLLER_OUTPUT's fields, SI)."""
        return NavStatus(self._nav_roll, self._nav_pitch, self._nav_bearing,
                         self._target_bearing, self._wp_dist, self._alt_err, self._aspd_err,
                         self._xtrack)

    def update(self, t: float, x: np.ndarray | Sequence[float], target: NavTarget,
               wind_ned_m_s: np.ndarray | Sequence[float] | None = None) -> np.ndarray:
        """The plant input [aileron_rad, elevator_rad, throttle] for state `x`: the target's
        demands (`_demands`: L1 guidance, height and speed targets), the trim feed-forward,
        the reference turn and TECS, then the lateral LQR, the pitch loop and the elevon
        mixing limits."""
        xs: list[float] = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]
        if len(xs) != STATE_SIZE:
            raise ControllerInputError(f"state must have {STATE_SIZE} elements")
        kind = type(target)
        if kind is Idle:
            self.reset()
            self._target = target
            return np.array((0.0, 0.0, 0.0))
        if kind is ActuatorTarget:
            # direct control: the loops restart from the state when it ends
            self._target = target
            self._tecs.suspend()
            self._lateral.release()
            return self._actuators(target)  # type: ignore[arg-type]
        s = self.settings
        pn, pe, pd = xs[0], xs[1], xs[2]
        u, v, w = xs[3], xs[4], xs[5]
        p_rate, q_rate = xs[10], xs[11]
        # rotation body -> NED (B&M 2012 App. B) and the ground velocity in NED
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation_body_to_ned(
            xs[6], xs[7], xs[8], xs[9])
        vn = r11 * u + r12 * v + r13 * w
        ve = r21 * u + r22 * v + r23 * w
        vd = r31 * u + r32 * v + r33 * w
        phi = math.atan2(r32, r33)
        theta = math.asin(clip(-r31, -1.0, 1.0))
        if wind_ned_m_s is None:
            wn = we = wd = 0.0
        else:
            wn, we, wd = float(wind_ned_m_s[0]), float(wind_ned_m_s[1]), float(wind_ned_m_s[2])
        an, ae, ad = vn - wn, ve - we, vd - wd
        airspeed = math.sqrt(an * an + ae * ae + ad * ad)
        height = -pd
        if target is not self._target and target != self._target:
            self._on_new_target(target, pn, pe, vn, ve, r11, r21, height)
        self._target = target
        va = max(self._tecs.update_speed(airspeed, vn, ve, vd, an, ae, ad), 3.0)

        (lat_acc, attitude, h_target, v_target, bank_limit, speed_weight, throttle_max,
         pitch_floor, flare) = self._demands(target, pn, pe, vn, ve, r11, r21, height)
        # trim of the current airspeed and load factor (feed-forward of pitch and elevator)
        load = math.cos(theta) / max(math.cos(phi), 0.3)
        alpha_ff, de_trim = self._trim_alpha_elevator(va, load)
        # bank limit: ArduPlane stall prevention (load factor <= (Va / Va_stall)²)
        load_max = (va / s.stall_airspeed_m_s) ** 2
        floor = math.radians(25.0)
        if load_max > 1.0:
            bank_limit = min(bank_limit, max(math.acos(1.0 / load_max), floor))
        else:
            bank_limit = min(bank_limit, floor)
        if attitude is not None:
            omega_cmd = G * math.tan(clip(attitude[0], -bank_limit, bank_limit)) / va
        else:
            omega_cmd = lat_acc / max(math.hypot(vn, ve), 1.0)
        phi_cmd, p_ref, r_ref = self._lateral.reference_turn(omega_cmd, bank_limit, phi, theta,
                                                             va)
        if attitude is not None:
            theta_cmd = clip(attitude[1], s.pitch_min_rad, s.pitch_max_rad)
            throttle = attitude[2]
            self._tecs.suspend()
        else:
            theta_cmd, throttle = self._tecs.update(
                height, -vd, va, h_target, v_target, phi_cmd, alpha_ff,
                self._drag_n(va, alpha_ff, de_trim), speed_weight, throttle_max, pitch_floor,
                flare, kind is Takeoff and self._takeoff_climbing, self._flare_sink)
        self._nav_roll, self._nav_pitch = phi_cmd, theta_cmd
        self._alt_err = h_target - height if h_target > -1.0e8 else 0.0
        self._aspd_err = v_target - airspeed

        # body-y air velocity for the lateral LQR (about the reference turn)
        v_air = v - (r12 * wn + r22 * we + r32 * wd)
        aileron = self._lateral.aileron(va, v_air, p_rate, xs[12], phi, phi_cmd, p_ref, r_ref)
        elevator = self._pitch_loop(theta_cmd, theta, phi, q_rate, va, de_trim)
        return self._mix(aileron, elevator, throttle)

    # ------------------------------------------------------------------ pieces

    def _on_new_target(self, target: NavTarget, pn: float, pe: float, vn: float, ve: float,
                       r11: float, r21: float, height: float) -> None:
        self._origin_n, self._origin_e = pn, pe
        speed = math.hypot(vn, ve)
        self._hold_course = math.atan2(ve, vn) if speed > 1.0 else math.atan2(r21, r11)
        self._takeoff_climbing = True
        self._flaring = False
        self._land_start_height = height
        self._vel_target_h = height
        if isinstance(target, Land) and target.origin_ned_m is not None:
            # the final approach starts at the previous waypoint (AP_Landing: prev_WP_loc)
            self._origin_n, self._origin_e, down = target.origin_ned_m
            self._land_start_height = -down

    def _aim(self, out: L1Output) -> float:
        """Keep what L1 aimed at (NAV_CONTROLLER_OUTPUT) and return its lateral demand."""
        lateral, self._nav_bearing, self._target_bearing, wp_dist, self._xtrack = out
        if wp_dist is not None:
            self._wp_dist = wp_dist
        return lateral

    def _glide_slope(self, leg_m: float, remaining_m: float, groundspeed_m_s: float,
                     ground_h: float, flare_alt_m: float, flare_sec_s: float
                     ) -> tuple[float, float, float]:
        """The final approach, planned so that the flare ends on the land point: (the height
        demand `remaining_m` before the point, the flare's start height above the point, the
        flare's time constant).

        As AP_Landing's slope landing: a straight glide from the approach's start (`leg_m`
        before the point, at the height Land started at) to an aim point short of the land
        point, from which the flare takes the plane to the ground at the point. The flare
        starts at LAND_FLARE_ALT, or LAND_FLARE_SEC before reaching the ground at the glide's
        sink rate S if that is higher (at most twice LAND_FLARE_ALT). The flare itself is the
        classical exponential one (h + h0) e^(-t/tau) - h0, h0 = tau v_td: it begins at the
        glide's sink rate (tau = h_f / (S - v_td)) and touches down at v_td
        (`flare_sink_rate_m_s`) after t_f = tau ln(1 + h_f / h0), V t_f along the ground
        (at most half the leg) — ArduPlane's flare holds a constant sink instead, and floats
        further. The aim and the glide depend on each other through S: a few fixed-point
        passes settle them."""
        s = self.settings
        sink_height = max(self._land_start_height - ground_h, 0.0)
        speed = max(groundspeed_m_s, 1.0)
        h_f = min(flare_alt_m, sink_height)
        tau, flare_distance = 1.0, 0.0
        for _ in range(4):
            run = max(leg_m - flare_distance, 1.0)
            sink = speed * max(sink_height - h_f, 0.0) / run
            h_f = min(max(flare_alt_m, sink * flare_sec_s), 2.0 * flare_alt_m, sink_height)
            tau, t_f = flare_shape(h_f, sink, s.flare_sink_rate_m_s)
            flare_distance = min(speed * t_f, 0.5 * leg_m)
        run = max(leg_m - flare_distance, 1.0)
        slope = max(sink_height - h_f, 0.0) / run
        return ground_h + h_f + (remaining_m - flare_distance) * slope, h_f, tau

    def _demands(self, target: NavTarget, pn: float, pe: float, vn: float, ve: float,
                 r11: float, r21: float, height: float) -> _Demands:
        """What `target` asks this step: L1's lateral acceleration (or an attitude), height
        and airspeed targets and the TECS mode (module docstring: what each target does)."""
        s = self.settings
        kind = type(target)
        l1 = self._l1
        bank_limit = s.bank_limit_rad
        speed_weight = 1.0
        h_target = height
        v_target = s.cruise_airspeed_m_s
        throttle_max = False
        pitch_floor = s.pitch_min_rad
        flare = False
        attitude: tuple[float, float, float] | None = None
        if kind is FlyTo:
            tg: FlyTo = target  # type: ignore[assignment]
            bn, be, bd = tg.target_ned_m
            if tg.origin_ned_m is not None:
                a_n, a_e = tg.origin_ned_m[0], tg.origin_ned_m[1]
            else:
                a_n, a_e = self._origin_n, self._origin_e
            lat_acc = self._aim(l1.waypoint(pn, pe, vn, ve, a_n, a_e, bn, be, r11, r21))
            h_target = -bd
            if tg.speed_m_s is not None:
                v_target = tg.speed_m_s
        elif kind is Loiter:
            tl: Loiter = target  # type: ignore[assignment]
            cn, ce, cd = tl.center_ned_m
            lat_acc = self._aim(l1.loiter(pn, pe, vn, ve, cn, ce, tl.radius_m,
                                          1.0 if tl.clockwise else -1.0, r11, r21))
            h_target = -cd
        elif kind is Hold or kind is PositionTarget:
            pos = target.position_ned_m  # type: ignore[union-attr]
            lat_acc = self._aim(l1.loiter(pn, pe, vn, ve, pos[0], pos[1], s.loiter_radius_m,
                                          1.0, r11, r21))
            h_target = -pos[2]
        elif kind is VelocityTarget:
            tv: VelocityTarget = target  # type: ignore[assignment]
            cvn, cve, cvd = tv.velocity_ned_m_s
            speed_h = math.hypot(cvn, cve)
            course = math.atan2(cve, cvn) if speed_h > 0.5 else self._hold_course
            lat_acc = self._aim(l1.course(vn, ve, course, r11, r21))
            v_target = speed_h if speed_h > 0.5 else s.cruise_airspeed_m_s
            climb = clip(-cvd, -s.max_sink_rate_m_s, s.max_climb_rate_m_s)
            self._vel_target_h += climb * self._dt
            h_target = self._vel_target_h
        elif kind is Takeoff:
            tt: Takeoff = target  # type: ignore[assignment]
            lat_acc = self._aim(l1.course(vn, ve, self._hold_course, r11, r21))
            bank_limit = s.level_bank_limit_rad
            h_target = -tt.altitude_down_m
            if self._takeoff_climbing and height >= h_target - 1.0:
                # level off: height control restarts from here (AP_TECS resets its height
                # demand after the climb-out, else the lagging demand pulls the nose down)
                self._takeoff_climbing = False
                self._tecs.reset_height_demand(height)
                self._tecs.reset_integrators()
            if self._takeoff_climbing:
                speed_weight = 2.0
                throttle_max = True
                pitch_floor = (s.takeoff_pitch_rad if tt.pitch_min_rad is None
                               else clip(tt.pitch_min_rad, 0.0, s.pitch_max_rad))
                h_target = height
                self._tecs.reset_height_demand(height)
        elif kind is Land:
            tland: Land = target  # type: ignore[assignment]
            bn, be = tland.position_ned_m[0], tland.position_ned_m[1]
            a_n, a_e = self._origin_n, self._origin_e
            dn, de_ = bn - a_n, be - a_e
            leg = math.hypot(dn, de_)
            if leg < 1.0:  # started over the point: land ahead on the current course
                dn, de_, leg = math.cos(self._hold_course), math.sin(self._hold_course), 1.0
            un, ue = dn / leg, de_ / leg
            far_n, far_e = bn + _FAR_M * un, be + _FAR_M * ue
            lat_acc = self._aim(l1.waypoint(pn, pe, vn, ve, a_n, a_e, far_n, far_e, r11, r21))
            ground_h = -tland.ground_down_m
            remaining = (bn - pn) * un + (be - pe) * ue
            self._wp_dist = math.hypot(bn - pn, be - pe)
            v_target = s.land_airspeed_m_s
            flare_alt = s.flare_height_m if tland.flare_height_m is None else \
                tland.flare_height_m
            flare_sec = s.flare_time_s if tland.flare_time_s is None else tland.flare_time_s
            above = height - ground_h
            if not self._flaring:
                # the demand taken ahead by the TECS height filter's lag, else the plane rides
                # above the slope by sink rate x lag (AP_TECS predicts ahead on the approach)
                gs = math.hypot(vn, ve)
                slope_h, h_flare, tau = self._glide_slope(
                    leg, remaining - gs * s.height_demand_time_constant_s, gs, ground_h,
                    flare_alt, flare_sec)
                # the approach stage (AP_Landing type_slope_verify_land): lined up on the
                # line, or past half of it; the flare only from there, or past the point
                course_err = abs(math.remainder(math.atan2(ve, vn) - math.atan2(ue, un),
                                                2.0 * math.pi))
                on_line = course_err < math.radians(10.0) and abs(self._xtrack) < 5.0
                proportion = 1.0 - remaining / leg
                if ((on_line or proportion > 0.5) and above <= h_flare) or proportion >= 1.0:
                    self._flaring = True
                    self._flare_tau = tau
                    self._tecs.reset_height_demand(height)
            if self._flaring:
                flare = True
                bank_limit = s.level_bank_limit_rad
                speed_weight = 0.0
                v_target = s.min_airspeed_m_s
                h_target = -1.0e9  # the flare drives the height demand itself
                # the exponential flare's sink rate at the demanded height (`_glide_slope`)
                tau = self._flare_tau
                h0 = tau * s.flare_sink_rate_m_s
                self._flare_sink = max((self._tecs.h_dem_rl - ground_h + h0) / tau,
                                       s.flare_sink_rate_m_s)
            else:
                h_target = min(slope_h, self._land_start_height)
                h_target = max(h_target, ground_h - 10.0)
        elif kind is AttitudeTarget:
            ta: AttitudeTarget = target  # type: ignore[assignment]
            qw, qx, qy, qz = ta.quaternion
            phi_c = math.atan2(2.0 * (qw * qx + qy * qz), qw * qw + qz * qz - qx * qx - qy * qy)
            theta_c = math.asin(clip(2.0 * (qw * qy - qx * qz), -1.0, 1.0))
            attitude = (phi_c, theta_c, clip(ta.thrust, 0.0, 1.0))
            lat_acc = 0.0
        else:
            raise UnknownTargetError(f"unknown NavTarget {target!r}")
        return (lat_acc, attitude, h_target, v_target, bank_limit, speed_weight, throttle_max,
                pitch_floor, flare)

    def _pitch_loop(self, theta_cmd: float, theta: float, phi: float, q_rate: float,
                    va: float, de_trim: float) -> float:
        """Elevator: pitch -> pitch rate (+ the coordinated-turn rate) -> elevator by a PI rate
        loop about the trim (B&M 2012 ch. 6.4; AP_PitchController's turn compensation), gains
        scaled with 1/Va² (feed-forward 1/Va)."""
        s = self.settings
        scale2 = clip(self._v_ref2 / (va * va), 0.3, 3.0)
        scale1 = math.sqrt(scale2)
        ilim = s.rate_integrator_limit_rad
        q_turn = G * math.tan(clip(phi, -1.2, 1.2)) * math.sin(phi) * math.cos(theta) / va
        q_cmd = clip((theta_cmd - theta) / s.pitch_time_constant_s,
                     -s.max_pitch_rate_rad_s, s.max_pitch_rate_rad_s) + q_turn
        q_err = q_cmd - q_rate
        self._i_pitch = clip(self._i_pitch + s.pitch_rate_i * q_err * self._dt * scale2,
                             -ilim, ilim)
        # nose up needs negative elevator (B&M sign convention)
        return de_trim - (s.pitch_rate_ff * scale1 * q_cmd + s.pitch_rate_p * scale2 * q_err
                          + self._i_pitch)

    def _mix(self, aileron: float, elevator: float, throttle: float) -> np.ndarray:
        """The plant input within the elevon mixing limits: |elevator| + |aileron| <= elevon
        limit, else the servos clip one side and the commands leak into each other. Roll keeps
        at least a third of the travel (a spin starts when the roll authority is gone), pitch
        gets the rest."""
        lim = self._de_lim
        elevator = clip(elevator, -lim, lim)
        a_lim = max(lim - abs(elevator), lim / 3.0)
        aileron = clip(aileron, -a_lim, a_lim)
        e_lim = lim - abs(aileron)
        elevator = clip(elevator, -e_lim, e_lim)
        self._lateral.aileron_saturated = abs(aileron) >= a_lim
        return np.array((aileron, elevator, clip(throttle, 0.0, 1.0)))

    def _trim_alpha_elevator(self, va: float, load: float) -> tuple[float, float]:
        """Angle of attack and elevator that balance lift = load·weight and zero pitching
        moment (linear C_L, C_m of B&M 2012 Eqs. 4.9-4.10 without the rate terms)."""
        cl_req = load * self._weight_n / (self._half_rho_s * va * va)
        i11, i12, i21, i22 = self._trim_inv
        b1, b2 = cl_req - self._cl0, -self._cm0
        alpha = clip(i11 * b1 + i12 * b2, -0.2, self._alpha_max)
        de = clip(i21 * b1 + i22 * b2, -self._de_lim, self._de_lim)
        return alpha, de

    def _drag_n(self, va: float, alpha: float, de: float) -> float:
        """Drag of the quadratic polar plus the elevator increment (B&M 2012 Eq. 4.11)."""
        c_l = self._cl0 + self._cla * alpha
        return self._half_rho_s * va * va * (self._cdp + self._k_ind * c_l * c_l
                                             + self._cdde * abs(de))

    def _throttle_for(self, va: float, drag_n: float, ste_rate: float) -> float:
        """Throttle whose thrust balances the drag plus the mass times the demanded specific
        energy rate over the airspeed (E' = V (T - D) / m), by inverting the propeller model
        T = ½ρ S_prop C_prop ((k δt)² - V²) (B&M 2012 Eq. 4.18). Unclipped."""
        thrust = drag_n + self._mass * ste_rate / va
        omega2 = va * va + thrust / self._prop_k
        return math.sqrt(omega2) * self._inv_k_motor if omega2 > 0.0 else 0.0

    def _actuators(self, target: ActuatorTarget) -> np.ndarray:
        # the group-0 contract, written once in mission_io.flying_wing
        cmd = FlyingWingCommand.from_controls(target.controls)
        return np.array((cmd.aileron_rad, cmd.elevator_rad, cmd.throttle))
