"""Headland co-occupancy on recorded tracks: every interval in which the rover and the
quadrotor were in the same headland at the same time (issue 11 §1.3; the demo's metrics).

A track is (time, position) in the map's local frame, read from a vehicle's .tlog with
pymavlink (`track_from_tlog`): GLOBAL_POSITION_INT (lat/lon through the map's CRS) or
LOCAL_POSITION_NED (north/east about the vehicle's GPS_GLOBAL_ORIGIN, or its HOME_POSITION, in
`mission_io.geo.LocalFrame`). Its time is the message's `time_boot_ms`: with the SITLs in one
clock group (`sitl --clock-group`) that is one simulated time for every vehicle, so the two
tracks' times compare directly; on real vehicles, whose boot times differ, pass
`clock="tlog"` to use the tlog's record stamps instead (the receiving computer's clock).

A sample inside a headland (its polygon grown by `margin_m`) holds until the next sample: a
vehicle is in the headland from its first sample inside to its first sample outside. Two such
intervals of the two vehicles on the same headland that overlap by more than zero are one
`CoOccupancy`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from pymavlink import mavutil

from companion.planning.cooperative import Headland, HeadlandKey
from companion.planning.errors import PlanningError
from companion.planning.mapdata import VineyardMap
from mission_io.geo import LocalFrame

FloatArray = NDArray[np.float64]
MESSAGES = ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")


class TrackError(PlanningError):
    """A track that cannot be read or used (no samples, times going back, a bad tlog)."""


@dataclass(frozen=True, eq=False)
class Track:
    """A vehicle's positions in the map's local frame at times `t_s` (increasing)."""

    name: str
    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if n == 0 or len(self.x_m) != n or len(self.y_m) != n:
            raise TrackError(f"{self.name}: a track needs one or more samples, each with a time"
                             f" and a position")
        if np.any(np.diff(self.t_s) < 0) or not np.all(np.isfinite(self.t_s)):
            raise TrackError(f"{self.name}: the times must be finite and never go back")


@dataclass(frozen=True)
class CoOccupancy:
    headland: HeadlandKey
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def to_dict(self) -> dict[str, Any]:
        return {"parcel": self.headland[0], "side": self.headland[1],
                "start_s": round(self.start_s, 3), "end_s": round(self.end_s, 3),
                "duration_s": round(self.duration_s, 3)}


def track_from_tlog(path: str | Path, m: VineyardMap, *, sysid: int | None = None,
                    message: str = "GLOBAL_POSITION_INT", clock: str = "boot",
                    name: str | None = None) -> Track:
    """The track of system `sysid` (None: the system that sent most of `message`) in the
    tlog at `path` (module docstring). TrackError naming the file on bad input."""
    if message not in MESSAGES:
        raise TrackError(f"{path}: message must be one of {', '.join(MESSAGES)}, not {message}")
    if clock not in ("boot", "tlog"):
        raise TrackError(f"{path}: clock must be boot or tlog, not {clock!r}")
    try:
        log = mavutil.mavlink_connection(str(path))
    except OSError as exc:
        raise TrackError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    rows: dict[int, list[tuple[float, float, float]]] = {}
    origins: dict[int, tuple[float, float, float]] = {}
    homes: dict[int, tuple[float, float, float]] = {}
    types = [message, "GPS_GLOBAL_ORIGIN", "HOME_POSITION"]
    while (msg := log.recv_match(type=types)) is not None:
        src = msg.get_srcSystem()
        kind = msg.get_type()
        if kind == "GPS_GLOBAL_ORIGIN":
            origins.setdefault(src, (msg.latitude / 1e7, msg.longitude / 1e7,
                                     msg.altitude / 1e3))
            continue
        if kind == "HOME_POSITION":
            homes.setdefault(src, (msg.latitude / 1e7, msg.longitude / 1e7,
                                   msg.altitude / 1e3))
            continue
        t = msg.time_boot_ms / 1000.0 if clock == "boot" else float(msg._timestamp)
        if kind == "GLOBAL_POSITION_INT":
            rows.setdefault(src, []).append((t, msg.lat / 1e7, msg.lon / 1e7))
        else:
            rows.setdefault(src, []).append((t, msg.x, msg.y))
    if not rows:
        raise TrackError(f"{path}: no {message} in the tlog")
    src = sysid if sysid is not None else max(rows, key=lambda k: len(rows[k]))
    if src not in rows:
        raise TrackError(f"{path}: no {message} from system {src} (there are: "
                         f"{', '.join(map(str, sorted(rows)))})")
    data = np.array(rows[src], float)
    if message == "GLOBAL_POSITION_INT":
        lat, lon = data[:, 1], data[:, 2]
    else:
        origin = origins.get(src) or homes.get(src)
        if origin is None:
            raise TrackError(f"{path}: LOCAL_POSITION_NED of system {src} needs its "
                             "GPS_GLOBAL_ORIGIN or HOME_POSITION in the tlog")
        frame = LocalFrame(*origin)
        pairs = [frame.to_geodetic(float(n), float(e)) for n, e in data[:, 1:3]]
        lat = np.array([p[0] for p in pairs])
        lon = np.array([p[1] for p in pairs])
    x, y = m.from_lonlat(lon, lat)
    return Track(name or f"{Path(path).name} (system {src})", data[:, 0], x, y)


def inside_intervals(track: Track, area: Any, margin_m: float = 0.0
                     ) -> list[tuple[float, float]]:
    """The intervals of `track` in `area` (a shapely geometry) grown by `margin_m`."""
    grown = area.buffer(margin_m) if margin_m > 0 else area
    shapely.prepare(grown)
    inside = shapely.contains_xy(grown, track.x_m, track.y_m)
    out = []
    t = track.t_s
    i = 0
    n = len(t)
    while i < n:
        if not inside[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and inside[j + 1]:
            j += 1
        # held until the next sample (the last sample of the track holds for no time)
        out.append((float(t[i]), float(t[j + 1]) if j + 1 < n else float(t[j])))
        i = j + 1
    return out


def co_occupancy(a: Track, b: Track, headlands: Sequence[Headland], margin_m: float = 0.0
                 ) -> list[CoOccupancy]:
    """Every interval in which `a` and `b` were in one headland together, by start time."""
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise TrackError(f"margin_m must be >= 0, not {margin_m!r}")
    out = []
    for h in headlands:
        ia = inside_intervals(a, h.area, margin_m)
        ib = inside_intervals(b, h.area, margin_m)
        for (a0, a1) in ia:
            for (b0, b1) in ib:
                lo, hi = max(a0, b0), min(a1, b1)
                if hi > lo:
                    out.append(CoOccupancy(h.key, lo, hi))
    return sorted(out, key=lambda c: (c.start_s, c.headland))


def report(a: Track, b: Track, headlands: Sequence[Headland], margin_m: float = 0.0
           ) -> dict[str, Any]:
    """The check as metrics.json holds it: the intervals, their count and total time, and the
    time span the two tracks share (a check over no common time proves nothing)."""
    found = co_occupancy(a, b, headlands, margin_m)
    common = max(0.0, min(a.t_s[-1], b.t_s[-1]) - max(a.t_s[0], b.t_s[0]))
    return {"tracks": [a.name, b.name], "margin_m": margin_m,
            "common_time_s": round(float(common), 3), "count": len(found),
            "total_s": round(sum(c.duration_s for c in found), 3),
            "intervals": [c.to_dict() for c in found], "pass": not found and common > 0}
