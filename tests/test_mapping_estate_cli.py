"""`companion map build --tile-m M [--scheduler ADDRESS] [--workers N]` as a user runs it:
a local cluster of worker processes, an external scheduler, one-line errors (exit 2 for bad
options, exit 1 for a scheduler that does not answer) and nothing written on failure."""

from __future__ import annotations

import json
import logging
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from distributed import LocalCluster

from companion.cli import main

GRID = ["--parcel", "grid", "--rows", "5", "--length", "16", "--density", "100"]


@pytest.fixture(scope="module")
def small_laz(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "small.laz"
    assert main(["map", "synth", "--out", str(out), *GRID, "--seed", "3"]) == 0
    return out


@pytest.fixture
def refusing_port() -> Iterator[int]:
    """A loopback TCP port that is bound but not listening: connections are refused."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    try:
        yield int(sock.getsockname()[1])
    finally:
        sock.close()


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_a_tiled_build_on_local_worker_processes(small_laz: Path, tmp_path: Path) -> None:
    out = tmp_path / "map"
    proc = subprocess.run([sys.executable, "-m", "companion", "map", "build", str(small_laz),
                           "--out", str(out), "--tile-m", "20", "--workers", "2",
                           "--no-pictures"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "5 rows" in proc.stdout and "2 workers" in proc.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["rows_detected"] == 5
    workers = report["workers"]
    assert workers["processes"] is True and workers["count"] == 2
    pids = {w["pid"] for w in workers["per_worker"].values()}
    assert len(pids) == 2  # each worker its own process, with its own peak memory
    for w in workers["per_worker"].values():
        assert w["peak_rss_mb"] >= w["rss_at_start_mb"] > 0.0
    assert len(list((out / "meshes").glob("row_*.ply"))) == 5
    assert not (out / ".tiles").exists()


def test_a_tiled_build_on_a_running_scheduler(small_laz: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        address = cluster.scheduler_address
        out = tmp_path / "map"
        code = main(["map", "build", str(small_laz), "--out", str(out), "--tile-m", "20",
                     "--scheduler", address, "--workers", "1", "--no-pictures"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "5 rows" in captured.out and "1 workers" in captured.out
    report = json.loads((out / "report.json").read_text())
    assert report["workers"]["scheduler"] == address
    assert report["rows_detected"] == 5


@pytest.mark.parametrize(("value", "says"), [
    ("0", "--tile-m must be a positive number"),
    ("-30", "--tile-m must be a positive number"),
    ("nan", "--tile-m must be a positive number"),
    ("inf", "--tile-m must be a positive number"),
    ("10", "must be larger than the tiles' overlap"),
])
def test_a_bad_tile_size_is_one_line_and_exit_2(small_laz: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str],
                                                value: str, says: str) -> None:
    out = tmp_path / "map"
    assert main(["map", "build", str(small_laz), "--out", str(out), f"--tile-m={value}"]) == 2
    assert says in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_a_tile_size_that_is_no_number_is_one_line_and_exit_2(
        small_laz: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as raised:
        main(["map", "build", str(small_laz), "--out", str(tmp_path / "map"),
              "--tile-m", "thirty"])
    assert raised.value.code == 2
    assert "argument --tile-m: invalid float value" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize(("extra", "says"), [
    (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler needs --tile-m"),
    (["--workers", "2"], "--workers needs --tile-m"),
    (["--tile-m", "40", "--stream"], "--stream and --tile-m exclude each other"),
    (["--tile-m", "40", "--workers", "0"], "--workers must be >= 1"),
    (["--tile-m", "40", "--overlap-m", "3"], "must be wider than a row spacing"),
    (["--tile-m", "40", "--scheduler", "tcp://127.0.0.1:notaport"], "--scheduler"),
    (["--tile-m", "40", "--scheduler", "carrier-pigeon://loft:1"], "unknown address scheme"),
])
def test_bad_tiling_options_are_one_line_and_exit_2(small_laz: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str],
                                                    extra: list[str], says: str) -> None:
    out = tmp_path / "map"
    assert main(["map", "build", str(small_laz), "--out", str(out), *extra]) == 2
    assert says in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_an_unreachable_scheduler_is_one_line_and_exit_1(
        small_laz: Path, tmp_path: Path, refusing_port: int,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "map"
    address = f"tcp://127.0.0.1:{refusing_port}"
    started = time.monotonic()
    code = main(["map", "build", str(small_laz), "--out", str(out), "--tile-m", "40",
                 "--scheduler", address, "--scheduler-timeout", "1"])
    elapsed = time.monotonic() - started
    assert code == 1
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"companion map: scheduler {address}: no Dask scheduler answers "
                           "within 1 s")
    assert elapsed < 30.0
    assert not out.exists()


def test_a_missing_cloud_is_exit_2_before_any_cluster(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    out = tmp_path / "map"
    assert main(["map", "build", str(tmp_path / "none.laz"), "--out", str(out),
                 "--tile-m", "40"]) == 2
    assert "none.laz: no such file" in _one_line(capsys.readouterr().err)
    assert not out.exists()


def _children(pid: int) -> set[int]:
    """The processes whose parent is `pid` (Linux /proc)."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_mid_build_stops_the_workers_and_removes_the_tiles(tmp_path: Path) -> None:
    """Stopped while its tasks spill tiles: exit 143 in one line, the worker processes
    gone, no spilled tile left behind (removed after the cluster is closed, so no task
    writes one after the removal)."""
    cloud = tmp_path / "dense.laz"
    assert main(["map", "synth", "--out", str(cloud), "--parcel", "grid", "--rows", "8",
                 "--length", "30", "--density", "600", "--seed", "3"]) == 0
    out = tmp_path / "map"
    proc = subprocess.Popen([sys.executable, "-m", "companion", "map", "build", str(cloud),
                             "--out", str(out), "--tile-m", "20", "--workers", "2",
                             "--no-pictures"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240.0
        while not (out / ".tiles" / "tiles").exists():  # the split tasks are spilling
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no tile spilled within 240 s"
            time.sleep(0.05)
        workers = _children(proc.pid)
        proc.terminate()
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + 15
    assert _one_line(err) == "companion map: stopped by SIGTERM"
    assert not (out / ".tiles").exists()
    assert workers  # the local cluster's worker processes (and its resource tracker)
    deadline = time.monotonic() + 30.0
    while any(Path(f"/proc/{pid}").exists() for pid in workers):
        assert time.monotonic() < deadline, "worker processes outlived the build"
        time.sleep(0.1)
