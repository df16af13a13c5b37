"""The plane's hand launch, planned against the terrain ahead as an operator plans one.

ArduPlane and PX4 take off along the course the aircraft is thrown on (ArduPlane's
verify_takeoff holds the GPS ground course after the launch; PX4's catapult/hand launch climbs
out in the current direction): choosing that course is the person's job. On a hillside a throw
up the fall line flies into the ground within a second (Parcel F rises 25 % to the north), so
the SITL's launch does what a careful operator does:

* the direction: the one the operator gave (`--home LAT,LON,ALT,HEADING`), else towards where
  the flight goes first (NAV_TAKEOFF's position when it has one, else the next positional
  mission item), else the way the plane stands;
* the check: along that direction, over the distance the climb-out needs to reach the take-off
  altitude (at least `MIN_CHECK_DISTANCE_M`), the ground may rise at most half as fast as the
  plane climbs out (`CLIMB_GRADIENT`): the steepest chord from the launch point to any point
  ahead, rise / distance, is at most `CLIMB_GRADIENT / 2` — the rule `mission-io survey` plans
  its take-off direction with, so its missions pass;
* a direction the operator gave is flown as given or not at all (the launch is refused and the
  reason said: a STATUSTEXT); a direction the SITL chose is turned, 5 degrees at a time either
  way, to the nearest one that passes (and said);
* the throw: at the launch height above the ground, at the plane's cruise airspeed, along the
  climb-out's flight-path angle atan(CLIMB_GRADIENT) — a throw aimed slightly up, as hand
  launches are, in the trim of that climb (the plant's own equations: nothing is placed higher
  or faster than a throw can put it).

CLIMB_GRADIENT is the MH900 model's climb-out measured in the SITL (TECS take-off stage at
TKOFF_THR_MAX 90 %: 0.16-0.19 from 20 m up, less in the first seconds), rounded down.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sitl.errors import TerrainError

#: the climb-out the launch plans with (rise per metre flown; module docstring)
CLIMB_GRADIENT = 0.15
#: the ground ahead may rise at most this fraction of the climb gradient
TERRAIN_ALLOWANCE = 0.5
#: how far ahead the ground is checked at least, and the spacing of its samples
MIN_CHECK_DISTANCE_M = 100.0
SAMPLE_STEP_M = 5.0
#: the hand's height above the ground when the plane leaves it
LAUNCH_HEIGHT_M = 2.0
#: the turn, each way, a planned launch direction may take from the wanted one
HEADING_STEP_DEG = 5.0


@dataclass(frozen=True, slots=True)
class LaunchPlan:
    """Where and how the plane is thrown; `reason` is non-empty when it is not thrown."""

    heading_rad: float
    flight_path_rad: float
    #: the steepest rise of the ground ahead on that heading (rise / distance)
    terrain_rise: float
    #: the heading differs from the wanted one (the SITL turned it to clear the ground)
    turned: bool = False
    reason: str = ""

    @property
    def refused(self) -> bool:
        return bool(self.reason)


def terrain_rise(ground_m: Callable[[float, float], float], north_m: float, east_m: float,
                 heading_rad: float, distance_m: float) -> float:
    """The steepest chord of the ground from (north, east) along `heading_rad` out to
    `distance_m`: max over the samples of (ground there - ground here) / distance. Points the
    terrain cannot answer (off the DEM) are skipped."""
    here = ground_m(north_m, east_m)
    cn, ce = math.cos(heading_rad), math.sin(heading_rad)
    steepest = -math.inf
    steps = max(1, math.ceil(distance_m / SAMPLE_STEP_M))
    for k in range(1, steps + 1):
        d = k * distance_m / steps
        try:
            rise = ground_m(north_m + d * cn, east_m + d * ce) - here
        except TerrainError:
            continue
        steepest = max(steepest, rise / d)
    return steepest if math.isfinite(steepest) else 0.0


def plan_launch(ground_m: Callable[[float, float], float], north_m: float, east_m: float,
                wanted_heading_rad: float, given: bool, climb_height_m: float) -> LaunchPlan:
    """The launch (module docstring): `ground_m(north, east)` the terrain's height (AMSL m,
    TerrainError off it), `given` whether the operator gave the heading, `climb_height_m` the
    height the take-off climbs to."""
    distance = max(MIN_CHECK_DISTANCE_M, climb_height_m / CLIMB_GRADIENT)
    allowed = TERRAIN_ALLOWANCE * CLIMB_GRADIENT
    gamma = math.atan(CLIMB_GRADIENT)
    offsets = [0.0] if given else [0.0] + [
        sign * HEADING_STEP_DEG * k for k in range(1, round(180.0 / HEADING_STEP_DEG) + 1)
        for sign in (1.0, -1.0)]
    first_rise = math.nan
    for offset in offsets:
        heading = _wrap(wanted_heading_rad + math.radians(offset))
        rise = terrain_rise(ground_m, north_m, east_m, heading, distance)
        if math.isnan(first_rise):
            first_rise = rise
        if rise <= allowed + 1e-9:
            return LaunchPlan(heading, gamma, rise, turned=offset != 0.0)
    wanted_deg = math.degrees(wanted_heading_rad) % 360.0
    if given:
        # a STATUSTEXT: 50 characters at most
        reason = f"Takeoff refused: ground rises {100 * first_rise:.0f}% on {wanted_deg:.0f} deg"
    else:
        reason = "Takeoff refused: no launch heading clears ground"
    return LaunchPlan(wanted_heading_rad, gamma, first_rise, reason=reason)


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
