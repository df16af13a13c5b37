"""Helpers for the field phase's tests (the rover's headland gate, `companion field`): a small
block to work (4 rows, 3 lanes of 20 m, rows at 37 deg: built once per test process, as
tests/planning_maps.py builds its layouts) and where a vehicle stands in it."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

from companion.mapping import synth
from companion.mapping.occupancy import OccupancySettings
from companion.mapping.pipeline import MapSettings, build_map, write_map
from companion.mapping.synth import grid_layout
from companion.planning.lanes import lane_passes
from companion.planning.mapdata import VineyardMap
from companion.planning.outputs import heading_deg_of
from companion.rover4ws import RoverGeometry

_ROOT = Path(tempfile.mkdtemp(prefix="field-maps-"))
atexit.register(shutil.rmtree, _ROOT, True)
G = RoverGeometry()


@cache
def small_block() -> Path:
    """The map folder of the small block (module docstring)."""
    layout = grid_layout(n_rows=4, length_m=20.0, azimuth_deg=37.0, missing_fraction=0.0)
    s = synth.generate(layout, synth.SynthSettings(density_per_m2=120.0),
                       np.random.default_rng(5))
    out = _ROOT / "small_block"
    write_map(build_map(s.cloud, MapSettings(pictures=False,
                                             occupancy=OccupancySettings(resolution_m=0.1))),
              out)
    return out


def mouth(vmap: VineyardMap, lane: int, side: str) -> tuple[float, float]:
    """(lat, lon) of a lane's mouth in a headland (the rover's lane line's end)."""
    p = next(p for p in lane_passes(vmap, G) if p.lane == lane).mouth(side)
    lon, lat = vmap.to_lonlat(np.array([p[0]]), np.array([p[1]]))
    return float(lat[0]), float(lon[0])


def into_lane_deg(vmap: VineyardMap, lane: int, side: str) -> float:
    """The heading (degrees from true north) into a lane from its mouth on `side`."""
    theta = next(p for p in lane_passes(vmap, G) if p.lane == lane).entry_pose(side)[2]
    return float(heading_deg_of(vmap, np.array([theta]))[0])
