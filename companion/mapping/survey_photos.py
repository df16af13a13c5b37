"""The photos of a recorded survey: each CAMERA_TRIGGER of a `.tlog` with where the camera was
and how it was pointed when it fired.

A `.tlog` is what Mission Planner, MAVProxy and our links record: every message's bytes after
a big-endian uint64 of UNIX microseconds; `mission_io.link.tlog_reader` reads it back.

Per photo (CAMERA_TRIGGER, common.xml: time_usec, "UNIX Epoch time or time since system boot"
and seq) the camera's position and attitude are interpolated at that time from the vehicle's
GLOBAL_POSITION_INT (lat, lon, alt AMSL; time_boot_ms) and ATTITUDE (roll, pitch, yaw;
time_boot_ms), linearly between the two samples around it (yaw unwrapped). A photo with no
sample of either within `max_gap_s` on both sides is skipped and counted, never guessed.
A time_usec that is UNIX time (after 2001, > 1e15 us) is turned into boot time with the
vehicle's SYSTEM_TIME (time_unix_usec, time_boot_ms) pairs, as a ground station would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from companion.mapping.errors import SurveyLogError
from mission_io.link.tlog_reader import read_tlog

__all__ = ["Photo", "SurveyPhotos", "read_survey_photos"]

_WANTED = frozenset({"CAMERA_TRIGGER", "ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME"})
#: CAMERA_TRIGGER.time_usec above this is UNIX time (2001-09-09), below it time since boot
_UNIX_USEC_FLOOR = 1.0e15


@dataclass(frozen=True, slots=True)
class Photo:
    """One photo: the vehicle's position (WGS-84, alt AMSL) and attitude (ZYX Euler, NED)
    when the camera fired."""

    seq: int
    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass(frozen=True)
class SurveyPhotos:
    """The photos read from a log, the system that took them, and how many triggers were
    skipped (no position or attitude around their time)."""

    source: str
    sysid: int
    photos: tuple[Photo, ...]
    triggers: int
    skipped_no_state: int


def _series(rows: Sequence[tuple[float, ...]]) -> NDArray[np.float64]:
    if not rows:
        return np.zeros((0, 1))
    data = np.array(sorted(rows), dtype=float)
    # keep one sample per time stamp (a duplicated message on a lossy link)
    _, first = np.unique(data[:, 0], return_index=True)
    return data[first]


def _interpolate(series: NDArray[np.float64], t_s: float, max_gap_s: float
                 ) -> NDArray[np.float64] | None:
    """The columns after time at `t_s`, linear between the samples around it; None if the
    samples on either side are missing or further than `max_gap_s`."""
    times = series[:, 0]
    if len(times) == 0:
        return None
    i = int(np.searchsorted(times, t_s))
    if i < len(times) and times[i] == t_s:
        return series[i, 1:]
    if i == 0 or i == len(times):
        return None
    t0, t1 = times[i - 1], times[i]
    if t_s - t0 > max_gap_s or t1 - t_s > max_gap_s:
        return None
    w = (t_s - t0) / (t1 - t0)
    out: NDArray[np.float64] = series[i - 1, 1:] + w * (series[i, 1:] - series[i - 1, 1:])
    return out


def read_survey_photos(path: str | Path, sysid: int | None = None, max_gap_s: float = 0.5
                       ) -> SurveyPhotos:
    """The photos of `path` (module docstring): of `sysid`, by default the first system that
    sent a CAMERA_TRIGGER. SurveyLogError for a file that cannot be read or holds no photo."""
    name = str(path)
    if not Path(path).is_file():
        raise SurveyLogError(name, "no such file")
    if not (math.isfinite(max_gap_s) and max_gap_s > 0):
        raise ValueError(f"max_gap_s must be > 0, got {max_gap_s!r}")
    triggers: dict[int, list[tuple[int, int]]] = {}
    attitude: dict[int, list[tuple[float, ...]]] = {}
    position: dict[int, list[tuple[float, ...]]] = {}
    clock: dict[int, list[tuple[float, float]]] = {}
    order: list[int] = []
    try:
        for record in read_tlog(path):
            msg = record.message
            kind = msg.get_type()
            if kind not in _WANTED:
                continue
            src = msg.get_srcSystem()
            if kind == "CAMERA_TRIGGER":
                if src not in triggers:
                    order.append(src)
                triggers.setdefault(src, []).append((int(msg.time_usec), int(msg.seq)))
            elif kind == "ATTITUDE":
                attitude.setdefault(src, []).append(
                    (msg.time_boot_ms / 1e3, msg.roll, msg.pitch, msg.yaw))
            elif kind == "GLOBAL_POSITION_INT":
                position.setdefault(src, []).append(
                    (msg.time_boot_ms / 1e3, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1e3))
            elif msg.time_unix_usec > 0:  # SYSTEM_TIME
                clock.setdefault(src, []).append((msg.time_unix_usec / 1e6,
                                                  msg.time_boot_ms / 1e3))
    except OSError as exc:
        raise SurveyLogError(name, f"cannot read: {exc.strerror or exc}") from None
    if not triggers:
        raise SurveyLogError(name, "no CAMERA_TRIGGER in the log (was the camera triggered: "
                                   "DO_SET_CAM_TRIGG_DIST?)")
    if sysid is None:
        sysid = order[0]
    elif sysid not in triggers:
        raise SurveyLogError(name, f"no CAMERA_TRIGGER from system {sysid} (photos from "
                                   f"system {', '.join(map(str, sorted(triggers)))})")
    att = _series(attitude.get(sysid, []))
    if len(att):
        att[:, 3] = np.unwrap(att[:, 3])
    pos = _series(position.get(sysid, []))
    unix = _series(clock.get(sysid, []))
    photos: list[Photo] = []
    skipped = 0
    seen: set[int] = set()
    for time_usec, seq in triggers[sysid]:
        if seq in seen:  # the same photo twice (a duplicating link)
            continue
        seen.add(seq)
        t_s = time_usec / 1e6
        if time_usec > _UNIX_USEC_FLOOR:
            if len(unix) == 0:
                raise SurveyLogError(name, f"CAMERA_TRIGGER seq {seq} is stamped in UNIX time "
                                           "and the log has no SYSTEM_TIME to map it to boot "
                                           "time")
            k = max(int(np.searchsorted(unix[:, 0], t_s)) - 1, 0)
            t_s = unix[k, 1] + (t_s - unix[k, 0])
        p = _interpolate(pos, t_s, max_gap_s) if len(pos) else None
        a = _interpolate(att, t_s, max_gap_s) if len(att) else None
        if p is None or a is None:
            skipped += 1
            continue
        photos.append(Photo(seq, t_s, float(p[0]), float(p[1]), float(p[2]), float(a[0]),
                            float(a[1]), float(math.remainder(a[2], 2 * math.pi))))
    if not photos:
        raise SurveyLogError(name, f"{len(seen)} CAMERA_TRIGGER from system {sysid}, none with "
                                   f"GLOBAL_POSITION_INT and ATTITUDE within {max_gap_s:g} s")
    return SurveyPhotos(name, sysid, tuple(photos), len(seen), skipped)
