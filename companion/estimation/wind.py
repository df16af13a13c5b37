"""The horizontal wind, estimated on the companion from what the autopilot streams.

The flying wing's controller needs its velocities relative to the AIR (`companion.control`,
docs/control.md): ground velocity minus the wind. The autopilot streams the ground velocity
and attitude (ODOMETRY) and the true airspeed (VFR_HUD.airspeed), not the wind; this filter
estimates it the way ArduPilot's EKF3 does for a fixed wing, reduced to what the companion
needs: the horizontal wind (north, east) as a random walk, corrected at every state by

1. the true airspeed: |v_g - w| = Va (ArduPilot: `NavEKF3_core::FuseAirspeed`);
2. a synthetic sideslip of zero: the air velocity has no component along the body's y axis,
   (R e_y) . (v_g - w) = 0 (ArduPilot: `NavEKF3_core::FuseSideslip`, "synthetic sideslip
   fusion" for fixed-wing aircraft; both in libraries/AP_NavEKF3/AP_NavEKF3_AirDataFusion.cpp).

The ground velocity and the attitude are taken as known (ODOMETRY is the autopilot's own
estimate), so the state is the wind alone: two states, two scalar updates per step, each
linearised at the current estimate (an extended Kalman filter). The airspeed gives the wind
along the nose, the sideslip the wind across it, so the wind is observable on a straight leg
too. The vertical wind is not estimated (nothing measures the angle of attack): it stays in
the controller's disturbance, as does every gust faster than the filter (its time constant is
several seconds by design: a sideslip that lasts a Dutch-roll period must stay visible to the
controller, not be explained away as wind).

Updates are skipped below `min_airspeed_m_s` (on the ground, in the launch) and when an
innovation is beyond `gate_sigmas` standard deviations (ArduPilot's innovation gates,
EK3_EAS_I_GATE and the sideslip gate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.estimation.errors import EstimationError


@dataclass(frozen=True)
class WindEstimatorSettings:
    """- `process_noise_m_s_per_sqrt_s`: the random walk of the wind (spectral density's
      square root): with the measurement noises below it sets the filter's time constant
      (~8 s at 12 m/s and 50 Hz).
    - `airspeed_noise_m_s`, `sideslip_noise_rad`: measurement standard deviations; the
      sideslip's is the sideslip a flying wing really has in turns and turbulence.
    - `initial_sigma_m_s`: the first estimate's (zero) standard deviation per axis.
    - `min_airspeed_m_s`: no updates below (on the ground, in a hand launch).
    - `gate_sigmas`: an innovation beyond this many standard deviations is not fused.
    - `max_wind_m_s`: the estimate is held within this speed (the MH900 tolerates 11.1 m/s).
    """

    process_noise_m_s_per_sqrt_s: float = 0.02
    airspeed_noise_m_s: float = 0.5
    sideslip_noise_rad: float = 0.1
    initial_sigma_m_s: float = 3.0
    min_airspeed_m_s: float = 6.0
    gate_sigmas: float = 5.0
    max_wind_m_s: float = 15.0

    def __post_init__(self) -> None:
        for name in ("process_noise_m_s_per_sqrt_s", "airspeed_noise_m_s",
                     "sideslip_noise_rad", "initial_sigma_m_s", "min_airspeed_m_s",
                     "gate_sigmas", "max_wind_m_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise EstimationError(f"WindEstimatorSettings.{name} must be > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class WindEstimate:
    """The wind (NED, the air's velocity over the ground; down 0) and its standard deviation."""

    north_m_s: float
    east_m_s: float
    sigma_north_m_s: float
    sigma_east_m_s: float

    @property
    def ned_m_s(self) -> tuple[float, float, float]:
        return (self.north_m_s, self.east_m_s, 0.0)

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.north_m_s, self.east_m_s)


class WindEstimator:
    """The filter of the module docstring: `update` once per state."""

    def __init__(self, settings: WindEstimatorSettings | None = None) -> None:
        self.settings = settings if settings is not None else WindEstimatorSettings()
        self.reset()

    def reset(self) -> None:
        s = self.settings.initial_sigma_m_s
        self._w = [0.0, 0.0]
        self._p = [[s * s, 0.0], [0.0, s * s]]
        self.fused_airspeed = 0
        self.fused_sideslip = 0
        self.rejected = 0

    @property
    def estimate(self) -> WindEstimate:
        p = self._p
        return WindEstimate(self._w[0], self._w[1], math.sqrt(p[0][0]), math.sqrt(p[1][1]))

    def update(self, dt_s: float, ground_velocity_ned_m_s: tuple[float, float, float],
               body_y_ned: tuple[float, float, float],
               airspeed_m_s: float | None) -> WindEstimate:
        """One step: `dt_s` since the last, the ground velocity (NED), the body's y axis in
        NED (the rotation body -> NED's second column) and the true airspeed (None when no
        fresh measurement came)."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise EstimationError(f"dt_s must be >= 0, got {dt_s!r}")
        vn, ve, vd = ground_velocity_ned_m_s
        if not all(math.isfinite(v) for v in (vn, ve, vd, *body_y_ned)):
            raise EstimationError("a non-finite velocity or attitude")
        s = self.settings
        q = s.process_noise_m_s_per_sqrt_s ** 2 * dt_s
        p = self._p
        p[0][0] += q
        p[1][1] += q
        an, ae = vn - self._w[0], ve - self._w[1]
        air = math.sqrt(an * an + ae * ae + vd * vd)
        reference = airspeed_m_s if airspeed_m_s is not None and math.isfinite(
            airspeed_m_s) else air
        if reference < s.min_airspeed_m_s or air < 1e-3:
            return self.estimate
        if airspeed_m_s is not None and math.isfinite(airspeed_m_s):
            # |v_g - w| = Va: H = -(a_n, a_e) / |a|
            if self._fuse(airspeed_m_s - air, (-an / air, -ae / air), s.airspeed_noise_m_s):
                self.fused_airspeed += 1
            an, ae = vn - self._w[0], ve - self._w[1]
        # (R e_y) . (v_g - w) = 0: H = -(y_n, y_e)
        yn, ye, yd = body_y_ned
        predicted = yn * an + ye * ae + yd * vd
        if self._fuse(-predicted, (-yn, -ye), s.sideslip_noise_rad * reference):
            self.fused_sideslip += 1
        speed = math.hypot(self._w[0], self._w[1])
        if speed > s.max_wind_m_s:
            self._w = [self._w[0] * s.max_wind_m_s / speed, self._w[1] * s.max_wind_m_s / speed]
        return self.estimate

    def _fuse(self, innovation: float, h: tuple[float, float], sigma: float) -> bool:
        """One scalar Kalman update with measurement row `h`; False when gated out."""
        p = self._p
        ph0 = p[0][0] * h[0] + p[0][1] * h[1]
        ph1 = p[1][0] * h[0] + p[1][1] * h[1]
        variance = h[0] * ph0 + h[1] * ph1 + sigma * sigma
        if innovation * innovation > self.settings.gate_sigmas ** 2 * variance:
            self.rejected += 1
            return False
        k0, k1 = ph0 / variance, ph1 / variance
        self._w[0] += k0 * innovation
        self._w[1] += k1 * innovation
        # Joseph-free form P - K H P, symmetrised (two states: cheap and well conditioned)
        p00 = p[0][0] - k0 * ph0
        p11 = p[1][1] - k1 * ph1
        p01 = 0.5 * ((p[0][1] - k0 * ph1) + (p[1][0] - k1 * ph0))
        self._p = [[p00, p01], [p01, p11]]
        return True
