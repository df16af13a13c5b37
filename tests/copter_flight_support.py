"""Helpers for the quadrotor's map-folder flights: a home beside the route's first lane (where
an operator would put the quadrotor down: in the headland, a few metres out of the lane's
mouth) and a plan from it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.guidance.copter_reference import CopterReferenceSettings
from companion.jobs.copter_plan import CopterPlan, plan_copter_flight
from companion.planning.copter import CopterProfile, plan_copter_route
from companion.planning.mapdata import load_map
from mission_io.geo import GeoPoint
from mission_io.terrain import GeoTiffTerrain


def home_beside_first_lane(folder: Path, profile: CopterProfile, out_m: float = 3.0
                           ) -> GeoPoint:
    """`out_m` beyond the mouth the route enters first (on the ground: the DEM's height)."""
    m = load_map(folder)
    route = plan_copter_route(m, profile)
    lane, side = route.passes[0], route.entry_sides[0]
    heading = lane.outward_rad(side)
    xy = lane.mouth(side) + out_m * np.array([math.cos(heading), math.sin(heading)])
    lon, lat = m.to_lonlat(xy[:1], xy[1:])
    dem = GeoTiffTerrain.open(folder / "dem.tif")
    alt = float(dem.heights_xy(*m.to_crs(xy[:1], xy[1:]))[0])
    return GeoPoint(float(lat[0]), float(lon[0]), alt)


def plan_from_first_lane(folder: Path, max_lanes: int, return_agl_m: float) -> CopterPlan:
    profile = CopterProfile(max_lanes=max_lanes)
    return plan_copter_flight(folder, home_beside_first_lane(folder, profile), profile,
                              CopterReferenceSettings(return_height_agl_m=return_agl_m))
