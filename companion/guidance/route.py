"""The guidance route of a mission: its NAV_WAYPOINTs in the local frame, heights above sea level.

The companion flies the survey part of a mission (take-off done, up to DO_LAND_START) and hands
the landing back to the autopilot, so the route is the NAV_WAYPOINTs between the take-off and
the first DO_LAND_START. Each keeps its mission seq, so that the autopilot can be told where to
go on when the companion hands back. Heights become metres above mean sea level whatever the
item's frame: the ramp of Eq. 6-7 interpolates between them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.guidance.errors import GuidanceError
from companion.guidance.waypoints import Waypoint
from mission_io.geo import GeoPoint, ned_from_geodetic
from mission_io.mission import CMD_NAV_WAYPOINT, Mission

_AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
_RELATIVE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                              mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_TERRAIN_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                             mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})

TerrainAmsl = Callable[[float, float], float]  # (lat_deg, lon_deg) -> ground height AMSL, m


@dataclass(frozen=True, slots=True)
class RoutePoint:
    seq: int  # the item's seq in the mission it came from
    waypoint: Waypoint


def route_from_mission(mission: Mission, origin: GeoPoint, *, home_amsl_m: float,
                       terrain_amsl_m: TerrainAmsl | None = None) -> tuple[RoutePoint, ...]:
    """The NAV_WAYPOINTs of `mission` before its first DO_LAND_START, north/east of `origin`.

    `home_amsl_m` is what relative altitudes are relative to (the autopilot's home);
    `terrain_amsl_m` gives the ground for terrain-relative items (GuidanceError without it).
    """
    points: list[RoutePoint] = []
    for item in mission.body:
        if item.command == mavlink.MAV_CMD_DO_LAND_START:
            break
        if item.command != CMD_NAV_WAYPOINT:
            continue
        if not item.is_global or (item.x == 0.0 and item.y == 0.0):
            raise GuidanceError(f"item {item.seq}: a waypoint without a global position "
                                "cannot be guided to")
        if item.frame in _AMSL_FRAMES:
            height = item.z
        elif item.frame in _RELATIVE_FRAMES:
            height = home_amsl_m + item.z
        elif item.frame in _TERRAIN_FRAMES:
            if terrain_amsl_m is None:
                raise GuidanceError(f"item {item.seq}: terrain-relative altitude, but no "
                                    "terrain was given")
            height = terrain_amsl_m(item.x, item.y) + item.z
        else:  # pragma: no cover - is_global admits only the frames above
            raise GuidanceError(f"item {item.seq}: frame {item.frame} not supported")
        if not math.isfinite(height):
            raise GuidanceError(f"item {item.seq}: altitude {height} is not a number")
        ned = ned_from_geodetic(GeoPoint(item.x, item.y, origin.alt_m), origin)
        points.append(RoutePoint(item.seq, Waypoint(ned.north_m, ned.east_m, height)))
    if not points:
        raise GuidanceError("the mission has no NAV_WAYPOINT before DO_LAND_START to guide along")
    return tuple(points)


@dataclass(frozen=True, slots=True)
class Lane:
    """A survey lane: the stretch of the route over which the camera triggers, from the
    waypoint before a DO_SET_CAM_TRIGG_DIST with a distance > 0 to the waypoint before the
    next DO_SET_CAM_TRIGG_DIST(0) (as `mission-io survey` and Mission Planner's Survey write
    it). `first` and `last` index the route."""

    index: int
    first: int
    last: int
    trigger_distance_m: float


def survey_lanes(mission: Mission, route: tuple[RoutePoint, ...]) -> tuple[Lane, ...]:
    """The camera-on stretches of `mission` along `route` (its `route_from_mission`), in
    order; a stretch that starts before the route's first waypoint or never ends is none."""
    index_of = {point.seq: i for i, point in enumerate(route)}
    lanes: list[Lane] = []
    last: int | None = None  # route index of the last waypoint passed
    start: tuple[int, float] | None = None
    for item in mission.body:
        if item.command == mavlink.MAV_CMD_DO_LAND_START:
            break
        if item.seq in index_of:
            last = index_of[item.seq]
        elif item.command == mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST:
            if item.param1 > 0:
                if last is not None and start is None:
                    start = (last, float(item.param1))
            elif start is not None and last is not None:
                if last > start[0]:
                    lanes.append(Lane(len(lanes), start[0], last, start[1]))
                start = None
    return tuple(lanes)
