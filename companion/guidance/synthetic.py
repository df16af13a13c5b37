"""A synthetic vineyard for the quadrotor's closed loops and benchmarks: straight rows on a
sloped hillside and the in-row route between them, before any map is built.

The terrain is Parcel F's shape (`mission_io.terrain`: a plane rising 0.25 m/m to the north
and 0.07 m/m to the east, with a −0.5e-4 m⁻¹ dome), here about a local origin; the rows run
north, `row_spacing_m` apart, from north 0 to `row_length_m`; the route flies each lane
between two rows, alternately north and south, turning in the headland `headland_m` beyond
the rows' ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.guidance.clearance import CanopyRow, Ground
from companion.guidance.errors import GuidanceError


@dataclass(frozen=True, eq=False)
class SyntheticVineyard:
    route_ne_m: np.ndarray  # home first, then the lanes' ends
    rows: tuple[CanopyRow, ...]
    row_east_m: np.ndarray  # each row's axis (east)
    row_length_m: float
    canopy_top_agl_m: float
    ground: Ground


def synthetic_vineyard(lanes: int = 3, row_length_m: float = 30.0,
                       row_spacing_m: float = 2.5, headland_m: float = 4.0,
                       slope_north: float = 0.25, slope_east: float = 0.07,
                       dome_per_m: float = 0.5e-4, canopy_top_agl_m: float = 1.8,
                       canopy_half_width_m: float = 0.35) -> SyntheticVineyard:
    """`lanes` lanes between `lanes + 1` rows; home is the first lane's southern headland."""
    if lanes < 1 or row_length_m <= 0 or row_spacing_m <= 0 or headland_m <= 0:
        raise GuidanceError("synthetic_vineyard: lanes >= 1 and positive lengths")
    rows_e = row_spacing_m * np.arange(lanes + 1)
    centre_n, centre_e = row_length_m / 2, float(rows_e[-1]) / 2

    def ground(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        n, e = np.asarray(north_m, dtype=float), np.asarray(east_m, dtype=float)
        return (270.0 + slope_north * n + slope_east * e
                - dome_per_m * ((n - centre_n) ** 2 + (e - centre_e) ** 2))

    route = []
    for lane in range(lanes):
        east = float(rows_e[lane] + row_spacing_m / 2)
        south, north = -headland_m, row_length_m + headland_m
        route += [(south, east), (north, east)] if lane % 2 == 0 else [(north, east),
                                                                      (south, east)]
    rows = tuple(CanopyRow(np.array([[0.0, e], [row_length_m, e]]), canopy_top_agl_m,
                           canopy_half_width_m) for e in rows_e)
    return SyntheticVineyard(np.array(route), rows, rows_e, row_length_m, canopy_top_agl_m,
                             ground)
