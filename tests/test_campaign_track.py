"""The campaign's metrics from a recorded .tlog, on recordings made here with known answers:
a survey lane flown 3 m beside its line and 2 m above its height at 13 m/s for a 12 m/s
reference gives exactly those deviations; 7 m beside it leaves the lane unflown (outside the
5 m corridor); a lane whose end is never reached is not judged; a lane the autopilot never
reached (an offboard job's) is judged on the track's stretch along it; a CRASH statustext is a
crash; the mission judged is the one uploaded (PX4 numbering, no home item, too)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.campaign.track import flight_metrics, read_recording
from mission_io.geo import LocalFrame

HOME = (44.6150, 7.9250, 270.0)
FRAME = LocalFrame(*HOME)
HEIGHT_M = 50.0
LANE_M = 200.0
RATE_HZ = 50


class _Tlog:
    """A .tlog being written: each message after its 8-byte big-endian microsecond stamp."""

    def __init__(self) -> None:
        self.sitl = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.data = bytearray()
        self.t_us = 0

    def add(self, msg: mavlink.MAVLink_message, *, gcs: bool = False) -> None:
        self.data += struct.pack(">Q", 1_700_000_000_000_000 + self.t_us)
        self.data += msg.pack(self.gcs if gcs else self.sitl)


def _item(seq: int, command: int, north: float = 0.0, east: float = 0.0, z: float = 0.0,
          p1: float = 0.0, p2: float = 0.0, frame: int = 3) -> mavlink.MAVLink_message:
    lat, lon = FRAME.to_geodetic(north, east)
    positional = command in (16, 21, 22)
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, frame if positional else 2, command, 0, 1, p1, p2, 0, 0,
        round(lat * 1e7) if positional else 0, round(lon * 1e7) if positional else 0, z, 0)


def _record(path: Path, *, offset_m: float, above_m: float, airspeed_m_s: float,
            px4: bool = False, reach_end: bool = True, crash: bool = False,
            offboard: bool = False) -> Path:
    """Home, take-off, speed 12 m/s, a run-in, a camera-on lane east along north = 0 at
    HEIGHT_M (relative), camera off, land at home; flown at `offset_m` north of the lane and
    `above_m` above its height, straight east at `airspeed_m_s` (no wind). `offboard`: the
    lane's waypoints are not reached by the autopilot (an offboard job flies it in MANUAL)."""
    log = _Tlog()
    items = [
        _item(0, 16, frame=0, z=HOME[2]),  # home (ArduPilot's seq 0)
        _item(1, 22, z=HEIGHT_M),
        _item(2, 178, p1=0, p2=12.0),
        _item(3, 16, 0.0, -100.0, HEIGHT_M),      # run-in
        _item(4, 16, 0.0, 0.0, HEIGHT_M),         # lane start
        _item(5, 206, p1=10.0),
        _item(6, 16, 0.0, LANE_M, HEIGHT_M),      # lane end
        _item(7, 206, p1=0.0),
        _item(8, 21, 0.0, 0.0, 0.0),
    ]
    if px4:  # no home item: every seq one lower
        items = [_renumbered(m, m.seq - 1) for m in items[1:]]
    autopilot = mavlink.MAV_AUTOPILOT_PX4 if px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    log.add(mavlink.MAVLink_heartbeat_message(1, autopilot, 0, 0, 3, 3))
    log.add(mavlink.MAVLink_home_position_message(
        round(HOME[0] * 1e7), round(HOME[1] * 1e7), round(HOME[2] * 1000), 0, 0, 0,
        [1, 0, 0, 0], 0, 0, 0, 0))
    log.add(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0), gcs=True)
    for msg in items:
        log.add(msg, gcs=True)
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    log.add(mavlink.MAVLink_heartbeat_message(1, autopilot, armed, 10, 4, 3))
    shift = 1 if px4 else 0
    dt = 1.0 / RATE_HZ
    east = -100.0
    step = 0
    log.add(mavlink.MAVLink_mission_item_reached_message(3 - shift))
    at_start = at_end = False
    while east <= LANE_M + 50.0:
        t = step * dt
        log.t_us = round(t * 1e6)
        if east >= 0.0 and not at_start and not offboard:
            at_start = True
            log.add(mavlink.MAVLink_mission_item_reached_message(4 - shift))
        if reach_end and east >= LANE_M and not at_end and not offboard:
            at_end = True
            log.add(mavlink.MAVLink_mission_item_reached_message(6 - shift))
        # level, heading east: q = (cos 45, 0, 0, sin 45); velocity forward in the body
        q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
        log.add(mavlink.MAVLink_odometry_message(
            round(t * 1e6), 1, 12, offset_m, east, -(HEIGHT_M + above_m), q, airspeed_m_s, 0,
            0, 0, 0, 0, [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20, 0, 0, 100))
        if step % (RATE_HZ // 4) == 0:
            log.add(mavlink.MAVLink_vfr_hud_message(airspeed_m_s, airspeed_m_s, 90, 55,
                                                    HOME[2] + HEIGHT_M + above_m, 0))
        if crash and east > LANE_M + 20:
            log.add(mavlink.MAVLink_statustext_message(2, b"CRASH: touched terrain"))
            crash = False
        east += airspeed_m_s * dt
        step += 1
    path.write_bytes(bytes(log.data))
    return path


def _renumbered(msg: mavlink.MAVLink_message, seq: int) -> mavlink.MAVLink_message:
    msg.seq = seq
    return msg


def test_a_lane_flown_beside_and_above_its_line(tmp_path: Path) -> None:
    tlog = _record(tmp_path / "run.tlog", offset_m=3.0, above_m=2.0, airspeed_m_s=13.0)
    m = flight_metrics(tlog)
    assert (m["legs_are_lanes"], m["lanes"], m["legs"], m["legs_flown"]) == (True, 1, 1, 1)
    assert m["cross_track_rms_m"] == pytest.approx(3.0, abs=0.01)
    assert m["cross_track_max_m"] == pytest.approx(3.0, abs=0.01)
    assert m["height_dev_max_m"] == pytest.approx(2.0, abs=0.01)
    assert m["height_fraction_max"] == pytest.approx(2.0 / HEIGHT_M, abs=1e-4)
    assert m["airspeed_fraction_max"] == pytest.approx(1.0 / 12.0, abs=1e-6)
    assert m["course_dev_max_deg"] == pytest.approx(0.0, abs=0.01)
    assert m["roll_max_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["lane_gap_fraction_max"] == 0.0  # 3 m is inside the 5 m corridor
    assert m["crashed"] is False and m["agl_min_m"] == pytest.approx(HEIGHT_M + 2.0, abs=0.01)
    (leg,) = m["per_leg"]
    assert (leg["from_seq"], leg["to_seq"]) == (4, 6)
    assert leg["length_m"] == pytest.approx(LANE_M, abs=0.01)


def test_outside_the_corridor_the_lane_is_a_gap(tmp_path: Path) -> None:
    m = flight_metrics(_record(tmp_path / "run.tlog", offset_m=7.0, above_m=0.0,
                               airspeed_m_s=12.0))
    assert m["lane_gap_fraction_max"] == 1.0
    assert m["cross_track_rms_m"] == pytest.approx(7.0, abs=0.01)
    assert m["airspeed_fraction_max"] == pytest.approx(0.0, abs=1e-6)


def test_a_lane_never_finished_is_not_judged_and_a_crash_is_said(tmp_path: Path) -> None:
    m = flight_metrics(_record(tmp_path / "run.tlog", offset_m=0.0, above_m=0.0,
                               airspeed_m_s=12.0, reach_end=False, crash=True))
    assert m["legs_flown"] == 0 and m["cross_track_rms_m"] is None
    assert m["lane_gap_fraction_max"] == 0.0  # the track did pass along it
    assert m["crashed"] is True and m["crash"] == "CRASH: touched terrain"


def test_a_lane_an_offboard_job_flew_is_judged_on_its_track(tmp_path: Path) -> None:
    # no MISSION_ITEM_REACHED for the lane: its window is the track's stretch on it
    m = flight_metrics(_record(tmp_path / "run.tlog", offset_m=3.0, above_m=1.0,
                               airspeed_m_s=12.0, offboard=True))
    assert (m["legs"], m["legs_flown"]) == (1, 1) and m["per_leg"][0]["window"] == "track"
    assert m["per_leg"][0]["samples"] == pytest.approx(LANE_M / 12.0 * RATE_HZ, abs=2)
    assert m["cross_track_rms_m"] == pytest.approx(3.0, abs=0.01)
    assert m["height_dev_max_m"] == pytest.approx(1.0, abs=0.01)
    assert m["lane_gap_fraction_max"] == 0.0
    # farther from its line than ACQUIRE_M (10 m) all along: never flown, all a gap
    far = flight_metrics(_record(tmp_path / "far.tlog", offset_m=12.0, above_m=0.0,
                                 airspeed_m_s=12.0, offboard=True))
    assert far["legs_flown"] == 0 and far["cross_track_rms_m"] is None
    assert far["lane_gap_fraction_max"] == 1.0 and far["per_leg"][0]["window"] is None


def test_px4_numbering_has_no_home_item(tmp_path: Path) -> None:
    tlog = _record(tmp_path / "run.tlog", offset_m=-2.0, above_m=-1.0, airspeed_m_s=12.0,
                   px4=True)
    rec = read_recording(tlog)
    assert rec.mission[0].command == 22 and rec.autopilot == mavlink.MAV_AUTOPILOT_PX4
    m = flight_metrics(tlog)
    assert m["legs_flown"] == 1 and m["per_leg"][0]["from_seq"] == 3
    assert m["cross_track_rms_m"] == pytest.approx(2.0, abs=0.01)
    assert m["height_dev_max_m"] == pytest.approx(1.0, abs=0.01)


def test_not_a_fixed_wing_skips_the_fixed_wing_bounds(tmp_path: Path) -> None:
    m = flight_metrics(_record(tmp_path / "run.tlog", offset_m=1.0, above_m=0.0,
                               airspeed_m_s=5.0), fixed_wing=False)
    assert m["cross_track_rms_m"] == pytest.approx(1.0, abs=0.01)
    for key in ("course_dev_max_deg", "roll_max_deg", "airspeed_fraction_max",
                "throttle_dev_max"):
        assert m[key] is None
