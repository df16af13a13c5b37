"""`sitl` as a user runs it: a separate process, one line saying what it is (with the port it
is really bound to), a real MAVLink peer on the other end, Ctrl-C stops it cleanly, bad
arguments and a port in use are one line and exit 2, a bug is exit 3 with its traceback."""

from __future__ import annotations

import asyncio
import contextlib
import io
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import port_in_line
from mission_io.link import LinkSettings, open_link
from sitl.cli import main, parse_args, settings_from_args


def sitl(*args: str, code: str | None = None) -> subprocess.Popen[str]:
    start = ["-c", code] if code is not None else ["-m", "sitl"]
    return subprocess.Popen([sys.executable, *start, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


async def first_line(proc: subprocess.Popen[str]) -> str:
    assert proc.stdout is not None
    return await asyncio.to_thread(proc.stdout.readline)


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


async def test_runs_speaks_mavlink_and_stops_on_ctrl_c() -> None:
    async with open_link("udpin:127.0.0.1:0", LinkSettings()) as link:
        assert link.local_address is not None
        port = link.local_address[1]
        proc = sitl("--vehicle", "copter", "--autopilot", "px4", "--connect",
                    f"udpout:127.0.0.1:{port}", "--sysid", "3", "--speedup", "2")
        try:
            line = await first_line(proc)
            assert line.strip() == (f"sitl: copter as px4, system 3, connecting "
                                    f"udpout:127.0.0.1:{port} (speed-up 2)")
            hb = await link.wait_message(["HEARTBEAT"], source=(3, 1), timeout_s=10)
            assert hb.type == mavlink.MAV_TYPE_QUADROTOR
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
            position = await link.wait_message(["GLOBAL_POSITION_INT"], source=(3, 1),
                                               timeout_s=10)
            assert position.relative_alt == 0
            proc.send_signal(signal.SIGINT)
            out, err = await asyncio.to_thread(proc.communicate, timeout=15)
        finally:
            stop(proc)
    assert proc.returncode == 0, err
    assert "stopped after" in out and "Traceback" not in err


async def test_listens_with_udpin_answers_and_records(tmp_path: Path) -> None:
    tlog = tmp_path / "run.tlog"
    proc = sitl("--vehicle", "plane", "--autopilot", "ardupilot", "--connect",
                "udpin:127.0.0.1:0", "--home", "44.6153,7.9253,280", "--lockstep",
                "--record", str(tlog))
    try:
        line = await first_line(proc)
        port = port_in_line(line)  # port 0 asked for: the line names the one the OS chose
        assert line.strip() == (f"sitl: plane as ardupilot, system 1, listening on "
                                f"udpin:127.0.0.1:{port} (lockstep)")
        async with open_link(f"udpout:127.0.0.1:{port}", LinkSettings()) as link:
            hb = await link.wait_message(["HEARTBEAT"], source=(1, 1), timeout_s=10)
            assert hb.type == mavlink.MAV_TYPE_FIXED_WING
            link.send(mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
            version = await link.wait_message(["AUTOPILOT_VERSION"], timeout_s=10)
            assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        proc.send_signal(signal.SIGTERM)
        await asyncio.to_thread(proc.communicate, timeout=15)
    finally:
        stop(proc)
    assert proc.returncode == 0
    # the .tlog as MAVExplorer reads it (pymavlink's file reader)
    log = mavutil.mavlink_connection(str(tlog))
    seen = set()
    while (msg := log.recv_match()) is not None:
        seen.add(msg.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "AUTOPILOT_VERSION", "GLOBAL_POSITION_INT"} <= seen


@pytest.mark.parametrize(("args", "words"), [
    (["--vehicle", "boat", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:1"], "boat"),
    (["--vehicle", "plane", "--autopilot", "px4"], "--connect"),
    (["--vehicle", "plane", "--autopilot", "px4", "--connect", "bogus"], "bogus"),
    (["--vehicle", "plane", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:1",
      "--home", "95,7"], "--home"),
    (["--vehicle", "plane", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:1",
      "--speedup", "0"], "--speedup"),
    (["--vehicle", "plane", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:1",
      "--speedup", "2", "--lockstep"], "--lockstep"),
    (["--vehicle", "plane", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:1",
      "--terrain", "/nonexistent/dem.tif"], "dem.tif"),
    (["--vehicle", "plane", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:1",
      "--wind", "5"], "--wind"),
    (["--vehicle", "plane", "--autopilot", "px4", "--connect", "udpout:127.0.0.1:1",
      "--param", "NOT_A_PARAM=1"], "NOT_A_PARAM"),
    (["--vehicle", "copter", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:1",
      "--sysid", "300"], "sysid"),
    (["--vehicle", "rover4ws", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:1",
      "--spin-ms", "2"], "--spin-ms needs --lockstep"),
    (["--vehicle", "rover4ws", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:1",
      "--terrain", "parcel-f", "--home", "-35.36,149.16"],
     "home -35.360000, 149.160000 has no height in parcel-f: it covers lat 44.6"),
    (["--vehicle", "rover4ws", "--autopilot", "ardupilot", "--connect", "udpout:127.0.0.1:1",
      "--lockstep", "--spin-ms", "-1"], "--spin-ms"),
])
def test_bad_arguments_are_one_line_and_exit_2(args: list[str], words: str) -> None:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(args)
    assert status == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl: error: ") and words in lines[0]


def test_southern_western_homes_and_negative_wind_are_values() -> None:
    args = parse_args(["--vehicle", "plane", "--autopilot", "ardupilot", "--connect",
                       "udpout:127.0.0.1:14550", "--home", "-35.36,-149.16", "--wind", "-5,30"])
    settings = settings_from_args(args)
    assert (settings.home_lat_deg, settings.home_lon_deg) == (-35.36, -149.16)
    assert settings.wind is not None
    # a negative speed blows the other way
    assert (settings.wind.speed_m_s, settings.wind.from_deg) == (5.0, 210.0)
    west = settings_from_args(parse_args(["--vehicle", "plane", "--autopilot", "px4",
                                          "--connect", "udpout:127.0.0.1:14550",
                                          "--wind", "4,-90"]))
    assert west.wind is not None and west.wind.from_deg == 270.0


def test_a_port_in_use_is_one_line_and_exit_2() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            status = main(["--vehicle", "copter", "--autopilot", "px4", "--connect",
                           f"udpin:127.0.0.1:{port}"])
    assert status == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl: error: ")
    assert f"127.0.0.1:{port}" in lines[0] and "in use" in lines[0]


# a SITL whose TIMESYNC handler has a bug (injected before the CLI starts)
BROKEN_SITL = """
import sys
from sitl.autopilot import core

def broken(ap, msg, wall_s):
    raise RuntimeError("injected handler bug")

core._HANDLERS["TIMESYNC"] = broken
from sitl.cli import main
sys.exit(main(sys.argv[1:]))
"""


async def test_a_bug_in_a_handler_is_exit_3_with_the_traceback() -> None:
    proc = sitl("--vehicle", "rover4ws", "--autopilot", "ardupilot", "--connect",
                "udpin:127.0.0.1:0", code=BROKEN_SITL)
    try:
        port = port_in_line(await first_line(proc))
        async with open_link(f"udpout:127.0.0.1:{port}", LinkSettings()) as link:
            await link.wait_heartbeat((1, 1), timeout_s=10)
            link.send(mavlink.MAVLink_timesync_message(0, 1))
            out, err = await asyncio.to_thread(proc.communicate, timeout=15)
    finally:
        stop(proc)
    assert proc.returncode == 3
    lines = err.splitlines()
    assert lines[0] == "sitl: internal error: RuntimeError: injected handler bug"
    assert "Traceback" in err and "in broken" in err  # the handler's own frame is shown
    assert "stopped after" not in out
