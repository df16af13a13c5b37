"""`companion demo`: its command line's errors (one line, exit 2, nothing started), and that
every process it starts is stopped — when a process fails, when the field phase's command is
missing, when the demo is stopped by SIGINT — with the exit status and metrics.json saying
what happened. The whole demo end to end is tests/test_demo_e2e.py."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

import companion.demo.phases as phases
from companion.cli import main
from companion.demo.cli import _run
from companion.demo.layout import OutLayout
from companion.demo.metrics import PhaseResult, field_phase
from companion.demo.procs import Supervisor
from companion.demo.progress import SIM_EPOCH_US, tlog_sim_s
from companion.demo.settings import DemoSettings
from companion.report.metrics import load_metrics

ROOT = Path(__file__).resolve().parent.parent


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is not running: /proc says Z (reaped children are gone altogether)
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


# ---------------------------------------------------------------------- the command line
@pytest.mark.parametrize(("args", "message"), [
    (["--phases", "survey,fly"], "--phases: unknown phase 'fly'"),
    (["--phases", "map,survey"], "the phases run in the order survey,map,field"),
    (["--phases", "survey,survey"], "names a phase twice"),
    (["--phases", ","], "--phases: name at least one of survey,map,field"),
    (["--phases", "map"], "the map needs the survey's recording"),
    (["--phases", "field"], "the field phase needs the map"),
    (["--cloud-density", "0"], "--cloud-density must be > 0"),
])
def test_bad_options_are_one_line_and_exit_2(args: list[str], message: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["demo", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("companion demo: ") and message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()  # nothing started, nothing written


def test_bad_out_is_one_line_and_exit_2(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert main(["demo", "--out", str(a_file)]) == 2
    assert "--out" in capsys.readouterr().err and a_file.read_text() == "x"
    assert main(["demo", "--out", str(a_file / "sub")]) == 2  # cannot be made
    err = capsys.readouterr().err
    assert err.startswith(f"companion demo: --out {a_file / 'sub'}: ") and err.count("\n") == 1


def test_a_phase_list_is_checked_before_anything_runs() -> None:
    with pytest.raises(ValueError, match="unknown phase"):
        DemoSettings(out=Path("x"), phases=("survey", "mapping"))


# ---------------------------------------------------------------------- the sim clock
def test_the_group_time_is_read_off_a_tlogs_tail(tmp_path: Path) -> None:
    tlog = tmp_path / "a.tlog"
    assert tlog_sim_s(tlog) is None  # not there yet
    packet = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(11)
    records = b"".join((SIM_EPOCH_US + t).to_bytes(8, "big") + packet
                       for t in (1_000_000, 2_500_000, 61_250_000))
    tlog.write_bytes(records + (SIM_EPOCH_US + 70_000_000).to_bytes(8, "big")[:5])  # torn
    assert tlog_sim_s(tlog) == pytest.approx(61.25)


# ---------------------------------------------------------------------- field.json
def test_field_json_is_folded_in_with_its_verdicts(tmp_path: Path) -> None:
    """`companion field`'s field.json (its contract: per-vehicle lanes, tracking errors,
    clearances, co-occupancy intervals, pass/fail) in metrics.json: numbers as information,
    each pass flag a bound, lists counted, its pictures shown."""
    layout = OutLayout(tmp_path)
    layout.field.mkdir()
    (layout.field / "field.json").write_text(json.dumps({
        "vehicles": {"rover": {"lanes_worked": 9, "cross_track_rms_m": 0.006, "pass": True},
                     "copter": {"lanes_worked": 6, "clearance_min_m": 1.2, "pass": False}},
        "cooccupancy": [], "pass": False}))
    (layout.field / "rover").mkdir()
    (layout.field / "rover" / "track.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    phase = field_phase(layout, PhaseResult("field", completed=True, wall_s=10.0,
                                            sim_s=40.0, cpu_s={"sitl-rover": 2.0}))
    values = {m.name: (m.value, m.passed) for m in phase.metrics}
    assert values["completed"] == (1.0, True)
    assert values["vehicles.rover.lanes_worked"] == (9.0, None)
    assert values["vehicles.rover.pass"] == (1.0, True)
    assert values["vehicles.copter.pass"] == (0.0, False)
    assert values["cooccupancy.count"] == (0.0, None)
    assert values["pass"] == (0.0, False)
    assert values["sim_to_wall"] == (4.0, None)
    assert values["cpu_s.sitl-rover"] == (2.0, None)
    assert not phase.passed
    assert [i.file for i in phase.images] == ["field/rover/track.png"]
    # no field.json after the command said it was done: the phase did not complete
    (layout.field / "field.json").unlink()
    assert not field_phase(layout, PhaseResult("field", completed=True)).passed


# ---------------------------------------------------------------------- processes
def test_the_supervisor_stops_every_child_even_one_that_ignores_sigterm(tmp_path: Path
                                                                        ) -> None:
    stubborn = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "print('listening on udpin:127.0.0.1:4242', flush=True); time.sleep(600)")

    async def scenario() -> tuple[list[int], list[int | None], tuple[str, str, int], float]:
        sup = Supervisor(tmp_path / "logs")
        try:
            calm = await sup.start("calm", [sys.executable, "-c", "import time; "
                                            "time.sleep(600)"])
            hard = await sup.start("stubborn", [sys.executable, "-c", stubborn])
            where = await hard.listening(60.0)
            pids = [calm.pid, hard.pid]
            assert all(_alive(pid) for pid in pids)
            start = time.monotonic()
        finally:
            await sup.close(grace_s=1.0)
        return pids, [c.status for c in sup.children], where, time.monotonic() - start

    pids, statuses, where, took_s = asyncio.run(scenario())
    assert where == ("udpin", "127.0.0.1", 4242)
    assert statuses == [-signal.SIGTERM, -signal.SIGKILL]  # the stubborn one was killed
    assert not any(_alive(pid) for pid in pids)
    assert took_s < 30.0
    assert "listening on" in (tmp_path / "logs" / "stubborn.log").read_text()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_supervisor_leaves_no_orphan(tmp_path: Path) -> None:
    """SIGKILL of the supervising process (nothing of it runs): the kernel stops its child."""
    script = (
        "import asyncio, sys\n"
        "from pathlib import Path\n"
        "from companion.demo.procs import Supervisor\n"
        "async def main():\n"
        f"    sup = Supervisor(Path({str(tmp_path)!r}))\n"
        "    child = await sup.start('sleeper', [sys.executable, '-c', "
        "'import time; print(\"listening on udpin:127.0.0.1:1\", flush=True); "
        "time.sleep(600)'])\n"
        "    await child.listening(60.0)\n"
        "    print(child.pid, flush=True)\n"
        "    await asyncio.sleep(600)\n"
        "asyncio.run(main())\n")
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        pid = int(parent.stdout.readline())
        assert _alive(pid)
        parent.kill()
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30.0
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(pid)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_a_process_that_exits_before_its_line_is_an_error(tmp_path: Path) -> None:
    async def scenario() -> str:
        sup = Supervisor(tmp_path / "logs")
        try:
            child = await sup.start("quitter", [sys.executable, "-c", "import sys; "
                                                "print('no port for you', file=sys.stderr);"
                                                " sys.exit(3)"])
            try:
                await child.listening(60.0)
            except phases.ProcessError as exc:
                return str(exc)
            return "no error"
        finally:
            await sup.close()

    message = asyncio.run(scenario())
    assert message == ("before saying what was expected: quitter exited with status 3 "
                       "(last output: no port for you)")


def _processes(out: Path) -> list[dict[str, Any]]:
    record: dict[str, Any] = json.loads((out / "demo.json").read_text())
    procs: list[dict[str, Any]] = record["processes"]
    return procs


def test_a_failing_companion_fails_its_phase_and_stops_everything(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The real clock group and plane SITL; the plane's companion replaced by one that
    fails at once: the survey fails naming it, the map is not run, no process is left."""
    real_py = phases._py

    def failing_companion(module: str, *args: str) -> list[str]:
        if module == "companion" and args[:1] == ("run",):
            return [sys.executable, "-c", "import sys; print('companion run: the autopilot "
                    "refused the mission', file=sys.stderr); sys.exit(1)"]
        return real_py(module, *args)

    monkeypatch.setattr(phases, "_py", failing_companion)
    out = tmp_path / "out"
    settings = DemoSettings(out=out, phases=("survey", "map"))
    demo, ended = asyncio.run(_run(settings))
    assert ended == ("survey: the plane's job failed: companion-plane exited with status 1 "
                     "(last output: companion run: the autopilot refused the mission)")
    assert [(r.name, r.completed) for r in demo.results] == [("survey", False)]
    names = [c.name for c in demo.sup.children]
    assert names == ["clock-group", "sitl-plane", "companion-plane"]
    assert all(c.status is not None for c in demo.sup.children)
    assert not any(_alive(c.pid) for c in demo.sup.children)
    assert demo.sup.children[1].status == 0  # the SITL stopped cleanly (SIGTERM)


def test_sigint_stops_every_process_and_says_so(tmp_path: Path) -> None:
    """In real time (--realtime: the port a ground station connects to is printed) the demo is
    stopped by SIGINT while the plane flies: every process is stopped, exit 1, and
    metrics.json and report.html say so."""
    out = tmp_path / "out"
    demo = subprocess.Popen([sys.executable, "-m", "companion", "demo", "--phases",
                             "survey,map", "--realtime", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log = out / "logs" / "companion-plane.log"
        deadline = time.monotonic() + 300.0
        while not (log.is_file() and "companion run: plane" in log.read_text()):
            assert demo.poll() is None, demo.communicate()
            assert time.monotonic() < deadline, "the plane's companion never connected"
            time.sleep(0.5)
        demo.send_signal(signal.SIGINT)
        stdout, stderr = demo.communicate(timeout=120)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    assert demo.returncode == 1, stderr
    assert "companion demo: SIGINT: stopping every process" in stderr
    assert re.search(r"^companion demo: plane \(system 1, ardupilot\): Mission Planner / "
                     r"QGroundControl: UDP client to 127\.0\.0\.1:\d+$", stderr, re.M), stderr
    assert "Traceback" not in stderr
    procs = _processes(out)
    assert [p["name"] for p in procs] == ["clock-group", "sitl-plane", "companion-plane"]
    assert all(p["status"] is not None for p in procs)
    assert not any(_alive(p["pid"]) for p in procs)
    metrics = load_metrics(out / "metrics.json")
    assert [(p.name, p.passed) for p in metrics.phases] == [("survey", False), ("map", False)]
    assert metrics.phases[0].summary == "stopped by SIGINT"
    assert "not run (stopped by SIGINT)" in metrics.phases[1].summary
    assert (out / "report.html").is_file()
    assert "survey: FAIL (completed" in stdout
