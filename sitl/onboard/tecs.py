"""The plane's longitudinal control: a total energy controller (TECS; A. A. Lambregts,
"Vertical flight path and speed control autopilot design using total energy principles",
AIAA 83-2239, 1983), in the form of ArduPilot's ``libraries/AP_TECS`` (P. Riseborough 2013).

Throttle sets the rate of the specific total energy E = g h + V²/2, pitch the energy balance
B = g h - V²/2: each a proportional law on the energy error with time constant
`tecs_time_constant_s`, the demand's rate as feed-forward, a damping term on the energy-rate
error (TECS_THR_DAMP, TECS_PTCH_DAMP) and an integrator. Height and speed demands are rate
limited (climb/sink/acceleration limits, AP_TECS ``_update_height_demand`` /
``_update_speed_demand``). Underspeed protection as AP_TECS ``_detect_underspeed``: below
0.9·Va_min at full throttle, throttle stays at maximum and pitch controls speed only until
Va ≥ 1.15·Va_min. The minimum airspeed is raised by √(load factor) in turns (AP_TECS stall
prevention). The speed estimate is filtered, and its rate taken from the inertial acceleration
along the air velocity (AP_TECS ``update_50hz`` uses the accelerometer).

The throttle comes from the airframe's thrust model through `throttle_for(va, drag_n,
ste_rate)` (the controller's feed-forward), so the energy loop closes on the residual.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sitl.onboard.plane_settings import PlaneControlSettings
from sitl.onboard.scalar import clip
from sitl.plants.rigid_body import STANDARD_GRAVITY_M_S2

G = STANDARD_GRAVITY_M_S2
#: how fast the flare's sink rate demand eases from the approach's to its own (s)
FLARE_EASE_S = 0.2
#: (airspeed m/s, drag N, specific total energy rate m²/s³) -> throttle, unclipped
ThrottleModel = Callable[[float, float, float], float]


class Tecs:
    """TECS state (demands, integrators, underspeed, speed estimate) and its update, one per
    controller step of `dt_s`."""

    def __init__(self, settings: PlaneControlSettings, dt_s: float,
                 throttle_for: ThrottleModel) -> None:
        self.settings = settings
        self.dt_s = dt_s
        self._throttle_for = throttle_for
        self.reset()

    def reset(self) -> None:
        """Forget everything (a mode change)."""
        s = self.settings
        self.started = False
        self.h_dem_rl = self.h_dem_lpf = 0.0
        self.v_dem_adj = s.cruise_airspeed_m_s
        self.v_filt = s.cruise_airspeed_m_s
        self.vdot = 0.0
        self._last_vn = self._last_ve = self._last_vd = 0.0
        self.i_thr = 0.0
        self.i_seb = 0.0
        self.underspeed = False
        self._underspeed_timer_s = 0.0
        self.last_throttle = 0.0
        self._flaring = False
        self._flare_rate = 0.0

    def suspend(self) -> None:
        """Something else flies the plane (attitude or actuator targets): the next `update`
        starts the demands and integrators afresh from the state."""
        self.started = False

    def reset_height_demand(self, height_m: float) -> None:
        """Height control restarts from here (after a climb-out, at the flare)."""
        self.h_dem_rl = self.h_dem_lpf = height_m

    def reset_integrators(self) -> None:
        self.i_thr = self.i_seb = 0.0

    def update_speed(self, airspeed: float, vn: float, ve: float, vd: float, an: float,
                     ae: float, ad: float) -> float:
        """Filter the airspeed and estimate its rate from the ground velocity (vn, ve, vd) and
        the air velocity (an, ae, ad), all NED; returns the filtered airspeed."""
        dt = self.dt_s
        if self.started:
            inv_va = 1.0 / max(airspeed, 1.0)
            acc = ((vn - self._last_vn) * an + (ve - self._last_ve) * ae
                   + (vd - self._last_vd) * ad) * inv_va / dt
            self.vdot += (acc - self.vdot) * (dt / (dt + 0.1))
            self.v_filt += (airspeed - self.v_filt) * (dt / (dt + 0.1))
        else:
            self.v_filt = airspeed
        self._last_vn, self._last_ve, self._last_vd = vn, ve, vd
        return self.v_filt

    def update(self, height: float, climb: float, va: float, h_target: float, v_target: float,
               phi_cmd: float, alpha_ff: float, drag_n: float, speed_weight: float,
               throttle_max: bool, pitch_floor: float, flare: bool, takeoff: bool = False,
               flare_sink_m_s: float | None = None) -> tuple[float, float]:
        """(pitch demand rad, throttle) for the height and climb rate (m, m/s), airspeed `va`,
        the targets, the demanded bank `phi_cmd` (its load factor raises the minimum speed),
        the trim angle of attack `alpha_ff` and the `drag_n` at the current state.
        `speed_weight`: AP_TECS's _SKE_weighting (0 height only, 1 both, 2 speed only);
        `throttle_max`: full (`takeoff`: the climb-out) throttle; `flare`: sink at
        `flare_sink_m_s` (None: `flare_sink_rate_m_s`) whatever the height demand."""
        s = self.settings
        dt = self.dt_s
        tc = s.tecs_time_constant_s
        if not self.started:
            self.started = True
            self.h_dem_rl = self.h_dem_lpf = height
            self.v_dem_adj = max(va, s.min_airspeed_m_s)
            self.i_thr = self.i_seb = 0.0
        # speed limits: the floor rises with the load factor of the demanded bank (AP_TECS)
        load_dem = 1.0 / max(math.cos(phi_cmd), 0.3)
        v_min = s.min_airspeed_m_s * math.sqrt(load_dem)
        v_max = max(s.max_airspeed_m_s, v_min)
        # underspeed protection (AP_TECS _detect_underspeed)
        if self.underspeed:
            self._underspeed_timer_s += dt
            if va >= 1.15 * s.min_airspeed_m_s and self._underspeed_timer_s > 3.0:
                self.underspeed = False
        elif va < 0.9 * s.min_airspeed_m_s and self.last_throttle >= 0.95 and not flare:
            # slow although the throttle is already at its limit: a gust is not enough
            self.underspeed = True
            self._underspeed_timer_s = 0.0
        if self.underspeed:
            throttle_max = True
            speed_weight = 2.0
            v_target = v_min
        # speed demand, acceleration limited (AP_TECS _update_speed_demand)
        v_dem = clip(v_target, v_min, v_max)
        step = s.max_acceleration_m_s2 * dt
        v_prev = self.v_dem_adj
        self.v_dem_adj = clip(v_dem, v_prev - step, v_prev + step)
        v_rate_dem = (self.v_dem_adj - v_prev) / dt
        # height demand: rate limited then lagged, the lag's rate is the feed-forward
        # (AP_TECS _update_height_demand)
        if flare:
            # the sink rate demand eases from the approach's to the flare's (AP_TECS
            # _update_height_demand blends it over about a second), so that a flare demand
            # that starts off the approach's rate does not jerk the pitch
            if not self._flaring:
                self._flaring = True
                self._flare_rate = min(climb, 0.0)
            sink = s.flare_sink_rate_m_s if flare_sink_m_s is None else flare_sink_m_s
            self._flare_rate += (-sink - self._flare_rate) * (dt / (dt + FLARE_EASE_S))
            h_rate_dem = self._flare_rate
            self.h_dem_rl += h_rate_dem * dt
            self.h_dem_lpf = self.h_dem_rl
        else:
            self._flaring = False
            lo = self.h_dem_rl - s.max_sink_rate_m_s * dt
            hi = self.h_dem_rl + s.max_climb_rate_m_s * dt
            self.h_dem_rl = clip(h_target, lo, hi)
            tau_h = s.height_demand_time_constant_s
            h_rate_dem = (self.h_dem_rl - self.h_dem_lpf) / tau_h
            self.h_dem_lpf += (self.h_dem_rl - self.h_dem_lpf) * (dt / (dt + tau_h))
        h_dem = self.h_dem_lpf
        # specific energies and their rates
        spe_err = G * (h_dem - height)
        ske = 0.5 * va * va
        ske_err = 0.5 * self.v_dem_adj * self.v_dem_adj - ske
        spe_rate_dem = G * h_rate_dem
        ske_rate_dem = va * v_rate_dem
        spe_rate = G * climb
        ske_rate = va * self.vdot
        # throttle: total energy rate = demand + error / T + integral; the potential-energy
        # error is clipped so a height error alone cannot push the speed off its limits
        spe_err_thr = clip(spe_err, min(ske - 0.5 * v_max * v_max, 0.0),
                           max(ske - 0.5 * v_min * v_min, 0.0))
        ste_err = spe_err_thr + ske_err
        ste_rate_max = G * s.max_climb_rate_m_s * 1.5
        ste_rate_min = -G * s.max_sink_rate_m_s * 1.5
        ste_rate_dem = clip(spe_rate_dem + ske_rate_dem + ste_err / tc, ste_rate_min,
                            ste_rate_max)
        # rate damping (AP_TECS THR_DAMP): also absorbs the drag model's error
        ste_rate_cmd = ste_rate_dem + s.tecs_throttle_damping * (
            ste_rate_dem - spe_rate - ske_rate)
        if throttle_max:
            throttle = s.takeoff_throttle if takeoff else 1.0
            self.i_thr = 0.0
        else:
            i_new = self.i_thr + ste_err * s.tecs_integrator_gain * dt / tc
            throttle = self._throttle_for(va, drag_n, ste_rate_cmd + i_new)
            # integrate only while the throttle is not saturated that way (anti-windup)
            if (throttle < 1.0 or ste_err < 0.0) and (throttle > 0.0 or ste_err > 0.0):
                self.i_thr = clip(i_new, ste_rate_min, ste_rate_max)
            else:
                throttle = self._throttle_for(va, drag_n, ste_rate_cmd + self.i_thr)
        # pitch: energy balance B = w_spe SPE - w_ske SKE (AP_TECS _update_pitch)
        w_ske = min(speed_weight, 1.0)
        w_spe = min(2.0 - speed_weight, 1.0)
        seb_err = spe_err * w_spe - ske_err * w_ske
        seb_rate_dem = clip(spe_rate_dem * w_spe - ske_rate_dem * w_ske + seb_err / tc,
                            -G * s.max_sink_rate_m_s, G * s.max_climb_rate_m_s)
        if flare:
            seb_rate_dem = spe_rate_dem + seb_err / tc
        seb_rate = spe_rate * w_spe - ske_rate * w_ske
        seb_rate_err = seb_rate_dem - seb_rate
        total = seb_rate_dem + s.tecs_pitch_damping * seb_rate_err
        gain_inv = 1.0 / (va * G)
        i_new = self.i_seb + seb_rate_err * s.tecs_integrator_gain * dt
        pitch = alpha_ff + (total + i_new) * gain_inv
        if s.pitch_min_rad < pitch < s.pitch_max_rad:
            self.i_seb = i_new
        pitch = alpha_ff + (total + self.i_seb) * gain_inv
        pitch = clip(max(pitch, pitch_floor), s.pitch_min_rad, s.pitch_max_rad)
        self.last_throttle = throttle
        return pitch, throttle
