"""Three `sitl` processes (plane, rover, copter; each its own sysid) in one clock group
(`sitl clock-group` + `sitl --clock-group`), as the cooperative demo runs them.

Two runs, same seeds, started a second apart each (which, without the group, would put their
clocks several simulated seconds apart at --speedup 4):

- run 1: all three to the end. Live, as a ground station receives them, the three vehicles'
  simulated times never drift apart by more than one telemetry period + one quantum; in their
  .tlogs every record of an instant carries that instant's simulated Unix time
  (SYSTEM_TIME.time_unix_usec), the same on every vehicle.
- run 2: the copter is killed (SIGKILL) mid-run. The coordinator drops it after its member
  timeout and the plane and the rover go on; they stop cleanly (exit 0).
- determinism: each vehicle's tlog of run 2 is the same, record for record and stamp for stamp,
  as run 1's over the simulated span both runs cover (HEARTBEATs aside: the link sends those on
  a wall-clock timer, and so they also shift the frames' sequence numbers).
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from pymavlink import mavutil

from conftest import port_in_line
from mission_io.link import LinkSettings, open_link
from mission_io.protocol.common import Message

VEHICLES = (("plane", 1), ("rover4ws", 2), ("copter", 3))
SPEEDUP = 4.0
STAGGER_S = 1.0
MEMBER_TIMEOUT_S = 2.0
UNIX_BOOT_US = 1_767_225_600_000_000  # AutopilotSettings.unix_boot_s
#: GLOBAL_POSITION_INT's default period (10 Hz) + the quantum, + slack for the ground station
MAX_SKEW_MS = 100 + 10 + 100
RUN_SIM_MS = 12_000  # simulated time every live vehicle reaches before the run is stopped
KILL_AT_MS = 5_000
STARTUP_S = 180.0  # the machine is shared: a cold start (imports, the plane's trim) is slow


@dataclass
class GroupRun:
    coordinator: str
    tlogs: dict[int, Path]
    arrivals: list[tuple[int, int]]  # (sysid, time_boot_ms) in order of arrival
    codes: dict[int, int]


def _spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "sitl", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


async def _run_group(out: Path, kill: int | None) -> GroupRun:
    coordinator = _spawn("clock-group", "--members", "3", "--listen", "127.0.0.1:0",
                         "--member-timeout-s", f"{MEMBER_TIMEOUT_S:g}")
    members: dict[int, subprocess.Popen[str]] = {}
    arrivals: list[tuple[int, int]] = []
    latest: dict[int, int] = {}

    def on_position(msg: Message) -> None:
        sysid = msg.get_srcSystem()
        arrivals.append((sysid, msg.time_boot_ms))
        latest[sysid] = msg.time_boot_ms

    async def until(condition: str, test: object) -> None:
        deadline = time.monotonic() + STARTUP_S
        while not test():  # type: ignore[operator]
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {condition}; seen {latest}")
            await asyncio.sleep(0.2)

    try:
        assert coordinator.stdout is not None
        line = await asyncio.wait_for(asyncio.to_thread(coordinator.stdout.readline), STARTUP_S)
        group_port = port_in_line(line)
        async with open_link("udpin:127.0.0.1:0", LinkSettings(heartbeat_rate_hz=0)) as link:
            assert link.local_address is not None
            with link.listen(["GLOBAL_POSITION_INT"], on_position):
                for vehicle, sysid in VEHICLES:
                    members[sysid] = _spawn(
                        "--vehicle", vehicle, "--autopilot", "ardupilot", "--sysid", str(sysid),
                        "--connect", f"udpout:127.0.0.1:{link.local_address[1]}",
                        "--speedup", f"{SPEEDUP:g}", "--seed", str(10 + sysid),
                        "--clock-group", f"127.0.0.1:{group_port}",
                        "--record", str(out / f"{vehicle}.tlog"))
                    await asyncio.sleep(STAGGER_S)
                if kill is not None:
                    await until(f"{KILL_AT_MS} ms", lambda: latest.get(kill, 0) >= KILL_AT_MS)
                    members[kill].kill()
                live = [s for _, s in VEHICLES if s != kill]
                await until(f"{RUN_SIM_MS} ms",
                            lambda: all(latest.get(s, 0) >= RUN_SIM_MS for s in live))
                for sysid in live:
                    members[sysid].send_signal(signal.SIGINT)
                codes = {}
                for sysid, proc in members.items():
                    await asyncio.to_thread(proc.communicate, timeout=30)
                    codes[sysid] = proc.returncode
        text, _ = await asyncio.to_thread(coordinator.communicate, timeout=30)
    finally:
        for proc in [coordinator, *members.values()]:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return GroupRun(line + text, {s: out / f"{v}.tlog" for v, s in VEHICLES}, arrivals, codes)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[GroupRun, GroupRun]:
    first, second = tmp_path_factory.mktemp("run1"), tmp_path_factory.mktemp("run2")
    return asyncio.run(_run_group(first, kill=None)), asyncio.run(_run_group(second, kill=3))


def records(path: Path, sysid: int) -> list[tuple[int, bytes]]:
    """(stamp us, message bytes) of every record the vehicle sent, HEARTBEATs aside. The
    frame's sequence number and CRC are left out: the HEARTBEATs in between advance it."""
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := log.recv_match()) is not None:
        if msg.get_srcSystem() == sysid and msg.get_type() not in ("HEARTBEAT", "BAD_DATA"):
            frame = bytes(msg.get_msgbuf())
            out.append((round(msg._timestamp * 1e6), frame[:4] + frame[5:-2]))
    return out


def stamped(path: Path, sysid: int, kind: str) -> list[tuple[int, Message]]:
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := log.recv_match(type=kind)) is not None:
        if msg.get_srcSystem() == sysid:
            out.append((round(msg._timestamp * 1e6), msg))
    return out


def test_the_vehicles_step_together_as_a_ground_station_sees_them(
        runs: tuple[GroupRun, GroupRun]) -> None:
    run, _ = runs
    assert run.codes == {1: 0, 2: 0, 3: 0}, run.coordinator
    assert "started with 3 members" in run.coordinator
    latest: dict[int, int] = {}
    worst = 0
    for sysid, t_ms in run.arrivals:
        latest[sysid] = t_ms
        if len(latest) == 3:
            worst = max(worst, max(t_ms - other for other in latest.values()))
    assert len(latest) == 3 and min(latest.values()) >= RUN_SIM_MS
    # started a second of wall time apart at 4x, alone they would be ~4 s of simulation apart
    assert worst <= MAX_SKEW_MS


def test_every_tlog_is_stamped_with_the_one_simulated_time(
        runs: tuple[GroupRun, GroupRun]) -> None:
    run, _ = runs
    times: dict[int, list[int]] = {}
    for sysid, path in run.tlogs.items():
        positions = stamped(path, sysid, "GLOBAL_POSITION_INT")
        assert positions and all(stamp == UNIX_BOOT_US + m.time_boot_ms * 1000
                                 for stamp, m in positions)
        clocks = stamped(path, sysid, "SYSTEM_TIME")
        assert clocks and all(stamp == m.time_unix_usec for stamp, m in clocks)
        times[sysid] = [m.time_boot_ms for _, m in positions]
    # the same instants on all three (each stopped at its own moment: compare the common span)
    end = min(t[-1] for t in times.values())
    spans = [[t for t in ts if t <= end] for ts in times.values()]
    assert spans[0] == spans[1] == spans[2] and spans[0][-1] >= RUN_SIM_MS


def test_a_member_killed_mid_run_is_dropped_and_the_others_go_on(
        runs: tuple[GroupRun, GroupRun]) -> None:
    _, run = runs
    assert "dropped member 3 (copter): no progress" in run.coordinator, run.coordinator
    assert run.codes[1] == 0 and run.codes[2] == 0 and run.codes[3] == -signal.SIGKILL
    last = {s: t for s, t in run.arrivals}
    assert last[3] < RUN_SIM_MS and min(last[1], last[2]) >= RUN_SIM_MS


def test_same_seeds_same_tlogs(runs: tuple[GroupRun, GroupRun]) -> None:
    first, second = runs
    for sysid, path in first.tlogs.items():
        a, b = records(path, sysid), records(second.tlogs[sysid], sysid)
        end = min(a[-1][0], b[-1][0]) - 200_000  # the last steps before SIGINT may differ
        a = [r for r in a if r[0] <= end]
        b = [r for r in b if r[0] <= end]
        assert len(a) > 100 and a == b, f"system {sysid}"
