"""A companion killed in the middle of a mission and started again: the new one downloads the
mission on board (`--mission autopilot`), sees the vehicle flying it, and follows it on from
MISSION_CURRENT without uploading, arming or starting anything; the vehicle flies each of the
mission's items once (the SITL's own recording), and the second companion is done when the
mission is."""

from __future__ import annotations

import dataclasses
import json
import signal
from pathlib import Path

from daemon_support import (
    item_of,
    start_companion,
    start_sitl,
    stop,
    tlog_messages,
    wait_for_line,
    write_square_mission,
)
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.mission import Mission


def test_restarted_mid_mission_it_continues_from_mission_current(tmp_path: Path) -> None:
    mission = write_square_mission(tmp_path / "square.waypoints", side_m=150.0)
    record = tmp_path / "sitl.tlog"
    sitl, port = start_sitl("--vehicle", "copter", "--autopilot", "ardupilot", "--connect",
                            "udpin:127.0.0.1:0", "--lockstep", "--record", str(record))
    url = f"udpout:127.0.0.1:{port}"
    try:
        first = start_companion("--vehicle", "copter", "--connect", url, "--mission",
                                str(mission), "--status-hz", "4", "--out",
                                str(tmp_path / "first"))
        try:
            assert first.stderr is not None
            # on the first square leg: the vehicle flies towards item 2
            wait_for_line(first.stderr, lambda line: (item_of(line) or 0) >= 2, 240)
            first.send_signal(signal.SIGKILL)  # no clean hand-back: a crash, a power cut
            first.wait(timeout=30)
        finally:
            if first.poll() is None:
                first.kill()
        out = tmp_path / "second"
        second = start_companion("--vehicle", "copter", "--connect", url, "--mission",
                                 "autopilot", "--out", str(out))
        stdout, err = second.communicate(timeout=400)
        assert second.returncode == 0, err
        assert "companion run: done: mission flown to its last item (6), landed and " \
               "disarmed" in stdout
    finally:
        stop(sitl)
    metrics = json.loads((out / "metrics.json").read_text())
    resumed_at = metrics["mission"]["resumed_at"]
    assert resumed_at is not None and 2 <= resumed_at <= 6
    reached = metrics["mission"]["reached"]
    assert reached == list(range(reached[0], 7)) and reached[0] >= resumed_at
    assert metrics["mission"]["items_sent"] == 0 and metrics["mission"]["source"] == "autopilot"
    # the vehicle's own account: each item reached once, in order
    reached_on_board = tlog_messages(record, ["MISSION_ITEM_REACHED"])
    assert [m.seq for m in reached_on_board] == [1, 2, 3, 4, 5, 6]
    # and the second companion changed nothing: no upload, no arming, no start
    sent = [m for m in tlog_messages(out / "run.tlog", ["MISSION_COUNT", "COMMAND_LONG",
                                                        "MISSION_REQUEST_LIST"])
            if m.get_srcSystem() == 255]
    assert {m.get_type() for m in sent if m.get_type() != "COMMAND_LONG"} == {
        "MISSION_REQUEST_LIST"}  # a download (perhaps asked twice), no MISSION_COUNT
    assert not [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command in (
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_MISSION_START,
        mavlink.MAV_CMD_DO_SET_MODE)]
    assert 'event=phase phase="resumed at item' in err


def test_same_mission_compares_the_flight_not_the_home_row(tmp_path: Path) -> None:
    from companion.jobs.mission import same_mission
    from mission_io.files import read_mission

    mission = read_mission(write_square_mission(tmp_path / "a.waypoints")).to_ardupilot()
    moved_home = Mission(tuple([dataclasses.replace(mission.items[0], x=1.0),
                                *mission.items[1:]]), mission.mission_type, True)
    assert same_mission(mission, moved_home)  # ArduPilot rewrites its home row
    other = read_mission(write_square_mission(tmp_path / "b.waypoints", side_m=61.0))
    assert not same_mission(mission, other.to_ardupilot())
    shorter = Mission(mission.items[:-1], mission.mission_type, True)
    assert not same_mission(mission, shorter)
