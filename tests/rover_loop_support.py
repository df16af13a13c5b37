"""Helpers for the rover's closed-loop tests: `companion run --vehicle rover4ws` against the
`sitl` command (two processes, lockstep, the SITL's own `--record`), and the judge that reads
the SITL's .tlog with pymavlink and measures what the simulated rover did, in the map's CRS.

The judge is independent of the companion's own conversions and metrics: the SITL's ODOMETRY
(NED about home) goes to lat/lon with `mission_io.geo.LocalFrame` at the HOME_POSITION the
SITL sent, then to the map's CRS with one pyproj Transformer (the companion converts the other
way, in one call from the map CRS to the frame's PROJ CRS); the footprint is measured on the
map's grid cells (row cells, outside cells) with `companion.planning.clearance.ClearanceField`;
cross-track errors are distances from the route's lane polylines.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink import mavutil
from pyproj import CRS, Transformer

from companion.cli import main as companion_main
from companion.planning.clearance import ClearanceField
from companion.planning.mapdata import VineyardMap
from companion.rover4ws import RoverGeometry
from mission_io.geo import LocalFrame
from mission_io.rover4ws import Rover4wsCommand
from sitl.process import run_with_peer

ROOT = Path(__file__).resolve().parent.parent
FloatArray = NDArray[np.float64]
SLIP_NAMES = ("SLIP_FL", "SLIP_FR", "SLIP_RL", "SLIP_RR")


def build_map(out: Path, synth_args: list[str], build_args: list[str] | None = None) -> Path:
    """`companion map synth ... --out CLOUD` then `companion map build CLOUD --out DIR`."""
    out.mkdir(parents=True, exist_ok=True)
    cloud = out / "cloud.laz"
    assert companion_main(["map", "synth", "--out", str(cloud), *synth_args]) == 0
    folder = out / "map"
    assert companion_main(["map", "build", str(cloud), "--out", str(folder), "--quiet",
                           "--no-pictures", *(build_args or [])]) == 0
    return folder


@dataclass(frozen=True)
class Run:
    status: int
    stdout: str
    stderr: str
    out: Path
    tlog: Path


def run_rover(map_dir: Path, out: Path, home: tuple[float, float], *,
              heading_deg: float | None = None, autopilot: str = "ardupilot",
              args: tuple[str, ...] = (), timeout_s: float = 600.0) -> Run:
    """`companion run --vehicle rover4ws` listening (port 0, read back), the `sitl` rover
    sending to it in lockstep on the map's DEM at `home` (lat, lon), standing on
    `heading_deg` (from true north; None: the SITL's default, north), recording its .tlog."""
    where = f"{home[0]!r},{home[1]!r}" + ("" if heading_deg is None else f",,{heading_deg!r}")
    tlog = out.parent / f"{out.name}.sitl.tlog"
    run = run_with_peer(
        [sys.executable, "-m", "companion", "run", "--vehicle", "rover4ws", "--connect",
         "udpin:127.0.0.1:0", "--map", str(map_dir), "--out", str(out), "--timeout", "60",
         *args],
        lambda port: [sys.executable, "-m", "sitl", "--vehicle", "rover4ws", "--autopilot",
                      autopilot, "--connect", f"udpout:127.0.0.1:{port}", "--lockstep",
                      "--terrain", str(map_dir / "dem.tif"), "--home", where, "--record",
                      str(tlog)],
        timeout_s=timeout_s, listen_timeout_s=60.0, cwd=ROOT, peer_stderr=subprocess.PIPE,
        peer_stop_s=30.0)
    return Run(run.status, run.stdout.decode(), run.stderr.decode(), out, tlog)


@dataclass(frozen=True, eq=False)
class SitlRecord:
    """What the SITL recorded, from the vehicle's own messages (system 1, component 1):
    ODOMETRY (t, north, east, yaw), ACTUATOR_OUTPUT_STATUS (t, dF, dR right-positive rad,
    four wheel speeds rad/s), SLIP_* NAMED_VALUE_FLOATs (t, fl, fr, rl, rr), HOME_POSITION,
    and the heartbeat's custom modes (t, mode) at the vehicle time of the latest state."""

    odometry: FloatArray
    actuators: FloatArray
    slip: FloatArray
    home: tuple[float, float, float, float]  # lat, lon, x (north), y (east)
    modes: list[tuple[float, int]]
    commands_received: int
    mission_counts: list[int]  # MISSION_COUNT of every mission upload the SITL received


def read_record(tlog: Path) -> SitlRecord:
    log = mavutil.mavlink_connection(str(tlog))
    odo: list[tuple[float, ...]] = []
    act: list[tuple[float, ...]] = []
    slip_by_t: dict[int, dict[str, float]] = {}
    home: tuple[float, float, float, float] | None = None
    modes: list[tuple[float, int]] = []
    commands = 0
    counts: list[int] = []
    t_now = 0.0
    while (msg := log.recv_match(type=["ODOMETRY", "ACTUATOR_OUTPUT_STATUS", "HEARTBEAT",
                                       "NAMED_VALUE_FLOAT", "HOME_POSITION",
                                       "SET_ACTUATOR_CONTROL_TARGET",
                                       "MISSION_COUNT"])) is not None:
        kind = msg.get_type()
        if kind == "SET_ACTUATOR_CONTROL_TARGET":
            commands += 1
            continue
        if kind == "MISSION_COUNT":
            if msg.get_srcSystem() != 1 and msg.mission_type == 0:
                counts.append(int(msg.count))
            continue
        if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
            continue
        if kind == "ODOMETRY":
            t_now = msg.time_usec / 1e6
            w, x, y, z = msg.q
            odo.append((t_now, msg.x, msg.y,
                        math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))
        elif kind == "ACTUATOR_OUTPUT_STATUS":
            c = Rover4wsCommand.from_controls(list(msg.actuator[:6]))
            act.append((msg.time_usec / 1e6, c.delta_front_rad, c.delta_rear_rad,
                        c.omega_fl_rad_s, c.omega_fr_rad_s, c.omega_rl_rad_s, c.omega_rr_rad_s))
        elif kind == "NAMED_VALUE_FLOAT":
            name = msg.name if isinstance(msg.name, str) else msg.name.decode()
            name = name.rstrip("\x00")
            if name in SLIP_NAMES:
                slip_by_t.setdefault(int(msg.time_boot_ms), {})[name] = float(msg.value)
        elif kind == "HOME_POSITION" and home is None:
            home = (msg.latitude / 1e7, msg.longitude / 1e7, float(msg.x), float(msg.y))
        elif kind == "HEARTBEAT":
            modes.append((t_now, int(msg.custom_mode)))
    assert home is not None, f"{tlog}: no HOME_POSITION recorded"
    slip = [(t / 1e3, *(v[n] for n in SLIP_NAMES)) for t, v in sorted(slip_by_t.items())
            if len(v) == len(SLIP_NAMES)]
    return SitlRecord(np.asarray(odo, float).reshape(-1, 4), np.asarray(act, float).reshape(-1, 7),
                      np.asarray(slip, float).reshape(-1, 5), home, modes, commands, counts)


@dataclass(frozen=True, eq=False)
class Track:
    """The SITL's ODOMETRY in the map's CRS: t, x, y, theta (counter-clockwise from grid
    east, as the map's headings)."""

    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    theta_rad: FloatArray


def map_track(record: SitlRecord, crs: CRS) -> Track:
    lat0, lon0, hx, hy = record.home
    assert hx == 0.0 and hy == 0.0, "the SITL's local origin is home"
    frame = LocalFrame(lat0, lon0)
    to_map = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
    odo = record.odometry
    ll = np.array([frame.to_geodetic(float(n), float(e)) for n, e in odo[:, 1:3]])
    x, y = to_map.transform(ll[:, 1], ll[:, 0])
    # heading: a point 1 m ahead along the NED yaw, converted the same way
    ahead = np.array([frame.to_geodetic(float(n) + math.cos(yaw), float(e) + math.sin(yaw))
                      for (_, n, e, yaw) in odo])
    xa, ya = to_map.transform(ahead[:, 1], ahead[:, 0])
    return Track(odo[:, 0], np.asarray(x, float), np.asarray(y, float),
                 np.arctan2(np.asarray(ya) - y, np.asarray(xa) - x))


def footprint_clearance(vmap: VineyardMap, track: Track, value: str,
                        geometry: RoverGeometry | None = None) -> FloatArray:
    """The 1.5 x 1.0 m footprint's clearance at every pose from the grid's `value` cells
    ("row": the canopy, "outside": beyond the parcel boundary)."""
    g = geometry if geometry is not None else RoverGeometry()
    field = ClearanceField(np.asarray(vmap.grid == vmap.values[value]), vmap.resolution_m)
    return field.footprint_clearance(track.x_m - vmap.origin_xy[0],
                                     track.y_m - vmap.origin_xy[1], track.theta_rad, g)


def _project(px: FloatArray, py: FloatArray, lx: FloatArray, ly: FloatArray
             ) -> tuple[FloatArray, FloatArray]:
    """Distance of each point from the polyline and the arc length of its closest point."""
    ax, ay = lx[:-1], ly[:-1]
    dx, dy = np.diff(lx), np.diff(ly)
    ln = np.hypot(dx, dy)
    s0 = np.concatenate([[0.0], np.cumsum(ln)])[:-1]
    dist = np.empty(len(px))
    arc = np.empty(len(px))
    for i in range(0, len(px), 256):
        qx, qy = px[i:i + 256, None], py[i:i + 256, None]
        f = np.clip(((qx - ax) * dx + (qy - ay) * dy) / np.maximum(ln * ln, 1e-18), 0.0, 1.0)
        d2 = (qx - ax - f * dx) ** 2 + (qy - ay - f * dy) ** 2
        k = np.argmin(d2, axis=1)
        rows = np.arange(len(k))
        dist[i:i + 256] = np.sqrt(d2[rows, k])
        arc[i:i + 256] = s0[k] + f[rows, k] * ln[k]
    return dist, arc


@dataclass(frozen=True)
class LaneTrack:
    lane: int
    samples: int
    rms_m: float
    max_m: float
    reached_end: bool
    t0_s: float
    t1_s: float


def lane_errors(route: dict[str, Any], track: Track, lanes: int | None = None,
                end_m: float = 0.1, near_m: float = 0.5) -> list[LaneTrack]:
    """Cross-track error on each of the route's (first `lanes`) lanes. The track is cut at
    the end of every segment of the route, in order (transits, lanes, turns): a segment ends
    at the first moment, after the previous one ended and at least half the segment's length
    of travel later, that the track's closest point on it is within `end_m` of its end and
    within `near_m` of it. A lane's error: the distance of every track point between its
    start and its end from the lane's reference polyline (but for the few whose closest point
    is the lane's first: not there yet)."""
    ref = route["reference"]
    x, y = np.asarray(ref["x_m"]), np.asarray(ref["y_m"])
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(track.x_m),
                                                          np.diff(track.y_m)))])
    out: list[LaneTrack] = []
    after = 0
    for seg in route["segments"]:
        if lanes is not None and len(out) >= lanes:
            break
        lx, ly = x[seg["i0"]:seg["i1"] + 1], y[seg["i0"]:seg["i1"] + 1]
        length = float(np.hypot(np.diff(lx), np.diff(ly)).sum())
        dist, arc = _project(track.x_m[after:], track.y_m[after:], lx, ly)
        done = np.flatnonzero((arc >= length - end_m) & (dist < near_m)
                              & (travelled[after:] - travelled[after] >= 0.5 * length))
        reached = bool(done.size)
        i1 = int(done[0]) if reached else len(arc) - 1
        if seg["kind"] == "lane":
            d = dist[:i1 + 1][arc[:i1 + 1] > 0.0]  # not yet at its start: the segment before
            out.append(LaneTrack(int(seg["lane"]), int(d.size), float(np.sqrt(np.mean(d ** 2))),
                                 float(d.max()), reached, float(track.t_s[after]),
                                 float(track.t_s[after + i1])))
        if not reached:
            break
        after += i1
    return out


def steering_settled(actuators: FloatArray, t: FloatArray, window_s: float = 0.5,
                     tol_rad: float = math.radians(0.5)) -> NDArray[np.bool_]:
    """At each time of `t`: both axles (the SITL's measured ACTUATOR_OUTPUT_STATUS) moved less
    than `tol_rad` over the `window_s` before it."""
    ta = actuators[:, 0]
    out = np.zeros(len(t), bool)
    for i, ti in enumerate(t):
        sel = (ta >= ti - window_s) & (ta <= ti)
        if sel.sum() < 3 or ta[0] > ti - window_s:
            continue
        d = actuators[sel, 1:3]
        out[i] = bool((np.ptp(d, axis=0) <= tol_rad).all())
    return out
