"""The DiSAFA 4WS rover as the companion knows it: its dimensions, footprint and limits, one
definition for the planners (`companion.planning`) and the controller (`companion.control`).

Facts from the paper (Mammarella et al., Biosystems Eng. 223 (2022), §1 and Fig. 17;
docs/paper.md): 1.5 m long, 1.0 m wide, front axle 0.75 m ahead of the centre of gravity (CoG),
Ackermann steering on both axles within +-23 deg, ~2 rad/s steering rate, ~8 rad/s wheel speed.
Assumed: the rear axle 0.75 m behind the CoG and a 1.0 m track (the body with its wheels at the
corners), a 0.2 m wheel radius (so 8 rad/s is 1.6 m/s) — the values the simulator's plant
assumes, restated here because the companion never imports the SITL (its model is its own).

Frame and signs, for every user of this geometry: body axes x forward, y **left**; steering
angles positive to the left (counter-clockwise) on both axles. `mission_io.rover4ws` counts
them positive to the right (delta_right = -delta_left).

The footprint (the 1.5 x 1.0 m rectangle centred on the CoG) is covered for the planners'
collision checks by `footprint_discs` discs along the body axis (the paper's "circular safe
zone", one disc per slice) and measured on its outline (`perimeter_body_m`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.errors import CompanionError

FloatArray = NDArray[np.float64]


class RoverGeometryError(CompanionError, ValueError):
    """A rover dimension or limit out of its range (names the field)."""


@dataclass(frozen=True)
class RoverGeometry:
    """Dimensions and limits of the DiSAFA 4WS rover (module docstring); SI units."""

    length_m: float = 1.5
    width_m: float = 1.0
    front_axle_m: float = 0.75
    rear_axle_m: float = 0.75
    track_m: float = 1.0
    wheel_radius_m: float = 0.2
    max_steer_rad: float = math.radians(23.0)
    max_steer_rate_rad_s: float = 2.0
    max_wheel_speed_rad_s: float = 8.0
    #: discs covering the footprint, along the body axis (the "circular safe zones")
    footprint_discs: int = 3

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m", "track_m", "wheel_radius_m", "max_steer_rad",
                     "max_steer_rate_rad_s", "max_wheel_speed_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise RoverGeometryError(f"RoverGeometry.{name} must be finite and > 0, "
                                         f"got {value!r}")
        for name in ("front_axle_m", "rear_axle_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise RoverGeometryError(f"RoverGeometry.{name} must be finite and >= 0, "
                                         f"got {value!r}")
        if self.wheelbase_m <= 0.0:
            raise RoverGeometryError("RoverGeometry: front_axle_m + rear_axle_m must be > 0")
        if not self.max_steer_rad < math.pi / 2.0:
            raise RoverGeometryError("RoverGeometry.max_steer_rad must be below 90 deg")
        if isinstance(self.footprint_discs, bool) or not isinstance(self.footprint_discs, int) \
                or self.footprint_discs < 1:
            raise RoverGeometryError("RoverGeometry.footprint_discs must be an int >= 1, got "
                                     f"{self.footprint_discs!r}")

    @property
    def wheelbase_m(self) -> float:
        return self.front_axle_m + self.rear_axle_m

    @property
    def max_rim_speed_m_s(self) -> float:
        """A wheel's ground speed at the wheel speed limit (8 rad/s x 0.2 m = 1.6 m/s)."""
        return self.max_wheel_speed_rad_s * self.wheel_radius_m

    @property
    def max_speed_m_s(self) -> float:
        """The CoG's top speed, driving straight: `max_rim_speed_m_s`."""
        return self.max_rim_speed_m_s

    @property
    def max_curvature_1_m(self) -> float:
        """The tightest path curvature of the CoG: both axles at full lock, counter-phase.
        With every wheel axis through one ICR, per unit forward body speed the lateral speed
        is w = (b tan dF + a tan dR) / L and the yaw rate r = (tan dF - tan dR) / L, so the
        curvature is r cos(atan w) (docs/rover_control.md §1)."""
        t = math.tan(self.max_steer_rad)
        w = (self.rear_axle_m * t - self.front_axle_m * t) / self.wheelbase_m
        return 2.0 * t / self.wheelbase_m * math.cos(math.atan(w))

    @property
    def min_turn_radius_m(self) -> float:
        return 1.0 / self.max_curvature_1_m

    def wheel_positions_m(self) -> tuple[tuple[float, float], ...]:
        """Body-frame wheel centres (x forward, y left) in the order fl, fr, rl, rr, as plain
        floats (the controller's per-step arithmetic; `np.asarray` for arrays)."""
        a, b, h = self.front_axle_m, self.rear_axle_m, 0.5 * self.track_m
        return ((a, h), (a, -h), (-b, h), (-b, -h))

    def disc_offsets_m(self) -> FloatArray:
        """Body-x positions of the footprint discs' centres (CoG at 0)."""
        n = self.footprint_discs
        seg = self.length_m / n
        return np.asarray(-0.5 * self.length_m + seg * (np.arange(n) + 0.5), float)

    @property
    def disc_radius_m(self) -> float:
        """Radius of discs that cover the footprint rectangle (each covers a length/n slice)."""
        return math.hypot(0.5 * self.length_m / self.footprint_discs, 0.5 * self.width_m)

    def perimeter_body_m(self, spacing_m: float = 0.05) -> FloatArray:
        """Points on the footprint's outline, body frame (x forward, y left), (n, 2)."""
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw], [hl, hw]])
        pts = []
        for p, q in itertools.pairwise(corners):
            n = max(2, math.ceil(float(np.hypot(*(q - p))) / spacing_m) + 1)
            pts.append(p + np.linspace(0.0, 1.0, n)[:-1, None] * (q - p))
        return np.vstack(pts)


__all__ = ["RoverGeometry", "RoverGeometryError"]
