"""One scenario's task (`companion.campaign.runner.run_scenario`) against stand-ins for `sitl`
and `companion run` (a fake interpreter that plays both by their contracts: the companion
prints its `listening on` line, the SITL records a .tlog, stays up until stopped and exits 1
when it sent a CRASH): a crash is recorded as `crashed` with the SITL's own CRASH text and
judged on the recording; a companion that refuses its arguments is an `error` with its last
line; either way result.json is written and no process is left."""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import pytest

from companion.campaign.runner import RESULT_NAME, Task, run_scenario
from companion.campaign.spec import Scenario

TESTS = Path(__file__).resolve().parent

FAKE = """\
#!{python}
import json, os, signal, sys, time
from pathlib import Path

sys.path.insert(0, {tests!r})
args = sys.argv[1:]
if args[:2] == ["-m", "sitl"]:
    from test_campaign_track import _record

    stopped = []
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(1))
    record = Path(args[args.index("--record") + 1])
    _record(record.with_suffix(".part"), offset_m=0.0, above_m=0.0, airspeed_m_s=12.0,
            crash=True)
    os.replace(record.with_suffix(".part"), record)
    print("CRASH: touched terrain", file=sys.stderr, flush=True)
    while not stopped:
        time.sleep(0.05)
    sys.exit(1)  # as sitl: 1 when it sent a CRASH
if args[:3] == ["-m", "companion", "run"]:
    if {refuse!r}:
        print("companion run: --vehicle copter needs --mission FILE", file=sys.stderr)
        sys.exit(2)
    print("companion run: listening on udpin:127.0.0.1:45678", flush=True)
    out = Path(args[args.index("--out") + 1])
    deadline = time.monotonic() + 60
    while not (out.parent / "run.tlog").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps({{"outcome": "aborted",
                                                  "reason": "the vehicle crashed"}}))
    print("companion run: aborted: the vehicle crashed", file=sys.stderr)
    sys.exit(1)
sys.exit(f"fake interpreter: unexpected {{args}}")
"""


def fake_task(tmp_path: Path, *, refuse: bool) -> Task:
    python = tmp_path / "fake-python"
    python.write_text(FAKE.format(python=sys.executable, tests=str(TESTS), refuse=refuse))
    python.chmod(python.stat().st_mode | stat.S_IXUSR)
    mission = tmp_path / "m.waypoints"
    mission.write_text("QGC WPL 110\n")
    scenario = Scenario("copter", "autopilot", mission=str(mission), seed=3)
    return Task(key="k" * 16, scenario=scenario, campaign_dir=str(tmp_path / "campaign"),
                mission=str(mission), home=None, companion_args=("--mission", str(mission)),
                planned_photos=None, deadline_s=120.0, max_time_s=600.0, python=str(python))


def no_process_of(folder: Path) -> bool:
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            except OSError:
                continue
            if str(folder).encode() in cmdline:
                return False
    return True


def test_a_crash_is_recorded_as_crashed_with_the_sitls_text(tmp_path: Path) -> None:
    task = fake_task(tmp_path, refuse=False)
    result = run_scenario(task)
    assert result["outcome"] == "crashed"
    assert result["reason"] == "CRASH: touched terrain"
    assert result["exit"] == {"sitl": 1, "companion": 1}
    # judged on the SITL's recording: the CRASH and the lane flown on its line
    assert result["metrics"]["crashed"] is True
    assert result["metrics"]["cross_track_rms_m"] == pytest.approx(0.0, abs=0.01)
    assert result["companion"] == {"outcome": "aborted", "reason": "the vehicle crashed"}
    assert json.loads((task.folder / RESULT_NAME).read_text()) == result
    assert result["paths"]["sitl_tlog"] == f"scenarios/{task.key}/run.tlog"
    assert no_process_of(tmp_path)


def test_a_companion_that_refuses_its_arguments_is_an_error_with_its_line(
        tmp_path: Path) -> None:
    task = fake_task(tmp_path, refuse=True)
    result = run_scenario(task)
    assert result["outcome"] == "error"
    assert result["reason"] == ("companion run printed no 'listening on' line (exited with "
                                "status 2: companion run: --vehicle copter needs --mission "
                                "FILE)")
    assert result["metrics"] is None and not (task.folder / "run.tlog").exists()
    assert json.loads((task.folder / RESULT_NAME).read_text()) == result
    assert no_process_of(tmp_path)
