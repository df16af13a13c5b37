"""Helpers for the closed-loop tests of the SITL plane's own AUTO: fly a mission file
in-process (sans-I/O stepping, deterministic), keep the recorded track and every message the
vehicle sent, and measure lanes, photos and the landing on that track."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from survey_support import camera_segments
from test_autopilot_support import Message, arm, command, make, set_mode, upload

from mission_io.mission import Mission, MissionItem
from mission_io.waypoints import read_waypoints
from sitl.autopilot import Autopilot, Flavour, VehicleKind
from sitl.environment import Terrain, WindParams

FloatArray = NDArray[np.float64]


@dataclass
class Flight:
    """A flown mission: the autopilot at the end, its track sampled at every plant step, and
    what it sent."""

    ap: Autopilot
    mission: Mission
    #: columns: time s, north m, east m, down m, height above the ground m, armed, on ground,
    #: throttle 0..1
    track: FloatArray
    messages: list[Message]

    def of_type(self, name: str) -> list[Message]:
        return [m for m in self.messages if m.get_type() == name]

    def texts(self) -> list[str]:
        out = []
        for m in self.of_type("STATUSTEXT"):
            text = m.text
            out.append(text.decode() if isinstance(text, bytes) else str(text))
        return out

    def reached(self) -> list[int]:
        return [int(m.seq) for m in self.of_type("MISSION_ITEM_REACHED")]

    def ned(self, item: MissionItem) -> tuple[float, float]:
        return self.ap.terrain.frame.from_geodetic(item.x, item.y)

    @property
    def airborne(self) -> FloatArray:
        """The rows from the launch to the first touchdown."""
        ground = self.track[:, 6] > 0.5
        up = np.flatnonzero(~ground)
        if len(up) == 0:
            return self.track[:0]
        first = up[0]
        down = np.flatnonzero(ground[first:])
        last = first + down[0] if len(down) else len(self.track)
        return self.track[first:last]


def fly(mission: Mission | Path, *, terrain: Terrain | None = None,
        flavour: Flavour = Flavour.ARDUPILOT, home: tuple[float, float] | None = None,
        wind: WindParams | None = None, seed: int = 0, limit_s: float = 900.0,
        **settings: Any) -> Flight:
    """Upload `mission` (home from its item 0 unless `home`), arm, AUTO, and fly until the
    mission is done and the plane disarmed, it crashed, or `limit_s` of simulated time."""
    if isinstance(mission, Path):
        mission = read_waypoints(mission)
    items = [replace(it, current=int(i == 0)) for i, it in enumerate(mission.items)]
    lat, lon = home if home is not None else (items[0].x, items[0].y)
    if terrain is None:
        settings.setdefault("home_alt_m", items[0].z)
    ap = make(VehicleKind.PLANE, flavour, home_lat_deg=lat, home_lon_deg=lon,
              terrain=terrain, wind=wind, seed=seed, **settings)
    if flavour is Flavour.PX4:
        items = [replace(it, seq=i, current=int(i == 0)) for i, it in enumerate(items[1:])]
    messages: list[Message] = []
    messages += upload(ap, items)
    messages += arm(ap)
    if flavour is Flavour.PX4:
        messages += set_mode(ap, "AUTO.MISSION")
    else:
        messages += set_mode(ap, "AUTO")
        messages += command(ap, mavlink.MAV_CMD_MISSION_START)
    rows = []
    steps = math.ceil(limit_s / ap.clock.dt_s)
    for _ in range(steps):
        messages.extend(ap.step())
        s = ap.state()
        n, e, d = s.position_ned_m
        rows.append((s.time_s, n, e, d, s.height_agl_m, float(ap.armed), float(s.on_ground),
                     s.throttle))
        runner = ap.runner
        if ap.crashed or (runner is not None and runner.finished and not ap.armed):
            break
    return Flight(ap, mission, np.array(rows), messages)


@dataclass(frozen=True)
class LaneFlown:
    """One camera-on stretch of a lane as flown: its length, how much of it the track covers
    (within `corridor_m` of the line), the cross-track errors there, and the largest one past
    the first `settle_m` of the lane (the plane still converging from its turn before)."""

    length_m: float
    covered_m: float
    max_cross_track_m: float
    rms_cross_track_m: float
    settled_max_cross_track_m: float


def lanes_flown(flight: Flight, corridor_m: float = 5.0, settle_m: float = 40.0
                ) -> list[LaneFlown]:
    """Each camera segment of the mission (survey_support.camera_segments) against the track:
    the stretch of the segment along which the track, flying along it (course within 45
    degrees of the lane's), stays within `corridor_m` of it."""
    out = []
    track = flight.airborne
    velocity = np.gradient(track[:, 1:3], axis=0)
    for segment in camera_segments(flight.mission):
        a = np.array(flight.ned(segment.start))
        b = np.array(flight.ned(segment.end))
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        rel = track[:, 1:3] - a
        along = rel @ u
        across = rel @ np.array([-u[1], u[0]])
        # flying the lane: in its corridor and along it (not crossing it on a transit)
        heading = (velocity @ u) / np.maximum(np.linalg.norm(velocity, axis=1), 1e-9)
        on = (along >= 0.0) & (along <= length) & (np.abs(across) <= corridor_m) & (
            heading > math.cos(math.radians(45.0)))
        if not np.any(on):
            out.append(LaneFlown(length, 0.0, math.inf, math.inf, math.inf))
            continue
        bins = np.zeros(math.ceil(length) + 1, dtype=bool)
        bins[np.floor(along[on]).astype(int)] = True
        settled = on & (along >= settle_m)
        out.append(LaneFlown(length, float(bins[:-1].sum()),
                             float(np.max(np.abs(across[on]))),
                             float(np.sqrt(np.mean(across[on] ** 2))),
                             float(np.max(np.abs(across[settled]), initial=0.0))))
    return out


def photo_positions(flight: Flight) -> FloatArray:
    """The CAMERA_FEEDBACK photos' positions in the vehicle's NED frame (north, east)."""
    frame = flight.ap.terrain.frame
    pts = [frame.from_geodetic(m.lat / 1e7, m.lng / 1e7)
           for m in flight.of_type("CAMERA_FEEDBACK")]
    return np.array(pts).reshape(-1, 2)
