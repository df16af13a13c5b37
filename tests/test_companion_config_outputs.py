"""The .tlog of every run: each of `companion run`'s jobs (the copter's mission and map jobs,
the plane's survey, the rover's route) leaves run.tlog and metrics.json in --out, with nothing
half-written, even when no autopilot ever answers (what a daemon that was started too early
leaves behind); the settings may come from a --config file."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from planning_maps import map_dir

from companion.cli import main


@pytest.fixture
def silent_port() -> Iterator[int]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))  # bound, never answers
        yield silent.getsockname()[1]


@pytest.mark.parametrize("job", ["copter-mission", "copter-map", "plane-survey",
                                 "rover-route"])
def test_every_job_leaves_its_tlog_and_metrics(job: str, silent_port: int, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    vehicle, extra = {
        "copter-mission": ("copter", 'mission = "autopilot"\n'),
        "copter-map": ("copter", f'map = "{map_dir("angle_37")}"\n'),
        "plane-survey": ("plane", 'mission = "autopilot"\n'),
        "rover-route": ("rover4ws", f'map = "{map_dir("angle_37")}"\n'),
    }[job]
    out = tmp_path / "out"
    config = tmp_path / "daemon.toml"
    config.write_text(f'vehicle = "{vehicle}"\nconnect = "udpout:127.0.0.1:{silent_port}"\n'
                      f'timeout_s = 0.5\nout = "{out}"\n{extra}')
    status = main(["run", "--config", str(config)])
    err = capsys.readouterr().err
    assert status == 1, err
    assert err.strip().endswith("within 0.5 s on udpout:127.0.0.1:" + str(silent_port))
    names = sorted(p.name for p in out.iterdir())
    assert "run.tlog" in names and "metrics.json" in names
    assert not [n for n in names if n.startswith(".")]  # nothing half-written left
    assert (out / "run.tlog").stat().st_size > 0  # our own heartbeats, at least
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["outcome"] == "aborted" and "no HEARTBEAT" in metrics["reason"]
