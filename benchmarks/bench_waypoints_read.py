"""Reading a 10,000-item .waypoints file: ours next to pymavlink's mavwp, in the same run."""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Callable

from mission_io.files import write_mission
from mission_io.mission import Mission, MissionItem
from mission_io.waypoints import read_waypoints


def make_file(path: str, n: int) -> None:
    items = [MissionItem(0, 0, 16, x=44.6153, y=7.9253, z=280.0)]
    items += [MissionItem(i, 3, 16, param1=float(i % 4), x=44.615 + (i % 700) * 1e-6,
                          y=7.9244 + (i % 1800) * 1e-6, z=30.0 + i % 13) for i in range(1, n)]
    write_mission(Mission(tuple(items), home_at_seq0=True), path)


def _best_of(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def run(repeats: int = 10, n: int = 10_000) -> dict:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavwp

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "big.waypoints")
        make_file(path, n)
        ours_min, ours_med = _best_of(lambda: read_waypoints(path), repeats)
        theirs_min, theirs_med = _best_of(lambda: mavwp.MAVWPLoader().load(path), repeats)
    return {
        "items": n,
        "ours_s": {"min": ours_min, "median": ours_med},
        "pymavlink_mavwp_s": {"min": theirs_min, "median": theirs_med},
        "ratio_ours_over_mavwp": ours_med / theirs_med,
    }
