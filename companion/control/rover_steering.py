"""The 4WS rover's steering law (Mammarella et al., Biosystems Eng. 223 (2022), §4.1.1,
Eq. 24-26, Fig. 17): a virtual wheel at the CoG steered by the lateral error, a curvature by
the heading error, then both axles from the virtual wheel.

    gamma_c = gamma_ref - K_s d_e                 (Eq. 24, plus the reference's sideslip)
    kappa_c = kappa_ref - sigma K_theta theta_e   (Eq. 25, plus the reference's curvature)
    tan dF = (a kappa + sin gamma) / cos gamma,
    tan dR = (sin gamma - b kappa) / cos gamma    (Eq. 26, rear angle counted + left)

The feed-forward terms are ours: the paper's law is proportional only, which on a curve of
curvature kappa_ref leaves a standing heading error kappa_ref / K_theta (0.37 rad on a 1.8 m
U-turn with K_theta = 1.5/m); the reference's curvature and sideslip (a crab) are what the
planner's path already asks for. Both are read `preview_s` ahead along the path (the steering
needs ~0.1-0.2 s to reach a new angle at 2 rad/s). Eq. 26's rear row is written with both axles
counted positive left (`companion.control.rover_geometry`); d_e is positive to the left of the
path's direction of travel, theta_e = theta - theta_ref, sigma = +1 forwards, -1 reversing.

Why these gains. Linearised about the path, per metre travelled (' = d/ds, ds = |V| dt):

    d_e' = theta_e + (gamma - gamma_ref),     theta_e' = sigma (kappa - kappa_ref)

(the same in reverse, with d_e and sigma as above), so the law gives d_e' = theta_e - K_s d_e,
theta_e' = -K_theta theta_e: decoupled first-order modes of spatial rates K_s and K_theta
(time constants 1 / (|V| K)), a four-wheel-steering vehicle's advantage over a car, whose
lateral error can only be corrected through its heading. With a steering lag tau (first order)
each loop becomes tau |V| s^2 + s + K = 0 in the path variable, damping
zeta = 1 / (2 sqrt(K tau |V|)). For zeta >= 0.8 at the fastest speed (1.6 m/s) and a 0.15 s lag
(2 rad/s slews 0.3 rad in 0.15 s) K <= 1.6/m; K_theta = 1.5/m (heading settles first, so it
does not drive the lateral error) and K_s = 1.0/m (a lateral error halves in 0.7 m of travel).
At 1.2 m/s, the lane speed, zeta = 0.96 (heading) and 1.2 (lateral). A steady yaw disturbance
r_d (e.g. wheels of different radii) leaves theta_e = r_d / (|V| K_theta) and d_e = theta_e / K_s:
with 2 % radius errors, ~5 mrad and ~5 mm.

A steady *lateral* disturbance is another matter: on a cross-slope the tyres need a slip angle
alpha to hold the body against gravity's side component (F = m g sin phi cos phi; Rajamani,
"Vehicle Dynamics and Control", 2nd ed. 2012, §2.3: F_y = C_alpha alpha), and the proportional
law stands off by d_e = alpha / K_s. Measured on the simulator's Parcel F, whose rows run along
a 24 % cross-slope: 3.8 cm, all along every lane; in a 1.8 m row spacing (~1.1 m free for the
1.0 m rover) enough to touch the canopy. Hence an integral term, ours like the feed-forward
(`lateral_integral_1_m2`, K_i): gamma_c gains gamma_I = sigma n(theta) . p, where n(theta) is
the body's left normal in the world and p a world-frame 2-vector integrated as
p <- p - K_i sigma d_e n(theta) ds, so that d(gamma_I)/ds = -K_i d_e. A gradient-driven crab is
linear in n(theta) . grad(h), so p holds it in the world: after a U-turn (heading + pi) the
crab needed flips sign and gamma_I with it, where a scalar integral would start the next lane
off by twice the offset. With the integral the lateral mode is d_e'' + K_s d_e' + K_i d_e = 0
per metre: K_i = K_s^2 / 4 = 0.25/m^2 makes it critically damped (a double root at 0.5/m).
Anti-windup: |p| <= `integral_limit_rad` (0.1 rad, the slip angle of a ~60 % cross-slope here),
and no integration while the steering box cuts, while the rover waits for its steering, or
below 5 cm/s.

Limits (the DiSAFA's +-23 deg and 2 rad/s): the heading loop has priority over the lateral
one. The axle angles of (gamma_ref, kappa_c) are clipped into the +-23 deg box first; the lateral
correction is then added as far as the box allows (the largest lambda in [0, 1] with
t_base + lambda (t_c - t_base) inside, in tan d coordinates); the result is rate-limited against
the previous command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.control.errors import ControlSettingsError
from companion.control.rover_geometry import RoverGeometry, axle_tangents


@dataclass(frozen=True)
class SteeringGains:
    """K_s (rad of CoG sideslip per metre of lateral error), K_theta (1/m of curvature per
    rad of heading error), the feed-forward preview, and the lateral integral K_i (rad of
    sideslip per metre of lateral error per metre travelled) with its limit (module
    docstring; 0 switches the integral off: the paper's proportional law)."""

    lateral_gain_rad_m: float = 1.0
    heading_gain_1_m: float = 1.5
    preview_s: float = 0.1
    lateral_integral_1_m2: float = 0.25
    integral_limit_rad: float = 0.1

    def __post_init__(self) -> None:
        for name in ("lateral_gain_rad_m", "heading_gain_1_m", "preview_s",
                     "lateral_integral_1_m2", "integral_limit_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ControlSettingsError(f"SteeringGains.{name} must be finite and >= 0, "
                                           f"got {value!r}")


def steering_law(lateral_error_m: float, heading_error_rad: float, ref_sideslip_rad: float,
                 ref_curvature_1_m: float, direction: int,
                 gains: SteeringGains) -> tuple[float, float]:
    """(gamma_c, kappa_c) of Eq. 24-25 with the reference as feed-forward (module docstring)."""
    gamma = ref_sideslip_rad - gains.lateral_gain_rad_m * lateral_error_m
    kappa = ref_curvature_1_m - direction * gains.heading_gain_1_m * heading_error_rad
    return gamma, kappa


class SteeringCommand(NamedTuple):
    delta_front_rad: float  # the command, within the limits and the rate limit (+ left)
    delta_rear_rad: float
    target_front_rad: float  # before the rate limit
    target_rear_rad: float
    saturated: bool  # the +-23 deg box cut the law's angles
    rate_limited: bool  # the rate limit held the command back from the target


def _box_fraction(base: float, full: float, limit: float) -> float:
    """The largest lambda in [0, 1] with |base + lambda (full - base)| <= limit, for
    |base| <= limit."""
    step = full - base
    if step > 0.0 and base + step > limit:
        return (limit - base) / step
    if step < 0.0 and base + step < -limit:
        return (-limit - base) / step
    return 1.0


class SteeringAllocator:
    """Eq. 26 within the +-23 deg box (heading first, then the lateral correction) and the
    2 rad/s rate limit; keeps the previous command."""

    def __init__(self, geometry: RoverGeometry | None = None) -> None:
        self.geometry = geometry if geometry is not None else RoverGeometry()
        self._tan_limit = math.tan(self.geometry.max_steer_rad)
        self._prev: tuple[float, float] | None = None

    def reset(self, delta_front_rad: float | None = None,
              delta_rear_rad: float | None = None) -> None:
        """Start the rate limit from these angles (e.g. as measured), or from the first
        target when None."""
        if delta_front_rad is None or delta_rear_rad is None:
            self._prev = None
        else:
            self._prev = (delta_front_rad, delta_rear_rad)

    @property
    def previous(self) -> tuple[float, float] | None:
        return self._prev

    def allocate(self, base_sideslip_rad: float, sideslip_rad: float, curvature_1_m: float
                 ) -> tuple[float, float, bool]:
        """Axle angles (front, rear) for (gamma, kappa) within the box: (gamma_base, kappa)
        first, then towards gamma as far as the box allows. Also says whether it cut."""
        lim = self._tan_limit
        g = self.geometry
        bf, br = axle_tangents(base_sideslip_rad, curvature_1_m, g)
        saturated = abs(bf) > lim or abs(br) > lim
        bf, br = max(-lim, min(lim, bf)), max(-lim, min(lim, br))
        ff, fr = axle_tangents(sideslip_rad, curvature_1_m, g)
        lam = min(_box_fraction(bf, ff, lim), _box_fraction(br, fr, lim))
        if lam < 1.0:
            saturated = True
        return (math.atan(bf + lam * (ff - bf)), math.atan(br + lam * (fr - br)), saturated)

    def step(self, base_sideslip_rad: float, sideslip_rad: float, curvature_1_m: float,
             dt_s: float) -> SteeringCommand:
        """The command for this step: allocated, then rate-limited over `dt_s`."""
        tf, tr, saturated = self.allocate(base_sideslip_rad, sideslip_rad, curvature_1_m)
        if self._prev is None:
            self._prev = (tf, tr)
        pf, pr = self._prev
        room = self.geometry.max_steer_rate_rad_s * max(dt_s, 0.0)
        df = pf + max(-room, min(room, tf - pf))
        dr = pr + max(-room, min(room, tr - pr))
        self._prev = (df, dr)
        return SteeringCommand(df, dr, tf, tr, saturated, df != tf or dr != tr)
