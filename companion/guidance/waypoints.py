"""Waypoint guidance for a fixed wing after Capello, Guglieri & Quagliotti (2013), "A
waypoint-based guidance algorithm for mini UAVs", IFAC Proc. 46(30) 120-125, as the paper uses
it (Mammarella et al. 2022, Biosystems Eng. 223, §2.1, Eq. 1-7).

Three phases per waypoint (the paper's Fig. 7a):
1. approach: fly towards the waypoint at the cruise speed until inside its acceptance circle;
2. turn: towards the next leg within the turn-rate limit g tan(phi_max) / V (a coordinated turn
   at the bank limit) until the heading error is below 5 deg;
3. straight: along the leg with the cross-track-error rule: the heading is corrected only when
   the CTE exceeds a bound.
The leg ends (and the turn at its end waypoint starts) when the vehicle is inside that
waypoint's acceptance circle or has passed the line through it square to the leg (as
ArduPlane's "past the waypoint" test: in wind a vehicle can miss the circle and must not orbit).

The altitude reference is the paper's terrain-following ramp (Eq. 6-7, `ramp_height_m`); the
heading reference is rate limited to what the vehicle can turn, so it is always flyable.

One addition to the paper, for wind: the rules above choose a direction to travel in; the
heading reference is that direction plus the measured crab angle (heading minus ground course,
low-pass filtered), when the caller gives the course. Steering the heading alone, a steady
crosswind w leaves a standing cross-track error of about lookahead * w / V (10 m at 3 m/s with
a 40 m look-ahead, measured in the tests), which the CTE rule alone never removes.
Positions are north/east metres in one local frame; headings are radians clockwise from north.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from companion.guidance.errors import GuidanceError

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A guidance waypoint: local north/east and the height the ramp interpolates (any datum
    the caller keeps throughout, e.g. metres above mean sea level)."""

    north_m: float
    east_m: float
    height_m: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.north_m, self.east_m, self.height_m)):
            raise GuidanceError(f"waypoint with a non-finite coordinate: {self}")


@dataclass(frozen=True, slots=True)
class GuidanceSettings:
    speed_m_s: float = 12.0  # V_ref: the MH900's cruise (paper, §2)
    acceptance_radius_m: float = 30.0  # the circle that ends the approach (phase 1)
    max_bank_rad: float = math.radians(30.0)  # sets the turn-rate limit of phase 2
    heading_tolerance_rad: float = math.radians(5.0)  # ends the turn (paper: 5 deg)
    cte_bound_m: float = 3.0  # epsilon_max at the start of a leg (Eq. 3, see `cte_bound`)
    min_cte_bound_m: float = 1.0  # ... and the least it shrinks to near the leg's end
    lookahead_m: float = 40.0  # how far ahead on the leg the correction aims (Eq. 4-5)
    crab_time_constant_s: float = 2.0  # low-pass of the measured crab angle
    # fly-by turns (0: off, the paper's rules): a leg ends `fly_by_radius_m` x tan(dchi / 2)
    # before its end waypoint (dchi: the heading change onto the next leg, at most 120 deg),
    # where a turn of that radius would meet the next leg, and the turn then aims at the
    # line `turn_lookahead_m` ahead instead of flying parallel to it (see `_heading_target`)
    fly_by_radius_m: float = 0.0
    turn_lookahead_m: float = 50.0

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "acceptance_radius_m", "cte_bound_m", "min_cte_bound_m",
                     "lookahead_m", "crab_time_constant_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise GuidanceError(f"{name} must be > 0, got {value}")
        if not (math.isfinite(self.fly_by_radius_m) and self.fly_by_radius_m >= 0):
            raise GuidanceError(f"fly_by_radius_m must be >= 0, got {self.fly_by_radius_m}")
        if not (math.isfinite(self.turn_lookahead_m) and self.turn_lookahead_m > 0):
            raise GuidanceError(f"turn_lookahead_m must be > 0, got {self.turn_lookahead_m}")
        if not 0 < self.max_bank_rad < math.pi / 2:
            raise GuidanceError(f"max_bank_rad must be in (0, pi/2), got {self.max_bank_rad}")
        if not 0 < self.heading_tolerance_rad < math.pi:
            raise GuidanceError("heading_tolerance_rad must be in (0, pi)")
        if self.min_cte_bound_m > self.cte_bound_m:
            raise GuidanceError("min_cte_bound_m must not exceed cte_bound_m")

    @property
    def turn_rate_rad_s(self) -> float:
        """The heading rate of a coordinated turn at the bank limit: g tan(phi) / V."""
        return GRAVITY_M_S2 * math.tan(self.max_bank_rad) / self.speed_m_s


class Phase(Enum):
    APPROACH = "approach"
    TURN = "turn"
    STRAIGHT = "straight"
    DONE = "done"


@dataclass(frozen=True, slots=True)
class GuidanceReference:
    """What the controller tracks (V_ref, h_ref, psi_ref), and where guidance is."""

    speed_m_s: float
    height_m: float
    yaw_rad: float
    phase: Phase
    target: int  # index of the waypoint flown towards (the end of the current leg)
    cross_track_m: float  # signed, + right of the leg; 0 while approaching
    # the heading the rules chose (crab included) before the turn-rate limit: for a caller
    # that shapes the heading reference itself (e.g. with a roll-in as well as a rate limit)
    target_yaw_rad: float = math.nan


def wrap_pi(angle_rad: float) -> float:
    """The angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def bearing_rad(from_ne: tuple[float, float], to_ne: tuple[float, float]) -> float:
    return math.atan2(to_ne[1] - from_ne[1], to_ne[0] - from_ne[0])


def cross_track_m(start: Waypoint, end: Waypoint, north_m: float, east_m: float) -> float:
    """Signed distance of (north, east) from the line start -> end, + to the right.

    Eq. 1-2 give |E - m N - (E_i - m N_i)| / sqrt(m^2 + 1) with m = dE/dN; this is the same
    distance in vector form, which also holds for legs due east or west (m infinite).
    """
    dn, de = end.north_m - start.north_m, end.east_m - start.east_m
    length = math.hypot(dn, de)
    if length == 0.0:
        return 0.0
    return ((east_m - start.east_m) * dn - (north_m - start.north_m) * de) / length


def ramp_height_m(start: Waypoint, end: Waypoint, north_m: float, east_m: float) -> float:
    """Eq. 6-7: h_ref = H_i + (H_{i+1} - H_i) d / |WP_{i+1} - WP_i|, d the horizontal distance
    from WP_i. d is held within the leg (0 <= d <= length): beyond its end the ramp would
    extrapolate the slope, which the paper does not intend."""
    length = math.hypot(end.north_m - start.north_m, end.east_m - start.east_m)
    if length == 0.0:
        return end.height_m
    d = min(math.hypot(north_m - start.north_m, east_m - start.east_m), length)
    return start.height_m + (end.height_m - start.height_m) * d / length


def cte_bound(settings: GuidanceSettings, remaining_fraction: float) -> float:
    """epsilon_max, the CTE beyond which the heading is corrected.

    Eq. 3 is garbled in the paper's text: it divides the distance from the reference point to
    WP_{i+1} by the leg's length, a dimensionless ratio compared with a CTE in metres. Its
    evident intent, implemented here: a bound that shrinks as the vehicle nears the end of the
    leg (the remaining fraction of the leg), from `cte_bound_m` down to `min_cte_bound_m`, so
    the vehicle arrives on the line at the next waypoint.
    """
    fraction = min(max(remaining_fraction, 0.0), 1.0)
    return max(settings.min_cte_bound_m, settings.cte_bound_m * fraction)


class WaypointGuidance:
    """Turns the vehicle's position and heading into V_ref, h_ref and psi_ref (see module doc).

    `update` is called once per control step with the step's length; the state it keeps is the
    phase, the leg and the (rate-limited) heading reference.
    """

    def __init__(self, waypoints: Sequence[Waypoint],
                 settings: GuidanceSettings = GuidanceSettings()) -> None:
        if not waypoints:
            raise GuidanceError("guidance needs at least one waypoint")
        self.waypoints = tuple(waypoints)
        self.settings = settings
        self.phase = Phase.APPROACH
        self.target = 0
        self._yaw_ref_rad: float | None = None
        self._crab_rad = 0.0

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def start_at(self, target: int) -> None:
        """Fly towards waypoint `target` from here on: its approach for the first waypoint,
        else the leg from the one before (its turn phase), as if the vehicle had just reached
        that one (e.g. taking over from an autopilot that is already on the route)."""
        if not 0 <= target < len(self.waypoints):
            raise GuidanceError(f"no waypoint {target} (the route has {len(self.waypoints)})")
        self.target = target
        self.phase = Phase.APPROACH if target == 0 else Phase.TURN

    def _leg(self) -> tuple[Waypoint, Waypoint] | None:
        if self.phase in (Phase.TURN, Phase.STRAIGHT) and self.target > 0:
            return self.waypoints[self.target - 1], self.waypoints[self.target]
        return None

    def _fly_by_lead_m(self, start: Waypoint, end: Waypoint) -> float:
        """How far before `end` the leg start -> end hands over to the next (fly-by)."""
        radius = self.settings.fly_by_radius_m
        if radius == 0.0 or self.target + 1 >= len(self.waypoints):
            return 0.0
        after = self.waypoints[self.target + 1]
        change = abs(wrap_pi(bearing_rad((end.north_m, end.east_m), (after.north_m, after.east_m))
                             - bearing_rad((start.north_m, start.east_m),
                                           (end.north_m, end.east_m))))
        return radius * math.tan(min(change, math.radians(120.0)) / 2.0)

    def _reached(self, north_m: float, east_m: float) -> bool:
        end = self.waypoints[self.target]
        leg = self._leg()
        if leg is not None and self.settings.fly_by_radius_m > 0.0:
            start = leg[0]
            dn, de = end.north_m - start.north_m, end.east_m - start.east_m
            length = math.hypot(dn, de)
            if length == 0.0:
                return True
            along = ((north_m - start.north_m) * dn + (east_m - start.east_m) * de) / length
            return length - along <= self._fly_by_lead_m(start, end)
        if math.hypot(north_m - end.north_m, east_m - end.east_m) <= \
                self.settings.acceptance_radius_m:
            return True
        leg = self._leg()
        if leg is None:
            return False
        start = leg[0]
        dn, de = end.north_m - start.north_m, end.east_m - start.east_m
        # past the line through the end waypoint square to the leg
        return (north_m - end.north_m) * dn + (east_m - end.east_m) * de > 0.0

    def _advance(self) -> None:
        if self.target + 1 >= len(self.waypoints):
            self.phase = Phase.DONE
        else:
            self.target += 1
            self.phase = Phase.TURN

    def _heading_target(self, north_m: float, east_m: float, yaw_rad: float
                        ) -> tuple[float, float]:
        """The direction to travel in (before the crab correction and rate limiting), and the
        signed CTE."""
        here = (north_m, east_m)
        end = self.waypoints[self.target]
        leg = self._leg()
        if leg is None:  # approach: straight at the waypoint
            return bearing_rad(here, (end.north_m, end.east_m)), 0.0
        start = leg[0]
        leg_yaw = bearing_rad((start.north_m, start.east_m), (end.north_m, end.east_m))
        cte = cross_track_m(start, end, north_m, east_m)
        if self.phase is Phase.TURN and self.settings.fly_by_radius_m > 0.0:
            # fly-by: the turn aims at the line ahead (pure pursuit), so that it ends on the
            # line, not beside it; it ends on the line's heading within the CTE bound
            along = ((north_m - start.north_m) * math.cos(leg_yaw)
                     + (east_m - start.east_m) * math.sin(leg_yaw))
            ahead = max(along, 0.0) + self.settings.turn_lookahead_m
            aim = (start.north_m + ahead * math.cos(leg_yaw),
                   start.east_m + ahead * math.sin(leg_yaw))
            course = bearing_rad(here, aim)
            if (abs(wrap_pi(yaw_rad - course - self._crab_rad))
                    < self.settings.heading_tolerance_rad
                    and abs(cte) <= self.settings.cte_bound_m):
                self.phase = Phase.STRAIGHT
            else:
                return course, cte
        if self.phase is Phase.TURN:
            # the turn ends on the heading the leg needs, crab included
            if abs(wrap_pi(yaw_rad - leg_yaw - self._crab_rad)) < \
                    self.settings.heading_tolerance_rad:
                self.phase = Phase.STRAIGHT
            else:
                return leg_yaw, cte
        length = math.hypot(end.north_m - start.north_m, end.east_m - start.east_m)
        along = ((north_m - start.north_m) * math.cos(leg_yaw)
                 + (east_m - start.east_m) * math.sin(leg_yaw))
        remaining = max(length - along, 0.0)
        if abs(cte) <= cte_bound(self.settings, remaining / length if length > 0 else 0.0):
            return leg_yaw, cte
        # Eq. 4-5 (garbled: "E_ref = E_UAV + eps_r psi_ref"): the reference point is the
        # vehicle moved by the CTE onto the leg; we aim `lookahead_m` further along it, or at
        # WP_{i+1} when that is nearer, which is the paper's "segment between the UAV's
        # position and the next waypoint" at the end of a leg.
        ahead = min(max(along, 0.0) + self.settings.lookahead_m, length)
        aim = (start.north_m + ahead * math.cos(leg_yaw), start.east_m + ahead * math.sin(leg_yaw))
        return bearing_rad(here, aim), cte

    def update(self, north_m: float, east_m: float, yaw_rad: float, dt_s: float,
               course_rad: float | None = None) -> GuidanceReference:
        """One step: the vehicle's position, heading and (optional) ground course."""
        if not dt_s >= 0:
            raise GuidanceError(f"dt_s must be >= 0, got {dt_s}")
        if course_rad is not None and math.isfinite(course_rad):
            gain = min(dt_s / self.settings.crab_time_constant_s, 1.0)
            self._crab_rad += gain * (wrap_pi(yaw_rad - course_rad) - self._crab_rad)
        if self.phase is not Phase.DONE and self._reached(north_m, east_m):
            self._advance()
        settings = self.settings
        if self.phase is Phase.DONE:
            last = self.waypoints[-1]
            yaw = self._yaw_ref_rad if self._yaw_ref_rad is not None else yaw_rad
            return GuidanceReference(settings.speed_m_s, last.height_m, yaw, Phase.DONE,
                                     len(self.waypoints) - 1, 0.0, yaw)
        target_course, cte = self._heading_target(north_m, east_m, yaw_rad)
        target_yaw = target_course + self._crab_rad
        previous = self._yaw_ref_rad if self._yaw_ref_rad is not None else yaw_rad
        step = settings.turn_rate_rad_s * dt_s
        yaw_ref = wrap_pi(previous + min(max(wrap_pi(target_yaw - previous), -step), step))
        self._yaw_ref_rad = yaw_ref
        leg = self._leg()
        if leg is None:
            height = self.waypoints[self.target].height_m
        else:
            height = ramp_height_m(leg[0], leg[1], north_m, east_m)
        return GuidanceReference(settings.speed_m_s, height, yaw_ref, self.phase, self.target,
                                 cte, wrap_pi(target_yaw))
