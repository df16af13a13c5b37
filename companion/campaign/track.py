"""A scenario's metrics from the SITL's own recording (.tlog): what was flown, not what the
controller believes about itself.

The recording holds both directions: the SITL's messages (ODOMETRY at the lockstep rate,
VFR_HUD, HEARTBEAT, MISSION_ITEM_REACHED, STATUSTEXT, CAMERA_TRIGGER, HOME_POSITION) and the
companion's (the MISSION_ITEM_INTs it uploaded). The mission judged is the one uploaded, so
the ArduPilot (home at seq 0) and PX4 (no home) numberings need no translation.

Judged legs: with camera triggering (DO_SET_CAM_TRIGG_DIST on ... off, a survey's lanes) the
legs between the waypoints of each camera-on stretch; otherwise every leg between two
consecutive NAV_WAYPOINTs. A leg is flown from the MISSION_ITEM_REACHED of its first waypoint
to that of its last — or, for a leg the autopilot did not fly (an offboard job, which holds the
vehicle in MANUAL or OFFBOARD there, so no item is reached), from the first to the last state
on it (within ACQUIRE_M of its line, flying along it) — and judged on the states in that window
whose station along it is within its length — as the closed-loop tests judge lanes
(tests/test_plane_survey.py: corridor 5 m, course within 45 degrees, 1 m bins). References:
the leg's line (cross-track), its bearing (course over ground), the ramp between its
waypoints' heights (paper Eq. 6-7), the last DO_CHANGE_SPEED before it (airspeed), level wings
(roll) and the median throttle over all legs (the trim there). A leg whose window never opens
is a whole gap.

Time is the SITL's (ODOMETRY's time_usec; messages without a time field take that of the
latest state before them), so the metrics of a lockstep run do not depend on the wall clock.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink import mavutil
from pyproj import Transformer

from mission_io.geo import LocalFrame
from mission_io.terrain import Terrain, open_terrain

FloatArray = NDArray[np.float64]

#: MAV_CMDs that are navigation targets (reached in turn, with a position)
NAV_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 82})
CMD_WAYPOINT = 16
CMD_LAND = 21
CMD_CHANGE_SPEED = 178
CMD_CAM_TRIGG_DIST = 206
MAV_AUTOPILOT_PX4 = 12
FRAME_GLOBAL = frozenset({0, 5})
FRAME_RELATIVE = frozenset({3, 6})
FRAME_TERRAIN = frozenset({10, 11})
#: a lane's corridor and course tolerance for coverage, as the closed-loop tests have them
CORRIDOR_M = 5.0
ALONG_COURSE_DEG = 45.0
#: an offboard job's leg (no MISSION_ITEM_REACHED: the autopilot did not fly it) is flown from
#: the first to the last state on it: along it, flying along it, this close to its line (less
#: than half the narrowest lane spacing of a survey, ~25 m at the paper's 59 m height)
ACQUIRE_M = 10.0
#: below this groundspeed the course is not judged (hover, the turn at a copter's waypoint)
MIN_COURSE_SPEED_M_S = 1.0
#: height above the ground below which the vehicle has touched down
TOUCHDOWN_AGL_M = 0.5


class TlogError(ValueError):
    """A recording without what the metrics need (no states, no uploaded mission)."""


@dataclass(frozen=True)
class _Item:
    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    lat_deg: float
    lon_deg: float
    z_m: float


@dataclass
class Recording:
    """The streams read from one .tlog (SITL time in seconds)."""

    #: ODOMETRY: t, north, east, down, vn, ve, vd, roll
    states: FloatArray
    #: VFR_HUD: t, airspeed, throttle 0..1
    hud: FloatArray
    reached: list[tuple[float, int]]
    armed: list[tuple[float, bool]]
    texts: list[tuple[float, str]]
    photos: int
    home: tuple[float, float, float] | None
    mission: list[_Item]
    #: MAV_AUTOPILOT of the SITL's HEARTBEAT (its flavour)
    autopilot: int | None


def _quat_roll_and_rotation(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Roll (rad) and the body->NED rotation matrices of unit quaternions (w, x, y, z)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    return roll, r


def read_recording(path: str | os.PathLike[str], system_id: int = 1,
                   until_s: float | None = None) -> Recording:
    """The streams of the SITL with `system_id` up to its time `until_s` (None: all), and the
    mission the other side uploaded."""
    log = mavutil.mavlink_connection(os.fspath(path), dialect="ardupilotmega")
    odo: list[tuple[float, ...]] = []
    quats: list[tuple[float, ...]] = []
    hud: list[tuple[float, float, float]] = []
    reached: list[tuple[float, int]] = []
    armed: list[tuple[float, bool]] = []
    texts: list[tuple[float, str]] = []
    photos = 0
    home: tuple[float, float, float] | None = None
    upload: dict[int, _Item] = {}
    count: int | None = None
    mission: list[_Item] = []
    autopilot: int | None = None
    now_s = 0.0
    types = ["ODOMETRY", "VFR_HUD", "MISSION_ITEM_REACHED", "HEARTBEAT", "STATUSTEXT",
             "CAMERA_TRIGGER", "HOME_POSITION", "MISSION_COUNT", "MISSION_ITEM_INT",
             "SYSTEM_TIME", "GLOBAL_POSITION_INT"]
    while (msg := log.recv_match(type=types)) is not None:
        kind = msg.get_type()
        if msg.get_srcSystem() != system_id:
            if kind == "MISSION_COUNT" and msg.mission_type == 0:
                count, upload = int(msg.count), {}
            elif kind == "MISSION_ITEM_INT" and msg.mission_type == 0 and count is not None:
                frame = int(msg.frame)
                scale = 1e7 if frame in FRAME_GLOBAL | FRAME_RELATIVE | FRAME_TERRAIN else 1.0
                upload[int(msg.seq)] = _Item(
                    int(msg.seq), frame, int(msg.command),
                    (float(msg.param1), float(msg.param2), float(msg.param3),
                     float(msg.param4)), msg.x / scale, msg.y / scale, float(msg.z))
                if len(upload) == count:
                    mission = [upload[s] for s in sorted(upload)]
                    count = None
            continue
        if kind == "ODOMETRY":
            now_s = msg.time_usec / 1e6
            if until_s is not None and now_s > until_s + 1e-9:
                break
            odo.append((now_s, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
            quats.append(tuple(msg.q))
        elif kind in ("SYSTEM_TIME", "GLOBAL_POSITION_INT"):
            now_s = max(now_s, msg.time_boot_ms / 1e3)
        elif kind == "VFR_HUD":
            hud.append((now_s, float(msg.airspeed), msg.throttle / 100.0))
        elif kind == "MISSION_ITEM_REACHED":
            reached.append((now_s, int(msg.seq)))
        elif kind == "HEARTBEAT":
            if msg.get_srcComponent() == 1:
                autopilot = int(msg.autopilot)
                is_armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if not armed or armed[-1][1] != is_armed:
                    armed.append((now_s, is_armed))
        elif kind == "STATUSTEXT":
            text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) \
                else str(msg.text)
            texts.append((now_s, text.rstrip("\x00").strip()))
        elif kind == "CAMERA_TRIGGER":
            photos += 1
        elif kind == "HOME_POSITION":
            home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
    if not odo:
        raise TlogError(f"{os.fspath(path)}: no ODOMETRY from system {system_id}")
    raw = np.array(odo, dtype=float)
    roll, rot = _quat_roll_and_rotation(np.array(quats, dtype=float))
    v_ned = np.einsum("kij,kj->ki", rot, raw[:, 4:7])
    states = np.column_stack([raw[:, :4], v_ned, roll])
    return Recording(states, np.array(hud, dtype=float).reshape(-1, 3), reached, armed,
                     texts, photos, home, mission, autopilot)


@dataclass(frozen=True)
class _Leg:
    lane: int
    start: _Item
    end: _Item
    speed_m_s: float | None  # the DO_CHANGE_SPEED airspeed in force


def _legs(mission: Sequence[_Item], home_at_seq0: bool) -> tuple[list[_Leg], bool]:
    """The judged legs, and whether they are camera lanes."""
    body = [it for it in mission if not (home_at_seq0 and it.seq == 0)]
    speed: float | None = None
    lanes: list[list[_Leg]] = []
    camera_on = False
    last_nav: _Item | None = None
    current: list[_Leg] = []
    waypoint_legs: list[_Leg] = []
    any_camera = any(it.command == CMD_CAM_TRIGG_DIST and it.params[0] > 0 for it in body)
    for item in body:
        if item.command == CMD_CHANGE_SPEED and item.params[0] == 0 and item.params[1] > 0:
            speed = item.params[1]  # SPEED_TYPE_AIRSPEED (ArduPilot: 0 = airspeed)
        elif item.command == CMD_CAM_TRIGG_DIST:
            if item.params[0] > 0 and not camera_on:
                camera_on, current = True, []
            elif item.params[0] <= 0 and camera_on:
                camera_on = False
                if current:
                    lanes.append(current)
        elif item.command in NAV_COMMANDS:
            if last_nav is not None:
                if camera_on:
                    current.append(_Leg(len(lanes), last_nav, item, speed))
                if last_nav.command == CMD_WAYPOINT and item.command == CMD_WAYPOINT:
                    waypoint_legs.append(_Leg(len(waypoint_legs), last_nav, item, speed))
            last_nav = item
    if any_camera:
        return [leg for lane in lanes for leg in lane], True
    return waypoint_legs, False


class _Ground:
    """Ground height (m AMSL) under local points: the DEM, or flat at home."""

    def __init__(self, terrain: Terrain | None, frame: LocalFrame) -> None:
        self.terrain = terrain
        self.frame = frame
        self.to_geo = Transformer.from_crs(frame.crs, "EPSG:4326", always_xy=True)

    def at(self, north: FloatArray, east: FloatArray) -> FloatArray:
        if self.terrain is None:
            return np.full(np.shape(north), self.frame.origin_alt_m)
        lon, lat = self.to_geo.transform(np.asarray(east, float), np.asarray(north, float))
        return np.asarray(self.terrain.heights_m(lat, lon), dtype=float)


def _ref_amsl(item: _Item, home_alt: float, ground_here: FloatArray) -> FloatArray:
    if item.frame in FRAME_RELATIVE:
        return np.full(np.shape(ground_here), home_alt + item.z_m)
    if item.frame in FRAME_TERRAIN:
        return ground_here + item.z_m
    return np.full(np.shape(ground_here), item.z_m)


def _wrap_deg(angle: FloatArray) -> FloatArray:
    return (angle + 180.0) % 360.0 - 180.0


def _window(reached: Sequence[tuple[float, int]], start: int, end: int
            ) -> tuple[float, float] | None:
    t0 = next((t for t, s in reached if s == start), None)
    if t0 is None:
        return None
    t1 = next((t for t, s in reached if s == end and t >= t0), None)
    return None if t1 is None else (t0, t1)


def _track_window(t: FloatArray, along: FloatArray, across: FloatArray, course_err: FloatArray,
                  moving: NDArray[np.bool_], length: float) -> tuple[float, float] | None:
    """The leg's window from the track alone: its first and last state on the leg (within
    ACQUIRE_M of its line, along it and flying along it); None if it never was."""
    on = ((along >= 0.0) & (along <= length) & moving & (np.abs(across) <= ACQUIRE_M)
          & (course_err <= ALONG_COURSE_DEG))
    idx = np.flatnonzero(on)
    if len(idx) < 2:
        return None
    return float(t[idx[0]]), float(t[idx[-1]])


def _gap_fraction(along: FloatArray, across: FloatArray, course_err: FloatArray,
                  moving: NDArray[np.bool_], length: float) -> float:
    """The fraction of a leg's 1 m bins that the whole flight never passed within the
    corridor, flying along it (as the closed-loop tests measure a lane's coverage)."""
    cover = ((along >= 0.0) & (along <= length) & moving & (np.abs(across) <= CORRIDOR_M)
             & (course_err <= ALONG_COURSE_DEG))
    bins = np.zeros(max(1, math.ceil(length)), dtype=bool)
    idx = np.flatnonzero(cover)
    if len(idx) == 0:
        return 1.0
    bins[np.clip(np.floor(along[idx]).astype(int), 0, len(bins) - 1)] = True
    # consecutive covered states also cover the bins between them (at 50 Hz they are
    # ~0.25 m apart at 12 m/s; this closes the gaps of a faster vehicle)
    step = np.flatnonzero(np.diff(idx) == 1)
    for k0 in idx[step]:
        lo, hi = sorted((along[k0], along[k0 + 1]))
        bins[int(max(lo, 0.0)):int(min(math.ceil(hi), len(bins)))] = True
    return float(1.0 - bins.sum() / len(bins))


def _nan_max(values: Sequence[float | None]) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return max(finite) if finite else None


def flight_metrics(path: str | os.PathLike[str], *, terrain: str | None = None,
                   fixed_wing: bool = True, planned_photos: int | None = None,
                   until_s: float | None = None, system_id: int = 1) -> dict[str, Any]:
    """The metrics of one recorded flight (module docstring); JSON-ready (None where a
    metric does not apply: airspeed without a DO_CHANGE_SPEED; course, roll, airspeed and
    throttle unless `fixed_wing`, since a multirotor turns, leans and accelerates on a leg
    by design). `terrain`: the SITL's (``parcel-f`` or a DEM file); None: flat at home.
    `until_s`: the job's end in the SITL's time; what the SITL did after it (until it was
    stopped, at a moment that depends on the wall clock) is not the scenario's."""
    rec = read_recording(path, system_id, until_s)
    if not rec.mission:
        raise TlogError(f"{os.fspath(path)}: no complete mission upload recorded")
    if rec.home is None:
        raise TlogError(f"{os.fspath(path)}: no HOME_POSITION recorded")
    home_lat, home_lon, home_alt = rec.home
    frame = LocalFrame(home_lat, home_lon, home_alt)
    ground = _Ground(open_terrain(terrain) if terrain is not None else None, frame)
    # ArduPilot's mission starts with home at seq 0; PX4's has none
    legs, lanes = _legs(rec.mission, home_at_seq0=rec.autopilot != MAV_AUTOPILOT_PX4)

    s = rec.states
    t, north, east, down = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
    vn, ve = s[:, 4], s[:, 5]
    alt = home_alt - down
    ground_h = ground.at(north, east)
    agl = alt - ground_h
    moving = np.hypot(vn, ve) >= MIN_COURSE_SPEED_M_S
    course = np.degrees(np.arctan2(ve, vn))
    per_leg: list[dict[str, Any]] = []
    judged = np.zeros(len(t), dtype=bool)
    hud_judged = np.zeros(len(rec.hud), dtype=bool)
    for leg in legs:
        a = np.array(frame.from_geodetic(leg.start.lat_deg, leg.start.lon_deg))
        b = np.array(frame.from_geodetic(leg.end.lat_deg, leg.end.lon_deg))
        length = float(np.linalg.norm(b - a))
        if length < 1e-6:
            continue  # two waypoints at one place: no line to judge
        u = (b - a) / length
        rel = np.column_stack([north, east]) - a
        along = rel @ u
        across = rel @ np.array([-u[1], u[0]])
        bearing = math.degrees(math.atan2(u[1], u[0]))
        course_err = np.abs(_wrap_deg(course - bearing))
        entry: dict[str, Any] = {
            "lane": leg.lane, "from_seq": leg.start.seq, "to_seq": leg.end.seq,
            "length_m": length,
            "gap_fraction": _gap_fraction(along, across, course_err, moving, length)}
        per_leg.append(entry)
        window = _window(rec.reached, leg.start.seq, leg.end.seq)
        source = "reached"
        if window is None and not any(seq == leg.start.seq for _, seq in rec.reached):
            # the autopilot's mission never reached the leg: an offboard job flew it (or not)
            window, source = _track_window(t, along, across, course_err, moving,
                                           length), "track"
        on = ((t >= window[0]) & (t <= window[1]) & (along >= 0.0) & (along <= length)
              if window is not None else np.zeros(len(t), dtype=bool))
        entry.update(flown=window is not None, window=source if window is not None else None,
                     samples=int(np.count_nonzero(on)))
        if not np.any(on):
            continue
        judged |= on
        frac = along[on] / length
        gh = ground_h[on]
        ref_a = _ref_amsl(leg.start, home_alt, gh)
        ref_b = _ref_amsl(leg.end, home_alt, gh)
        ref = ref_a + frac * (ref_b - ref_a)  # Eq. 6-7: the ramp between the waypoints
        ref_agl = np.maximum(ref - gh, 1e-3)
        dev = alt[on] - ref
        entry.update(
            cross_track_rms_m=float(np.sqrt(np.mean(across[on] ** 2))),
            cross_track_max_m=float(np.max(np.abs(across[on]))),
            height_dev_max_m=float(np.max(np.abs(dev))),
            height_fraction_max=float(np.max(np.abs(dev) / ref_agl)))
        if not fixed_wing:
            continue
        assert window is not None
        course_dev = course_err[on & moving]
        hud_in = (rec.hud[:, 0] >= window[0]) & (rec.hud[:, 0] <= window[1])
        hud_judged |= hud_in
        airspeed_frac = None
        if leg.speed_m_s is not None and np.any(hud_in):
            airspeed_frac = float(np.max(np.abs(rec.hud[hud_in, 1] - leg.speed_m_s))
                                  / leg.speed_m_s)
        entry.update(
            course_dev_max_deg=float(np.max(course_dev)) if course_dev.size else None,
            roll_max_deg=float(np.degrees(np.max(np.abs(s[on, 7])))),
            airspeed_fraction_max=airspeed_frac)

    throttle_dev = None
    if np.any(hud_judged):
        thr = rec.hud[hud_judged, 2]
        throttle_dev = float(np.max(np.abs(thr - np.median(thr))))
    crash = next((text for _, text in rec.texts if text.startswith("CRASH")), None)
    armed_at = next((tt for tt, on in rec.armed if on), None)
    disarmed_at = next((tt for tt, on in rec.armed if not on and armed_at is not None
                        and tt > armed_at), None)
    reached = sorted({seq for _, seq in rec.reached})

    def worst(key: str) -> float | None:
        return _nan_max([leg.get(key) for leg in per_leg])

    return {
        "duration_s": float(t[-1] - t[0]),
        "flight_s": (None if armed_at is None else
                     float((disarmed_at if disarmed_at is not None else t[-1]) - armed_at)),
        "crashed": crash is not None,
        "crash": crash,
        "legs_are_lanes": lanes,
        "legs": len(per_leg),
        "legs_flown": sum(1 for leg in per_leg if leg["flown"]),
        "lanes": len({leg["lane"] for leg in per_leg}) if lanes else None,
        "items": len(rec.mission),
        "items_reached": len(reached),
        "cross_track_rms_m": worst("cross_track_rms_m"),
        "cross_track_max_m": worst("cross_track_max_m"),
        "height_dev_max_m": worst("height_dev_max_m"),
        "height_fraction_max": worst("height_fraction_max"),
        "course_dev_max_deg": worst("course_dev_max_deg"),
        "roll_max_deg": worst("roll_max_deg"),
        "airspeed_fraction_max": worst("airspeed_fraction_max"),
        "throttle_dev_max": throttle_dev,
        "lane_gap_fraction_max": worst("gap_fraction"),
        "agl_min_m": float(np.min(agl[judged])) if np.any(judged) else None,
        "photos_taken": rec.photos,
        "photos_planned": planned_photos,
        "touchdown_m": _touchdown(rec, frame, agl),
        "per_leg": per_leg,
    }


def _touchdown(rec: Recording, frame: LocalFrame, agl: FloatArray) -> float | None:
    """Horizontal distance (m) of the first touchdown after the last leg from the mission's
    NAV_LAND point; None without a NAV_LAND or a touchdown."""
    land = next((it for it in reversed(rec.mission) if it.command == CMD_LAND), None)
    if land is None:
        return None
    before = [it for it in rec.mission if it.seq < land.seq and it.command in NAV_COMMANDS]
    after_seq = before[-1].seq if before else None
    t0 = next((tt for tt, seq in rec.reached if seq == after_seq), None)
    if t0 is None:
        return None
    t = rec.states[:, 0]
    down = np.flatnonzero((t > t0) & (agl <= TOUCHDOWN_AGL_M))
    if len(down) == 0:
        return None
    lat, lon = land.lat_deg, land.lon_deg
    if lat == 0 and lon == 0:  # a NAV_LAND "here": where the last waypoint was
        return None
    p = np.array(frame.from_geodetic(lat, lon))
    k = down[0]
    return float(np.hypot(rec.states[k, 1] - p[0], rec.states[k, 2] - p[1]))


__all__ = ["Recording", "TlogError", "flight_metrics", "read_recording"]
