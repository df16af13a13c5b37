"""Processes for the daemon's tests: `sitl` and `companion run` as separate processes, lines
read from their pipes under a deadline, and what a `.tlog` recorded."""

from __future__ import annotations

import re
import selectors
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from vehicle_support import ned_item

from conftest import port_in_line
from mission_io.mission import Mission, MissionItem
from mission_io.waypoints import write_waypoints
from sitl.autopilot import Autopilot, AutopilotSettings

ROOT = Path(__file__).resolve().parent.parent


def write_square_mission(path: Path, side_m: float = 60.0) -> Path:
    """Take-off to 10 m, the corners of a square, back over home, land: long enough (4 x
    side_m of flight) to stop a companion in the middle of it and start another. (Over home
    first: the SITL's NAV_LAND flies a straight line down to its point, and touching down
    while still moving is a crash.)"""
    ap = Autopilot(AutopilotSettings())
    home = MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT,
                       x=ap.home.lat_deg, y=ap.home.lon_deg, z=ap.home.alt_amsl_m)
    items = [home, ned_item(ap, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 10.0)]
    items += [ned_item(ap, mavlink.MAV_CMD_NAV_WAYPOINT, n, e, 10.0)
              for n, e in ((side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0))]
    items.append(ned_item(ap, mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0))
    write_waypoints(Mission.from_items(items, home_at_seq0=True), path)
    return path


def read_line(stream: IO[str], timeout_s: float) -> str:
    """The next line of a text pipe; AssertionError if none comes within `timeout_s`."""
    with selectors.DefaultSelector() as selector:
        selector.register(stream, selectors.EVENT_READ)
        if not selector.select(timeout_s):
            raise AssertionError(f"no line within {timeout_s} s")
    return stream.readline()


def wait_for_line(stream: IO[str], matches: Callable[[str], bool], timeout_s: float
                  ) -> tuple[str, list[str]]:
    """Lines of `stream` up to the first that `matches` (returned with all seen)."""
    deadline = time.monotonic() + timeout_s
    seen: list[str] = []
    while True:
        remaining_s = deadline - time.monotonic()
        if remaining_s <= 0:
            raise AssertionError(f"no such line within {timeout_s} s; seen: {seen[-20:]}")
        line = read_line(stream, remaining_s)
        if not line:
            raise AssertionError(f"the stream ended; seen: {seen[-20:]}")
        seen.append(line)
        if matches(line):
            return line, seen


def start_sitl(*args: str) -> tuple[subprocess.Popen[str], int | None]:
    """`sitl ARGS`; with a listening --connect, the port it printed (else None)."""
    proc = subprocess.Popen([sys.executable, "-m", "sitl", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            bufsize=1)
    port = None
    if any(a.startswith("udpin:") for a in args):
        assert proc.stdout is not None
        port = port_in_line(read_line(proc.stdout, 60))
    return proc, port


def start_companion(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "companion", "run", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            bufsize=1)


def stop(proc: subprocess.Popen[str]) -> tuple[str, str]:
    """Stop a process as Ctrl-C does (kill it if it lingers); its remaining output."""
    if proc.poll() is None:
        proc.send_signal(2)
    try:
        return proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def item_of(line: str) -> int | None:
    """The mission item a status line shows (`item=N/M`), or None."""
    found = re.search(r" item=(\d+)", line)
    return int(found[1]) if found and "event=status" in line else None


def tlog_messages(path: Path, types: list[str]) -> list[Any]:
    log = mavutil.mavlink_connection(str(path))
    found = []
    while (msg := log.recv_match(type=types)) is not None:
        found.append(msg)
    return found
