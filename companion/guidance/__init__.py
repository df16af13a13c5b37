"""Guidance: waypoint guidance with the cross-track-error rule and the terrain-following ramp
(Capello et al. 2013; Mammarella et al. 2022, Eq. 1-7); the quadrotor's timed reference over
the terrain and its return leg's clearance over the rows (§4.2.1)."""

from companion.guidance.clearance import CanopyRow, Ground, LegClearance, leg_clearance
from companion.guidance.copter_reference import (
    CopterPhase,
    CopterReference,
    CopterReferenceSettings,
    build_copter_reference,
    terrain_ground,
)
from companion.guidance.errors import GuidanceError
from companion.guidance.waypoints import (
    GuidanceReference,
    GuidanceSettings,
    Phase,
    Waypoint,
    WaypointGuidance,
    cross_track_m,
    ramp_height_m,
)

__all__ = [
    "CanopyRow",
    "CopterPhase",
    "CopterReference",
    "CopterReferenceSettings",
    "Ground",
    "GuidanceError",
    "GuidanceReference",
    "GuidanceSettings",
    "LegClearance",
    "Phase",
    "Waypoint",
    "WaypointGuidance",
    "build_copter_reference",
    "cross_track_m",
    "leg_clearance",
    "ramp_height_m",
    "terrain_ground",
]
