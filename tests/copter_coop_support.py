"""Helpers for the quadrotor's field-work flights (a work order, a headland gate): the SITL
started against a companion process in lockstep, and the lanes read off the SITL's own
recorded track."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from companion.coop.work import WorkOrder, write_work_order
from companion.planning.cooccupancy import Track, track_from_tlog
from companion.planning.mapdata import load_map
from conftest import listening_port
from mission_io.geo import GeoPoint

ROOT = Path(__file__).resolve().parent.parent
LaneRun = tuple[tuple[int, int], str]  # (parcel, lane), entered from side


@dataclass(frozen=True, eq=False)
class CoopFlight:
    status: int
    stdout: str
    stderr: str
    out: Path
    sitl_tlog: Path

    @property
    def metrics(self) -> dict[str, Any]:
        return dict(json.loads((self.out / "metrics.json").read_text()))


def work_file(folder: Path, lanes: Sequence[LaneRun]) -> Path:
    order = WorkOrder("copter", tuple(k for k, _ in lanes), tuple(s for _, s in lanes))
    path = folder / "copter.work.json"
    write_work_order(order, path)
    return path


def fly_against_sitl(companion: list[str], folder: Path, out: Path, home: GeoPoint,
                     seed: int, autopilot: str = "px4", wind_m_s: float = 0.0) -> CoopFlight:
    """`companion` (a command line that prints its `listening on` line) and the SITL sending
    to it in lockstep over the map's DEM at `home` (a mean wind from 200° with turbulence
    when `wind_m_s` > 0), with `--record`; both to their end."""
    tlog = out.with_suffix(".sitl.tlog")
    proc = subprocess.Popen(companion, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    sitl = None
    try:
        port = listening_port(proc, timeout_s=120.0)
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sitl", "--vehicle", "copter", "--autopilot", autopilot,
             "--connect", f"udpout:127.0.0.1:{port}", "--lockstep", "--seed", str(seed),
             "--terrain", str(folder / "dem.tif"), "--home",
             f"{home.lat_deg!r},{home.lon_deg!r}", "--record", str(tlog),
             *(["--wind", f"{wind_m_s:g},200", "--turbulence", "0.3"] if wind_m_s > 0
               else [])],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        stdout, stderr = proc.communicate(timeout=900)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if sitl is not None:
            sitl.terminate()
            sitl.wait(timeout=30)
    return CoopFlight(proc.returncode, stdout.decode(), stderr.decode(), out, tlog)


def sitl_ground_track(flight: CoopFlight, folder: Path) -> Track:
    """The SITL's GLOBAL_POSITION_INT track in the map's planning frame (its simulated
    time)."""
    return track_from_tlog(flight.sitl_tlog, load_map(folder), name="copter")


def lanes_flown(track: Track, folder: Path, near_m: float = 0.5, min_s: float = 3.0
                ) -> list[LaneRun]:
    """The lanes of the map the track flew along, in order, each with the side it came in
    from: a run of samples within `near_m` of one lane's centre line (the map's
    corridors.geojson), between its ends, for at least `min_s` and half its length."""
    m = load_map(folder)
    lines = [shapely.LineString(lane.centre) for lane in m.lanes]
    keys = [(lane.parcel, lane.lane) for lane in m.lanes]
    pts = shapely.points(track.x_m, track.y_m)
    dist = np.array([shapely.distance(line, pts) for line in lines])  # lanes × samples
    nearest = np.argmin(dist, axis=0)
    close = dist[nearest, np.arange(pts.size)] <= near_m
    runs: list[LaneRun] = []
    i = 0
    while i < pts.size:
        if not close[i]:
            i += 1
            continue
        j = i
        while j + 1 < pts.size and close[j + 1] and nearest[j + 1] == nearest[i]:
            j += 1
        lane = int(nearest[i])
        line = lines[lane]
        along = shapely.line_locate_point(line, pts[i:j + 1])
        if track.t_s[j] - track.t_s[i] >= min_s and \
                float(np.ptp(along)) >= 0.5 * line.length:
            side = "start" if along[-1] > along[0] else "end"
            if not runs or runs[-1] != (keys[lane], side):
                runs.append((keys[lane], side))
        i = j + 1
    return runs
