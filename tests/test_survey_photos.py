"""Reading a survey's photos from a .tlog (`companion.mapping.survey_photos`): the pose is
interpolated at each CAMERA_TRIGGER's time, a UNIX-stamped trigger is mapped to boot time with
SYSTEM_TIME, duplicates (a duplicating link) count once, another system's messages are not
mixed in, and a photo without telemetry around it is skipped, not guessed."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mapping.errors import SurveyLogError
from companion.mapping.survey_photos import read_survey_photos

BOOT_UNIX_S = 1_750_000_000.0


def tlog(path: Path, messages: list[tuple[int, mavlink.MAVLink_message]]) -> Path:
    encoders = {sysid: mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
                for sysid, _ in messages}
    with open(path, "wb") as handle:
        for i, (sysid, msg) in enumerate(messages):
            handle.write(struct.pack(">Q", int(BOOT_UNIX_S * 1e6) + i))
            handle.write(msg.pack(encoders[sysid]))
    return path


def telemetry(sysid: int, t0_s: float, t1_s: float, lat0: float, alt_m: float,
              yaw_rad: float = 0.0) -> list[tuple[int, mavlink.MAVLink_message]]:
    """10 Hz ATTITUDE and GLOBAL_POSITION_INT, latitude rising 1e-5 deg/s, roll = 0.1 t."""
    out: list[tuple[int, mavlink.MAVLink_message]] = []
    t = t0_s
    while t <= t1_s + 1e-9:
        ms = round(t * 1000)
        out.append((sysid, mavlink.MAVLink_attitude_message(ms, 0.1 * t, 0.05, yaw_rad, 0, 0, 0)))
        out.append((sysid, mavlink.MAVLink_global_position_int_message(
            ms, round((lat0 + 1e-5 * t) * 1e7), round(7.925 * 1e7), round(alt_m * 1e3),
            60000, 0, 0, 0, 0)))
        t += 0.1
    return out


def test_the_pose_is_interpolated_at_the_trigger_time(tmp_path: Path) -> None:
    msgs = telemetry(1, 0.0, 10.0, 44.615, 330.0)
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(2_050_000, 0)))  # t = 2.05 s
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(2_050_000, 0)))  # duplicated
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(5_000_000, 1)))
    got = read_survey_photos(tlog(tmp_path / "a.tlog", msgs))
    assert got.sysid == 1 and got.triggers == 2 and got.skipped_no_state == 0
    first, second = got.photos
    assert first.time_boot_s == pytest.approx(2.05)
    assert first.lat_deg == pytest.approx(44.615 + 2.05e-5, abs=2e-7)
    assert first.roll_rad == pytest.approx(0.205, abs=1e-6)
    assert first.alt_amsl_m == pytest.approx(330.0)
    assert second.roll_rad == pytest.approx(0.5, abs=1e-6)


def test_a_unix_stamped_trigger_is_mapped_to_boot_time(tmp_path: Path) -> None:
    msgs = telemetry(1, 0.0, 10.0, 44.615, 330.0)
    msgs.insert(0, (1, mavlink.MAVLink_system_time_message(int(BOOT_UNIX_S * 1e6), 0)))
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(int((BOOT_UNIX_S + 3.0) * 1e6), 0)))
    (photo,) = read_survey_photos(tlog(tmp_path / "u.tlog", msgs)).photos
    assert photo.time_boot_s == pytest.approx(3.0)
    assert photo.roll_rad == pytest.approx(0.3, abs=1e-6)
    no_clock = [m for m in msgs if m[1].get_type() != "SYSTEM_TIME"]
    with pytest.raises(SurveyLogError, match="UNIX time"):
        read_survey_photos(tlog(tmp_path / "n.tlog", no_clock))


def test_photos_of_one_system_with_its_own_telemetry(tmp_path: Path) -> None:
    # system 7's telemetry is elsewhere (another latitude): it must not leak into system 1's
    msgs = telemetry(7, 0.0, 10.0, 45.0, 500.0) + telemetry(1, 0.0, 10.0, 44.615, 330.0)
    msgs.append((7, mavlink.MAVLink_camera_trigger_message(1_000_000, 0)))
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(1_000_000, 0)))
    path = tlog(tmp_path / "two.tlog", msgs)
    assert read_survey_photos(path).sysid == 7  # the first that took a photo
    (photo,) = read_survey_photos(path, sysid=1).photos
    assert math.isclose(photo.lat_deg, 44.615 + 1e-5, abs_tol=2e-7)
    with pytest.raises(SurveyLogError, match="no CAMERA_TRIGGER from system 3"):
        read_survey_photos(path, sysid=3)


def test_a_photo_without_telemetry_around_it_is_skipped(tmp_path: Path) -> None:
    msgs = telemetry(1, 0.0, 2.0, 44.615, 330.0) + telemetry(1, 8.0, 10.0, 44.615, 330.0)
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(1_000_000, 0)))
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(5_000_000, 1)))  # in the gap
    msgs.append((1, mavlink.MAVLink_camera_trigger_message(12_000_000, 2)))  # after the end
    got = read_survey_photos(tlog(tmp_path / "gap.tlog", msgs))
    assert [p.seq for p in got.photos] == [0]
    assert got.triggers == 3 and got.skipped_no_state == 2
    only_gaps = [m for m in msgs if not (m[1].get_type() == "CAMERA_TRIGGER" and m[1].seq == 0)]
    with pytest.raises(SurveyLogError, match="none with GLOBAL_POSITION_INT and ATTITUDE"):
        read_survey_photos(tlog(tmp_path / "none.tlog", only_gaps))


def test_a_missing_file_is_an_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(SurveyLogError, match=r"nope\.tlog: no such file"):
        read_survey_photos(tmp_path / "nope.tlog")
