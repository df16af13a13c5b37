"""mission_io.link.tlog_reader: a .tlog read back message for message (MAVLink 1 and 2, signed
frames), past garbage and a torn last record, and in agreement with pymavlink's own reader."""

from __future__ import annotations

import os
import struct
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.link.tlog_reader import TlogStats, read_tlog


def frames() -> list[bytes]:
    v2 = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    signed = mavlink.MAVLink(None, srcSystem=4, srcComponent=1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.link_id = 1
    signed.signing.sign_outgoing = True
    v1 = mavlink.MAVLink(None, srcSystem=5, srcComponent=1)
    return [
        mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3).pack(v2),
        mavlink.MAVLink_camera_trigger_message(123_456, 7).pack(v2),
        mavlink.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0, 0, 0).pack(signed),
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True),
    ]


def write(path: Path, records: list[bytes], junk_after: int | None = None) -> Path:
    with open(path, "wb") as handle:
        for i, frame in enumerate(records):
            handle.write(struct.pack(">Q", 1_700_000_000_000_000 + i) + frame)
            if junk_after == i:
                handle.write(b"\xfd\x05garbage")
    return path


def test_every_record_is_read_back_in_order(tmp_path: Path) -> None:
    assert [f[0] for f in frames()] == [0xFD, 0xFD, 0xFD, 0xFE]  # MAVLink 2, 2 signed, 1
    got = list(read_tlog(write(tmp_path / "a.tlog", frames())))
    assert [r.message.get_type() for r in got] == ["HEARTBEAT", "CAMERA_TRIGGER", "ATTITUDE",
                                                   "HEARTBEAT"]
    assert [r.message.get_srcSystem() for r in got] == [3, 3, 4, 5]
    assert [r.unix_usec for r in got] == [1_700_000_000_000_000 + i for i in range(4)]
    assert got[1].message.time_usec == 123_456 and got[1].message.seq == 7


def test_garbage_and_a_torn_tail_are_skipped_and_counted(tmp_path: Path) -> None:
    path = write(tmp_path / "b.tlog", frames(), junk_after=1)
    with open(path, "ab") as handle:
        handle.write(struct.pack(">Q", 1) + frames()[0][:5])  # killed mid-write
    stats = TlogStats()
    got = list(read_tlog(path, stats))
    assert [r.message.get_type() for r in got] == ["HEARTBEAT", "CAMERA_TRIGGER", "ATTITUDE",
                                                   "HEARTBEAT"]
    assert stats.decoded == 4 and stats.skipped_bytes > 0


def test_it_agrees_with_pymavlinks_reader(tmp_path: Path) -> None:
    from pymavlink import mavutil

    path = write(tmp_path / "c.tlog", frames() * 3)
    before = os.environ.get("MAVLINK20")
    try:
        log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        theirs = []
        while (m := log.recv_match()) is not None:
            theirs.append((m.get_type(), m.get_srcSystem()))
        log.close()
    finally:  # mavutil switches the process's MAVLink version through the environment
        if before is None:
            os.environ.pop("MAVLINK20", None)
        else:
            os.environ["MAVLINK20"] = before
    ours = [(r.message.get_type(), r.message.get_srcSystem()) for r in read_tlog(path)]
    assert ours == [t for t in theirs if t[0] != "BAD_DATA"]
    assert len(ours) == 12
