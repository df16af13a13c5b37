"""Navigation procedures: what a mode or a mission item does over time, as a small state machine
that turns the vehicle's state into a `NavTarget` at the navigation rate.

Each procedure's `update(state)` returns the target and sets `done` when its end condition
holds (altitude reached, landed, arrived, turns flown). Modes (TAKEOFF, LAND, RTL, HOLD) and
mission items (NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_WAYPOINT, NAV_LOITER_*) share
them, as ArduPilot's AUTO runs the RTL and LAND code of its modes for those items.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.autopilot.modes import VehicleKind
from sitl.autopilot.vehicle import VehicleState
from sitl.onboard.targets import FlyTo, Hold, Idle, Land, Loiter, NavTarget, Takeoff

Vector3 = tuple[float, float, float]

#: how long an aircraft must sit still on the ground to count as landed (ArduCopter's land
#: detector waits 1 s of low throttle and no climb)
LANDED_AFTER_S = 1.0


@dataclass(frozen=True, slots=True)
class NavDefaults:
    """The numbers the procedures need from the parameter table."""

    kind: VehicleKind
    cruise_speed_m_s: float
    acceptance_radius_m: float
    loiter_radius_m: float
    #: a plane's L1 distance at cruise (AP_L1_Control: L1 = damping period V / pi)
    l1_distance_m: float = 0.0


def turn_distance_m(radius_m: float, l1_distance_m: float, turn_rad: float) -> float:
    """How far before a waypoint a plane counts it reached, for a turn of `turn_rad` onto the
    next leg (ArduPlane verify_nav_wp with AP_L1_Control::turn_distance): min(WP_RADIUS, L1)
    for a turn of 90 degrees or more, in proportion below; 0 for a straight continuation, so
    that only the finish line through the waypoint counts."""
    base = min(radius_m, l1_distance_m) if l1_distance_m > 0 else radius_m
    turn = abs(turn_rad)
    return base if turn >= math.pi / 2 else base * (turn / (math.pi / 2))


def bearing_rad(a: Vector3, b: Vector3) -> float:
    """The horizontal bearing from a to b (from north, clockwise)."""
    return math.atan2(b[1] - a[1], b[0] - a[0])


def wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def past_finish_line(p: Vector3, origin: Vector3, target: Vector3) -> bool:
    """Past the line through `target` perpendicular to the leg origin -> target (ArduPilot
    Location::past_interval_finish_line); False for a leg shorter than a metre."""
    leg_n, leg_e = target[0] - origin[0], target[1] - origin[1]
    length = math.hypot(leg_n, leg_e)
    if length <= 1.0:
        return False
    along = ((p[0] - origin[0]) * leg_n + (p[1] - origin[1]) * leg_e) / length
    return along >= length


def horizontal_distance(a: Vector3, b: Vector3) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def distance(a: Vector3, b: Vector3) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


class Procedure:
    """Base: `update` returns the target; `done` says the procedure's goal is met."""

    done: bool = False

    def update(self, s: VehicleState) -> NavTarget:
        raise NotImplementedError


class HoldHere(Procedure):
    """Copter hover / rover stop / plane loiter at a point (never done)."""

    def __init__(self, position_ned_m: Vector3, yaw_rad: float | None, kind: VehicleKind,
                 loiter_radius_m: float) -> None:
        if kind is VehicleKind.PLANE:
            self._target: NavTarget = Loiter(position_ned_m, loiter_radius_m)
        else:
            self._target = Hold(position_ned_m, yaw_rad)

    def update(self, s: VehicleState) -> NavTarget:
        return self._target


class TakeoffTo(Procedure):
    """Climb to `altitude_down_m` over the start point; done within `tolerance_m` (ArduCopter
    counts the take-off complete at the target altitude; ArduPlane at TKOFF_ALT)."""

    def __init__(self, position_ned_m: Vector3, altitude_down_m: float, kind: VehicleKind,
                 pitch_min_rad: float | None = None) -> None:
        self._target = Takeoff(position_ned_m, altitude_down_m, pitch_min_rad)
        self._alt_down = altitude_down_m
        self.altitude_down_m = altitude_down_m
        #: where to hold once up
        self.top_ned_m: Vector3 = (position_ned_m[0], position_ned_m[1], altitude_down_m)
        self._tolerance = 2.0 if kind is VehicleKind.PLANE else 0.25

    def update(self, s: VehicleState) -> NavTarget:
        if s.position_ned_m[2] <= self._alt_down + self._tolerance and not s.on_ground:
            self.done = True
        return self._target


class LandAt(Procedure):
    """Descend and touch down; done once still on the ground for LANDED_AFTER_S."""

    def __init__(self, position_ned_m: Vector3, ground_down_m: float) -> None:
        self._target = Land(position_ned_m, ground_down_m)
        self._still_since: float | None = None

    def update(self, s: VehicleState) -> NavTarget:
        still = s.on_ground and s.groundspeed_m_s < 0.5 and abs(s.velocity_ned_m_s[2]) < 0.3
        if still:
            if self._still_since is None:
                self._still_since = s.time_s
            elif s.time_s - self._still_since >= LANDED_AFTER_S:
                self.done = True
        else:
            self._still_since = None
        return self._target


#: a plane's final approach steeper than this loiters down first (the sink limit at the
#: landing airspeed is ~15 deg), to the height of a `NOMINAL_GLIDE_SLOPE_RAD` approach
MAX_APPROACH_SLOPE_RAD = math.radians(10.0)
NOMINAL_GLIDE_SLOPE_RAD = math.radians(6.0)


class PlaneLanding(Procedure):
    """A plane's landing, planned as ArduPlane's slope landing flies it (AP_Landing_Slope):

    1. if the final approach from `origin_ned_m` (the previous waypoint, with its altitude)
       would be steeper than MAX_APPROACH_SLOPE_RAD, loiter down first: circle the origin (the
       loiter radius) down to the height of a NOMINAL_GLIDE_SLOPE_RAD approach from there,
       and leave the circle lined up with the land point (within 10 degrees, as a loiter's
       exit), the approach then starting where it left;
    2. the final approach: a `Land` target, the onboard controller's glide slope from the
       origin aimed short of the point by the flare's length, and the flare (LAND_FLARE_ALT,
       LAND_FLARE_SEC), so that the flare ends at the point;
    3. on the ground: the motor off (`Idle`), the ground roll; done once still for
       LANDED_AFTER_S.
    """

    def __init__(self, position_ned_m: Vector3, ground_down_m: float, origin_ned_m: Vector3,
                 defaults: NavDefaults, flare_height_m: float | None = None,
                 flare_time_s: float | None = None) -> None:
        self.position_ned_m = position_ned_m
        self._ground = ground_down_m
        self._flare = (flare_height_m, flare_time_s)
        self._radius = defaults.loiter_radius_m
        self._still_since: float | None = None
        self._touched = False
        distance_m = horizontal_distance(origin_ned_m, position_ned_m)
        height_m = ground_down_m - origin_ned_m[2]
        self._loiter: LoiterAt | None = None
        if distance_m > 1.0 and height_m > distance_m * math.tan(MAX_APPROACH_SLOPE_RAD):
            down = ground_down_m - distance_m * math.tan(NOMINAL_GLIDE_SLOPE_RAD)
            centre = (origin_ned_m[0], origin_ned_m[1], down)
            self._loiter = LoiterAt(centre, self._radius, True, defaults, origin_ned_m=None,
                                    to_altitude=True, exit_toward_ned_m=position_ned_m)
            self._target: NavTarget = self._land(None)
        else:
            self._target = self._land(origin_ned_m)

    def _land(self, origin: Vector3 | None) -> Land:
        return Land(self.position_ned_m, self._ground, origin, *self._flare)

    @property
    def loitering(self) -> bool:
        """Still descending in the loiter before the final approach."""
        return self._loiter is not None

    def update(self, s: VehicleState) -> NavTarget:
        loiter = self._loiter
        if loiter is not None:
            target = loiter.update(s)
            if not loiter.done:
                return target
            self._loiter = None
            self._target = self._land(s.position_ned_m)  # the approach starts here
        if s.on_ground and not self._touched:
            self._touched = True  # touchdown: the motor off, roll out
            self._target = Idle()
        still = s.on_ground and s.groundspeed_m_s < 0.5 and abs(s.velocity_ned_m_s[2]) < 0.3
        if still:
            if self._still_since is None:
                self._still_since = s.time_s
            elif s.time_s - self._still_since >= LANDED_AFTER_S:
                self.done = True
        else:
            self._still_since = None
        return self._target


class GoTo(Procedure):
    """Fly to a point (tracking the leg from `origin`), then stay `hold_s` there.

    Reached: a copter within the acceptance radius (3-D), a rover within it horizontally; a
    plane within it horizontally or past the finish line through the waypoint, perpendicular to
    the leg from `origin` (ArduPlane verify_nav_wp). `acceptance_radius_m` None is the
    vehicle's default (WP_RADIUS, NAV_ACC_RAD); a plane's mission waypoint passes its own
    (`turn_distance_m`, 0 on a straight continuation: the finish line alone).
    """

    def __init__(self, target_ned_m: Vector3, origin_ned_m: Vector3 | None, speed_m_s: float,
                 defaults: NavDefaults, acceptance_radius_m: float | None = None,
                 hold_s: float = 0.0) -> None:
        self.target_ned_m = target_ned_m
        self.origin_ned_m = origin_ned_m
        self.speed_m_s = speed_m_s
        self._defaults = defaults
        self._radius = (acceptance_radius_m if acceptance_radius_m is not None
                        and acceptance_radius_m >= 0 else defaults.acceptance_radius_m)
        self._hold_s = max(hold_s, 0.0)
        self._arrived_at: float | None = None
        self._hold = HoldHere(target_ned_m, None, defaults.kind, defaults.loiter_radius_m)
        #: terrain following: the altitude the vehicle should have now (None = the target's)
        self.down_now_m: float | None = None

    @property
    def acceptance_radius_m(self) -> float:
        return self._radius

    def reached(self, s: VehicleState) -> bool:
        p, t = s.position_ned_m, self.target_ned_m
        kind = self._defaults.kind
        if kind is VehicleKind.COPTER:
            return distance(p, t) <= self._radius
        if horizontal_distance(p, t) <= self._radius:
            return True
        o = self.origin_ned_m
        return kind is VehicleKind.PLANE and o is not None and past_finish_line(p, o, t)

    def update(self, s: VehicleState) -> NavTarget:
        if self._arrived_at is None and self.reached(s):
            self._arrived_at = s.time_s
        if self._arrived_at is not None:
            if s.time_s - self._arrived_at >= self._hold_s:
                self.done = True
            if self._hold_s > 0:
                return self._hold.update(s)
        t, o = self.target_ned_m, self.origin_ned_m
        if self.down_now_m is not None:
            t = (t[0], t[1], self.down_now_m)
            o = (o[0], o[1], self.down_now_m) if o is not None else None
        return FlyTo(t, o, self.speed_m_s)


#: ArduPlane's loiter altitude tolerance (Plane::loiter_angle_update: 5 m), and the laps after
#: which a loiter that cannot change its altitude by that much gives up (3)
LOITER_ALT_TOLERANCE_M = 5.0
LOITER_STUCK_LAPS = 3.0
#: ArduCopter's (and the rover's) altitude tolerance for a loiter to altitude
HOVER_ALT_TOLERANCE_M = 1.0
#: the heading line-up at a loiter's exit: 10 degrees, 10 more per full lap (ModeLoiter::
#: isHeadingLinedUp)
EXIT_HEADING_TOLERANCE_RAD = math.radians(10.0)


class LoiterAt(Procedure):
    """Circle (plane) or hold (copter, rover) at a point: for ever, for `turns`, for `time_s`
    after arriving within the radius (+ acceptance), or (`to_altitude`) until at the centre's
    altitude.

    A plane then leaves only when heading for `exit_toward_ned_m` (the next waypoint), within
    10 degrees plus 10 per lap flown, or at once if that waypoint lies inside the circle
    (ArduPlane verify_loiter_heading / ModeLoiter::isHeadingLinedUp). Loiter to altitude, as
    ArduPlane's verify_loiter_to_alt: on the circle, the altitude within 5 m (or unchanged by
    5 m over 3 laps: it cannot get there), then the heading.
    """

    def __init__(self, center_ned_m: Vector3, radius_m: float, clockwise: bool,
                 defaults: NavDefaults, turns: float | None = None,
                 time_s: float | None = None, origin_ned_m: Vector3 | None = None,
                 to_altitude: bool = False, exit_toward_ned_m: Vector3 | None = None) -> None:
        self.center_ned_m = center_ned_m
        self._center = center_ned_m
        self._radius = radius_m if radius_m > 0 else defaults.loiter_radius_m
        self._kind = defaults.kind
        self._turns = turns
        self._time_s = time_s
        self._to_altitude = to_altitude
        self._exit_toward = exit_toward_ned_m
        self._approach = GoTo(center_ned_m, origin_ned_m, defaults.cruise_speed_m_s, defaults,
                              acceptance_radius_m=(self._radius + defaults.acceptance_radius_m
                                                   if self._kind is VehicleKind.PLANE else None))
        self._target: NavTarget = (Loiter(center_ned_m, self._radius, clockwise)
                                   if self._kind is VehicleKind.PLANE
                                   else Hold(center_ned_m, None))
        self._arrived_at: float | None = None
        self._last_bearing: float | None = None
        self._swept_rad = 0.0
        self._primary_met = False
        self._lap_check_rad = 2 * math.pi * LOITER_STUCK_LAPS
        self._lap_start_down: float | None = None

    @property
    def swept_rad(self) -> float:
        """The angle flown round the centre since arriving (plane)."""
        return self._swept_rad

    def update(self, s: VehicleState) -> NavTarget:
        if self._arrived_at is None:
            target = self._approach.update(s)
            if not self._approach.done:
                return target
            self._arrived_at = s.time_s
            self._lap_start_down = s.position_ned_m[2]
        plane = self._kind is VehicleKind.PLANE
        if plane:
            p, c = s.position_ned_m, self._center
            bearing = math.atan2(p[1] - c[1], p[0] - c[0])
            if self._last_bearing is not None:
                self._swept_rad += abs(wrap_pi(bearing - self._last_bearing))
            self._last_bearing = bearing
        if not self._primary_met:
            self._primary_met = self._primary(s)
        if self._primary_met and (not plane or self._heading_lined_up(s)):
            self.done = True
        return self._target

    def _primary(self, s: VehicleState) -> bool:
        assert self._arrived_at is not None
        plane = self._kind is VehicleKind.PLANE
        if self._to_altitude:
            error = abs(s.position_ned_m[2] - self._center[2])
            if error < (LOITER_ALT_TOLERANCE_M if plane else HOVER_ALT_TOLERANCE_M):
                return True
            if plane and self._swept_rad >= self._lap_check_rad:
                assert self._lap_start_down is not None
                stuck = abs(s.position_ned_m[2] - self._lap_start_down) < LOITER_ALT_TOLERANCE_M
                self._lap_start_down = s.position_ned_m[2]
                self._lap_check_rad += 2 * math.pi * LOITER_STUCK_LAPS
                return stuck
            return False
        if self._turns is not None:
            if plane:
                if self._swept_rad >= 2 * math.pi * self._turns:
                    return True
            # ArduCopter flies the circle; holding for the time of the turns is enough
            elif s.time_s - self._arrived_at >= 10.0 * self._turns:
                return True
        return self._time_s is not None and s.time_s - self._arrived_at >= self._time_s

    def _heading_lined_up(self, s: VehicleState) -> bool:
        toward = self._exit_toward
        if toward is None or horizontal_distance(self._center, toward) < 1.05 * self._radius:
            return True
        vn, ve = s.velocity_ned_m_s[0], s.velocity_ned_m_s[1]
        course = math.atan2(ve, vn)
        error = abs(wrap_pi(bearing_rad(s.position_ned_m, toward) - course))
        laps = math.floor(self._swept_rad / (2 * math.pi))
        return error <= EXIT_HEADING_TOLERANCE_RAD * (1 + laps)


class ReturnToLaunch(Procedure):
    """Climb (if lower) to the return altitude, fly home, then: copter lands, plane loiters,
    rover stops. ArduCopter RTL (RTL_ALT, then LAND); PX4 RTL (RTL_RETURN_ALT, land);
    ArduPlane RTL (ALT_HOLD_RTL, loiter at home)."""

    def __init__(self, home_ned_m: Vector3, return_down_m: float, home_ground_down_m: float,
                 defaults: NavDefaults, speed_m_s: float, land: bool) -> None:
        self._home = home_ned_m
        self._defaults = defaults
        self._return_down = return_down_m
        self._ground = home_ground_down_m
        self._speed = speed_m_s
        self._land = land and defaults.kind is VehicleKind.COPTER
        self._phase = "start"
        self._current: Procedure | None = None
        self.arrived = False

    def update(self, s: VehicleState) -> NavTarget:
        kind = self._defaults.kind
        p = s.position_ned_m
        if self._phase == "start":
            if kind is VehicleKind.COPTER and p[2] > self._return_down + 0.5:
                self._phase = "climb"
                self._current = GoTo((p[0], p[1], self._return_down), None, self._speed,
                                     self._defaults, acceptance_radius_m=1.0)
            else:
                self._start_return(s)
        if self._phase == "climb":
            assert self._current is not None
            target = self._current.update(s)
            if not self._current.done:
                return target
            self._start_return(s)
        if self._phase == "return":
            assert self._current is not None
            target = self._current.update(s)
            if not self._current.done:
                return target
            self.arrived = True
            if self._land:
                self._phase = "land"
                self._current = LandAt((self._home[0], self._home[1], self._ground),
                                       self._ground)
            else:
                self._phase = "hold"
                down = self._return_down if kind is not VehicleKind.ROVER4WS else self._home[2]
                self._current = HoldHere((self._home[0], self._home[1], down), None, kind,
                                         self._defaults.loiter_radius_m)
                self.done = True
        assert self._current is not None
        target = self._current.update(s)
        if self._phase == "land" and self._current.done:
            self.done = True
        return target

    def _start_return(self, s: VehicleState) -> None:
        kind = self._defaults.kind
        p = s.position_ned_m
        down = p[2] if kind is VehicleKind.ROVER4WS else min(p[2], self._return_down)
        if kind is VehicleKind.ROVER4WS:
            down = self._home[2]
        self._phase = "return"
        self._current = GoTo((self._home[0], self._home[1], down), (p[0], p[1], down),
                             self._speed, self._defaults)

    @property
    def landing(self) -> bool:
        return self._phase == "land"
