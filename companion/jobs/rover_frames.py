"""The map's projected CRS and the autopilot's local NED frame, converted through latitude and
longitude.

The map (`companion map build`, `companion plan`) is in a projected CRS (UTM: x east, y north
of the grid, headings counter-clockwise from grid east). The autopilot reports its position in
its local NED frame: `mission_io.geo.LocalFrame`, PX4's azimuthal equidistant projection of a
sphere about the local origin (the SITL's and PX4's origin is home at boot; ArduPilot's EKF
origin, GPS_GLOBAL_ORIGIN). The two differ by more than an offset: UTM's scale factor
(0.9997 at Parcel F), the sphere's radius against the ellipsoid's (the local frame's east
metres are ~0.28 % short there, docs in `mission_io.geo`) and the meridian convergence (grid
north is ~0.8 deg from true north at Parcel F). So points are converted through WGS-84
latitude and longitude (pyproj, one vectorised call each way, the map CRS to the frame's own
PROJ CRS, `LocalFrame.crs`), and headings by converting a point 1 m ahead along them.

The controller runs in the local frame (x = east, y = north, theta counter-clockwise from east:
`companion.control.rover`), on a reference converted once; the track is converted back to the
map's CRS to be measured against the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS

from companion.mapping.geo import transformer
from mission_io.geo import LocalFrame

FloatArray = NDArray[np.float64]
#: headings are converted by the direction to a point this far ahead (metres)
_HEADING_STEP_M = 1.0


def local_origin(home_lat_deg: float, home_lon_deg: float, home_north_m: float,
                 home_east_m: float, home_alt_m: float = 0.0) -> LocalFrame:
    """The local frame whose origin puts home at its reported local position (HOME_POSITION's
    lat/lon and x/y): origin = home moved back by (x, y) in home's own frame, exact at the
    origin and within (d / R)^2 d elsewhere (sub-millimetre for d < 1 km)."""
    if home_north_m == 0.0 and home_east_m == 0.0:
        return LocalFrame(home_lat_deg, home_lon_deg, home_alt_m)
    lat, lon = LocalFrame(home_lat_deg, home_lon_deg).to_geodetic(-home_north_m, -home_east_m)
    return LocalFrame(lat, lon, home_alt_m)


@dataclass(frozen=True, eq=False)
class MapFrames:
    """Conversions between `crs` (the map's) and the local NED frame `frame`."""

    crs: CRS
    frame: LocalFrame
    _to_local: Any = field(init=False, repr=False)
    _to_map: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_to_local", transformer(self.crs, self.frame.crs))
        object.__setattr__(self, "_to_map", transformer(self.frame.crs, self.crs))

    def local_from_map(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(east, north) metres in the local frame of map CRS points."""
        e, n = self._to_local.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(e, float), np.asarray(n, float)

    def map_from_local(self, east: FloatArray, north: FloatArray
                       ) -> tuple[FloatArray, FloatArray]:
        """Map CRS points of (east, north) local metres."""
        x, y = self._to_map.transform(np.asarray(east, float), np.asarray(north, float))
        return np.asarray(x, float), np.asarray(y, float)

    def local_heading(self, x: FloatArray, y: FloatArray, theta_map_rad: FloatArray
                      ) -> FloatArray:
        """Headings (counter-clockwise from local east) of map headings (counter-clockwise
        from grid east) at map points."""
        x, y, th = (np.asarray(v, float) for v in (x, y, theta_map_rad))
        e0, n0 = self.local_from_map(x, y)
        e1, n1 = self.local_from_map(x + _HEADING_STEP_M * np.cos(th),
                                     y + _HEADING_STEP_M * np.sin(th))
        return _near(np.arctan2(n1 - n0, e1 - e0), th)

    def map_heading(self, east: FloatArray, north: FloatArray, theta_local_rad: FloatArray
                    ) -> FloatArray:
        """The inverse of `local_heading`, at local points."""
        e, n, th = (np.asarray(v, float) for v in (east, north, theta_local_rad))
        x0, y0 = self.map_from_local(e, n)
        x1, y1 = self.map_from_local(e + _HEADING_STEP_M * np.cos(th),
                                     n + _HEADING_STEP_M * np.sin(th))
        return _near(np.arctan2(y1 - y0, x1 - x0), th)


def _near(angle: FloatArray, reference: FloatArray) -> FloatArray:
    """`angle` moved by whole turns to within pi of `reference` (keeps an unwrapped column
    unwrapped)."""
    return np.asarray(reference + (angle - reference + math.pi) % (2.0 * math.pi) - math.pi,
                      float)


def yaw_from_theta(theta_rad: float) -> float:
    """NED yaw (clockwise from north) of a local heading (counter-clockwise from east)."""
    return (math.pi / 2.0 - theta_rad + math.pi) % (2.0 * math.pi) - math.pi


__all__ = ["MapFrames", "local_origin", "yaw_from_theta"]
