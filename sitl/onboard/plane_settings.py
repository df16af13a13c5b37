"""Gains and limits of the plane's onboard control (`sitl.onboard.plane.PlaneController` and
the laws it is built from: `sitl.onboard.l1`, `sitl.onboard.tecs`, `sitl.onboard.lateral_lqr`)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields

from sitl.errors import SettingsError


@dataclass(frozen=True)
class PlaneControlSettings:
    """Gains and limits of `PlaneController` (SI units, radians). Defaults: the MH900 model."""

    # --- speeds (PAPER: cruise 12-15 m/s) and attitude limits
    cruise_airspeed_m_s: float = 12.0
    #: stall protection floor (the model trims level flight down to ~9.5 m/s on its elevons;
    #: 11 m/s keeps aileron authority in turns)
    min_airspeed_m_s: float = 11.0
    max_airspeed_m_s: float = 18.0
    #: 1-g stall speed for the bank limit at low airspeed (ArduPlane stall prevention)
    stall_airspeed_m_s: float = 9.5
    bank_limit_rad: float = math.radians(35.0)
    level_bank_limit_rad: float = math.radians(10.0)
    pitch_max_rad: float = math.radians(25.0)
    pitch_min_rad: float = math.radians(-20.0)
    # --- L1 guidance (AP_L1_Control NAVL1_PERIOD, NAVL1_DAMPING)
    l1_period_s: float = 15.0
    l1_damping: float = 0.75
    loiter_radius_m: float = 60.0
    # --- TECS (AP_TECS TECS_TIME_CONST, TECS_INTEG_GAIN, TECS_CLMB_MAX, TECS_SINK_MAX,
    # TECS_HDEM_TCONST, TECS_PTCH_DAMP)
    tecs_time_constant_s: float = 5.0
    tecs_integrator_gain: float = 0.1
    tecs_pitch_damping: float = 0.3
    tecs_throttle_damping: float = 0.5
    max_climb_rate_m_s: float = 4.0
    max_sink_rate_m_s: float = 3.0
    height_demand_time_constant_s: float = 3.0
    max_acceleration_m_s2: float = 1.0
    # --- lateral inner loop: LQR on the linearised lateral dynamics (see the module docstring)
    #: how fast the demanded turn rate may change
    max_turn_acceleration_rad_s2: float = 0.5
    #: the same, and the L1 period's floor, on a weathercock-unstable airframe
    unstable_turn_acceleration_rad_s2: float = 0.03
    unstable_l1_period_s: float = 30.0
    #: LQR weights as the deviations that cost one unit (Bryson's rule): sideslip velocity,
    #: roll rate, yaw rate, bank, integral of the yaw-rate error, aileron
    lqr_sideslip_velocity_m_s: float = 1.0
    lqr_roll_rate_rad_s: float = 1.0
    lqr_yaw_rate_rad_s: float = 0.05
    lqr_bank_rad: float = 0.1
    lqr_yaw_rate_integral_rad: float = 0.1
    lqr_aileron_rad: float = 0.05
    #: airspeeds (m/s) of the gain schedule's design points (level trims of the plant)
    lqr_airspeeds_m_s: tuple[float, ...] = (10.0, 11.0, 12.0, 13.0, 14.0, 16.0, 18.0, 20.0)
    # --- pitch loop (B&M 2012 ch. 6.4; AP_PitchController)
    pitch_time_constant_s: float = 0.4
    max_pitch_rate_rad_s: float = math.radians(60.0)
    pitch_rate_p: float = 0.12
    pitch_rate_i: float = 0.5
    pitch_rate_ff: float = 0.07
    #: integrator limit of the pitch-rate loop (rad of elevator)
    rate_integrator_limit_rad: float = math.radians(10.0)
    # --- takeoff and landing
    takeoff_pitch_rad: float = math.radians(12.0)
    #: climb-out throttle (ArduPlane TKOFF_THR_MAX): the model's thrust/weight of 1.14 would
    #: climb at ~18 m/s with full power even at the pitch limit
    takeoff_throttle: float = 0.9
    land_airspeed_m_s: float = 11.5
    glide_slope_rad: float = math.radians(6.0)
    #: flare at this height above the land point (ArduPlane LAND_FLARE_ALT) or this long
    #: before reaching it at the approach's sink rate (LAND_FLARE_SEC; 0: the height only)
    flare_height_m: float = 3.0
    flare_time_s: float = 2.0
    flare_sink_rate_m_s: float = 0.4

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(isinstance(v, float | int) and math.isfinite(v) for v in values):
                raise SettingsError(f"PlaneControlSettings.{f.name} must be finite numbers")
        speeds = self.lqr_airspeeds_m_s
        if len(speeds) < 1 or any(b <= a for a, b in itertools.pairwise(speeds)):
            raise SettingsError("lqr_airspeeds_m_s must be increasing, at least one")
        positive = ("cruise_airspeed_m_s", "min_airspeed_m_s", "max_airspeed_m_s",
                    "max_turn_acceleration_rad_s2", "unstable_turn_acceleration_rad_s2",
                    "unstable_l1_period_s", "lqr_sideslip_velocity_m_s",
                    "lqr_roll_rate_rad_s", "lqr_yaw_rate_rad_s", "lqr_bank_rad",
                    "lqr_yaw_rate_integral_rad", "lqr_aileron_rad",
                    "stall_airspeed_m_s", "bank_limit_rad", "level_bank_limit_rad",
                    "pitch_max_rad", "l1_period_s", "l1_damping", "loiter_radius_m",
                    "tecs_time_constant_s", "max_climb_rate_m_s", "max_sink_rate_m_s",
                    "height_demand_time_constant_s", "max_acceleration_m_s2",
                    "pitch_time_constant_s",
                    "max_pitch_rate_rad_s", "land_airspeed_m_s", "glide_slope_rad",
                    "flare_height_m", "flare_sink_rate_m_s")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise SettingsError(f"PlaneControlSettings.{name} must be > 0")
        nonneg = ("tecs_integrator_gain", "tecs_pitch_damping", "tecs_throttle_damping",
                  "flare_time_s",
                  "pitch_rate_p", "pitch_rate_i", "pitch_rate_ff", "rate_integrator_limit_rad",
                  "takeoff_pitch_rad")
        for name in nonneg:
            if getattr(self, name) < 0.0:
                raise SettingsError(f"PlaneControlSettings.{name} must be >= 0")
        if not (self.stall_airspeed_m_s <= self.min_airspeed_m_s <= self.cruise_airspeed_m_s
                <= self.max_airspeed_m_s):
            raise SettingsError("need stall <= min <= cruise <= max airspeed")
        if not self.min_airspeed_m_s <= self.land_airspeed_m_s <= self.max_airspeed_m_s:
            raise SettingsError("land_airspeed_m_s must lie within the airspeed limits")
        if self.bank_limit_rad >= math.radians(80.0) or self.level_bank_limit_rad > (
                self.bank_limit_rad):
            raise SettingsError("need level_bank_limit_rad <= bank_limit_rad < 80 deg")
        if not 0.0 < self.takeoff_throttle <= 1.0:
            raise SettingsError("takeoff_throttle must be in (0, 1]")
        if self.pitch_min_rad >= 0.0 or self.takeoff_pitch_rad > self.pitch_max_rad:
            raise SettingsError("need pitch_min_rad < 0 and takeoff_pitch_rad <= pitch_max_rad")
        if self.glide_slope_rad >= math.radians(30.0):
            raise SettingsError("glide_slope_rad must be below 30 deg")
