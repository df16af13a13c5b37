"""`companion run`: bad input is one line and exit 2 before anything connects; a copter's
mission flown end to end against the `sitl` command (two processes, lockstep), exit 0 with
run.tlog, telemetry.csv and metrics.json; twice with one seed, the same track bit for bit (in
the companion's telemetry and in the SITL's own recording); an autopilot that never answers,
exit 1 with the reason; the wrong vehicle, exit 2."""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from vehicle_support import ned_item

from companion.cli import main
from conftest import listening_port
from mission_io.mission import Mission, MissionItem
from mission_io.waypoints import write_waypoints
from sitl.autopilot import Autopilot, AutopilotSettings

ROOT = Path(__file__).resolve().parent.parent


def write_copter_mission(path: Path) -> Path:
    """Take-off to 10 m, two waypoints, land at home: near the SITL's default home."""
    ap = Autopilot(AutopilotSettings())
    home = MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT,
                       x=ap.home.lat_deg, y=ap.home.lon_deg, z=ap.home.alt_amsl_m)
    write_waypoints(Mission.from_items([
        home, ned_item(ap, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 10.0),
        ned_item(ap, mavlink.MAV_CMD_NAV_WAYPOINT, 25.0, 0.0, 10.0),
        ned_item(ap, mavlink.MAV_CMD_NAV_WAYPOINT, 25.0, 15.0, 12.0),
        ned_item(ap, mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0)], home_at_seq0=True), path)
    return path


@pytest.fixture
def mission_file(tmp_path: Path) -> Path:
    return write_copter_mission(tmp_path / "copter.waypoints")


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse
        status = int(exc.code or 0)
    err = capsys.readouterr().err
    return status, err


@pytest.mark.parametrize(("extra", "says"), [
    (["--vehicle", "plane", "--controller", "pid"],
     "--controller pid: the plane's job flies 'trmpc' (the tube MPC) or 'mpc'"),
    (["--vehicle", "plane", "--mission", "M"],
     "the mission has no DO_LAND_START: the companion hands the landing back"),
    (["--vehicle", "plane", "--terrain", "/nonexistent.tif"],
     "--terrain /nonexistent.tif: no such file (or 'parcel-f')"),
    (["--vehicle", "rover4ws"], "--vehicle rover4ws needs --map DIR"),
    (["--vehicle", "copter"], "--vehicle copter needs --mission FILE"),
    (["--vehicle", "copter", "--controller", "trmpc", "--mission", "M"],
     "--controller trmpc: the copter's job flies the autopilot's own mission"),
    (["--vehicle", "copter", "--mission", "/nonexistent/m.waypoints"],
     "/nonexistent/m.waypoints: cannot read"),
    (["--vehicle", "copter", "--mission", "M", "--map", "/nonexistent"],
     "--map /nonexistent: not a directory"),
    (["--vehicle", "copter", "--mission", "M", "--timeout", "-1"],
     "--timeout must be a number > 0"),
    (["--vehicle", "boat"], "argument --vehicle: invalid choice: 'boat'"),
])
def test_bad_input_is_one_line_and_exit_2(extra: list[str], says: str, mission_file: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["run", "--connect", "udpout:127.0.0.1:9", *extra]
    argv = [str(mission_file) if a == "M" else a for a in argv]
    status, err = run_main(argv, capsys)
    assert status == 2
    assert says in err and len(err.strip().splitlines()) == 1, err


def test_a_bad_mission_file_names_its_line(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t44.6\t7.9\t270\t1\n"
                   "1\t0\t3\t16\t0\t0\t0\t0\tnorth\t7.9\t10\t1\n")
    status, err = run_main(["run", "--vehicle", "copter", "--connect", "udpout:127.0.0.1:9",
                            "--mission", str(bad)], capsys)
    assert status == 2 and f"{bad}:3:" in err and len(err.strip().splitlines()) == 1


def test_a_bad_url_is_exit_2(mission_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, err = run_main(["run", "--vehicle", "copter", "--connect", "udpout:nowhere",
                            "--mission", str(mission_file)], capsys)
    assert status == 2 and "--connect: bad connection string 'udpout:nowhere'" in err


def test_no_autopilot_is_aborted_with_exit_1_and_metrics(
        mission_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))  # bound, never answers
        port = silent.getsockname()[1]
        status, err = run_main(["run", "--vehicle", "copter", "--connect",
                                f"udpout:127.0.0.1:{port}", "--mission", str(mission_file),
                                "--timeout", "0.5", "--out", str(tmp_path / "out")], capsys)
    assert status == 1
    assert err.strip() == ("companion run: aborted: no HEARTBEAT from any autopilot "
                           f"(component 1) within 0.5 s on udpout:127.0.0.1:{port}")
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["outcome"] == "aborted" and "no HEARTBEAT" in metrics["reason"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "metrics.json", "run.tlog", "telemetry.csv"]  # nothing half-written left


def companion_against_sitl(mission: Path, out: Path, autopilot: str, *, seed: int = 3,
                           vehicle: str = "copter", sitl_vehicle: str = "copter",
                           record: Path | None = None) -> tuple[int, str, str]:
    """`companion run` listening (port 0, read back from its output), the `sitl` command
    sending to it in lockstep; returns the companion's exit status, stdout and stderr."""
    companion = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--vehicle", vehicle, "--connect",
         "udpin:127.0.0.1:0", "--mission", str(mission), "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    sitl = None
    try:
        port = listening_port(companion)
        command = [sys.executable, "-m", "sitl", "--vehicle", sitl_vehicle, "--autopilot",
                   autopilot, "--connect", f"udpout:127.0.0.1:{port}", "--lockstep",
                   "--seed", str(seed), "--wind", "2,270", "--turbulence", "0.8"]
        if record is not None:
            command += ["--record", str(record)]
        sitl = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE)
        stdout, stderr = companion.communicate(timeout=240)
    finally:
        if companion.poll() is None:
            companion.kill()
        if sitl is not None:
            sitl.terminate()
            sitl.wait(timeout=30)
    return companion.returncode, stdout.decode(), stderr.decode()


def telemetry(out: Path) -> list[dict[str, str]]:
    with open(out / "telemetry.csv", newline="") as f:
        return list(csv.DictReader(f))


def sitl_track(tlog: Path, until_s: float) -> list[tuple[Any, ...]]:
    """The SITL's own record of its ODOMETRY up to `until_s` of vehicle time."""
    log = mavutil.mavlink_connection(str(tlog))
    track = []
    while (msg := log.recv_match(type="ODOMETRY")) is not None:
        if msg.time_usec / 1e6 <= until_s:
            track.append((msg.time_usec, msg.x, msg.y, msg.z, *msg.q, msg.vx, msg.vy, msg.vz))
    return track


def test_a_copter_mission_end_to_end_twice_identical(mission_file: Path,
                                                     tmp_path: Path) -> None:
    runs = []
    for n in (1, 2):
        out, record = tmp_path / f"out{n}", tmp_path / f"sitl{n}.tlog"
        status, stdout, stderr = companion_against_sitl(mission_file, out, "ardupilot",
                                                        record=record)
        assert status == 0, stderr
        assert "companion run: done: mission flown to its last item (4), landed and " \
               "disarmed" in stdout
        metrics = json.loads((out / "metrics.json").read_text())
        runs.append((out, record, metrics))
    out, record, metrics = runs[0]
    assert (metrics["outcome"], metrics["flavour"], metrics["system_id"]) == (
        "done", "ardupilot", 1)
    states = metrics["states"]
    # every state answered, all stamp-only; none superseded or lost
    assert states["received"] == states["answered"] == states["stamp_only"] > 1000
    assert metrics["misses"] == {"superseded": 0, "gaps": 0}
    assert metrics["mission"]["reached"] == [1, 2, 3, 4]
    assert [c["mode"] for c in metrics["mode_changes"]][-2:] == ["AUTO", "AUTO"]
    assert metrics["mode_changes"][-1]["armed"] is False
    rows = telemetry(out)
    assert len(rows) == states["received"]  # every state, to the last one heard
    assert max(-float(r["down_m"]) for r in rows) > 9.5  # up to the mission's 10-12 m
    assert rows[0]["armed"] == "0" and rows[len(rows) // 2]["armed"] == "1"
    assert abs(float(rows[-1]["down_m"])) < 0.2  # on the ground again
    assert math.hypot(float(rows[-1]["north_m"]), float(rows[-1]["east_m"])) < 3.0
    # the tlog holds both sides: the SITL's states and our stamp-only answers
    log = mavutil.mavlink_connection(str(out / "run.tlog"))
    answer = log.recv_match(type="SYSTEM_TIME", condition="SYSTEM_TIME.time_unix_usec == 0")
    assert answer is not None and answer.get_srcSystem() == 255
    # the same flight, bit for bit, to the same end: in our telemetry and in the SITL's own
    # recording (what follows the end depends on when each process was stopped)
    end_s = metrics["mission"]["ended_s"]
    assert runs[1][2]["mission"]["ended_s"] == end_s
    ours = [r for r in rows if float(r["time_s"]) <= end_s]
    assert [r for r in telemetry(runs[1][0]) if float(r["time_s"]) <= end_s] == ours
    first, second = sitl_track(record, end_s), sitl_track(runs[1][1], end_s)
    assert len(first) == len(ours) > 1000 and first == second


def test_a_px4_copter_mission_end_to_end(mission_file: Path, tmp_path: Path) -> None:
    status, _, stderr = companion_against_sitl(mission_file, tmp_path / "out", "px4")
    assert status == 0, stderr
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["flavour"] == "px4" and metrics["mission"]["mode"] == "AUTO.MISSION"
    assert metrics["mission"]["items_sent"] == 4  # PX4: no home item
    assert metrics["states"]["answered"] == metrics["states"]["received"]


def test_the_wrong_vehicle_is_exit_2(mission_file: Path, tmp_path: Path) -> None:
    status, _, stderr = companion_against_sitl(mission_file, tmp_path / "out", "ardupilot",
                                               sitl_vehicle="plane")
    assert status == 2
    assert stderr.strip().splitlines()[-1] == (
        "companion run: --vehicle copter: the autopilot at udpin:127.0.0.1:0 is a plane")


def test_sigterm_stops_it_with_its_outputs_in_place(mission_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    companion = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--vehicle", "copter", "--connect",
         "udpin:127.0.0.1:0", "--mission", str(mission_file), "--out", str(out),
         "--timeout", "60"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        listening_port(companion)  # up and waiting for an autopilot
        companion.send_signal(signal.SIGTERM)
        _, stderr = companion.communicate(timeout=30)
    finally:
        if companion.poll() is None:
            companion.kill()
    assert companion.returncode == 1
    assert stderr.decode().strip() == "companion run: aborted: stopped by SIGTERM"
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "run.tlog",
                                                     "telemetry.csv"]
    assert json.loads((out / "metrics.json").read_text())["reason"] == "stopped by SIGTERM"
