"""`companion campaign` end to end on a Dask LocalCluster (2 workers): four copter missions
(wind x seed) as four tasks, each its own lockstep SITL and `companion run` (the pair this
build's `companion run` flies; the plane's, rover's and quadrotor's offboard jobs are checked
in test_campaign_spec.py); every row judged on the SITL's own recording; results.parquet,
plots, the progress bar; a rerun of the same spec and folder skips what is done (and reruns
only a scenario whose result is gone, to the same row); the same spec in another folder gives
the same table; a scenario whose SITL is killed is reported as an error (and rerun by a
resume), not lost; one past its deadline has its processes killed and is reported as a
timeout; a lossy scenario runs through the relay and flies its mission."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from pymavlink import mavutil
from test_companion_run import write_copter_mission

from companion.campaign.driver import CampaignReport, run_campaign
from companion.campaign.results import WALL_CLOCK_COLUMNS
from companion.campaign.spec import iter_keys, load_spec
from companion.cli import main

ROOT = Path(__file__).resolve().parent.parent

SPEC = """\
[campaign]
name = "ci"
deadline_s = 900

[fixed]
controller = "autopilot"
wind_dir_deg = 270.0
turbulence_m_s = 0.8

[grid]
wind_m_s = [0.0, 2.0]
seed = [1, 2]

[zip]
vehicle = ["copter"]
mission = ["copter.waypoints"]
"""


def write_spec(folder: Path, text: str = SPEC) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    write_copter_mission(folder / "copter.waypoints")
    path = folder / "spec.toml"
    path.write_text(text)
    return path


def machine_free(table: pa.Table) -> pa.Table:
    return table.drop_columns(list(WALL_CLOCK_COLUMNS))


def odometry_count(tlog: Path) -> int:
    log = mavutil.mavlink_connection(str(tlog))
    n = 0
    while log.recv_match(type="ODOMETRY") is not None:
        n += 1
    return n


def processes_with(text: str) -> list[int]:
    """Pids whose command line contains `text` (this test's own temporary paths)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if text.encode() in cmdline:
            pids.append(int(entry))
    return pids


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path,
                                                                         CampaignReport]]:
    folder = tmp_path_factory.mktemp("campaign")
    spec = write_spec(folder / "spec")
    out = folder / "out"
    report = run_campaign(spec, out, workers=2)
    yield spec, out, report


def test_every_scenario_is_a_row_judged_on_the_sitl_recording(
        campaign: tuple[Path, Path, CampaignReport]) -> None:
    _, out, report = campaign
    rows = report.table.to_pylist()
    assert (report.ran, report.skipped) == (4, 0)
    assert [(r["vehicle"], r["wind_m_s"], r["seed"]) for r in rows] == [
        ("copter", 0.0, 1), ("copter", 0.0, 2), ("copter", 2.0, 1), ("copter", 2.0, 2)]
    for r in rows:
        assert r["outcome"] == "done", r["reason"]
        assert r["crashed"] is False and r["legs_flown"] == r["legs"] >= 1
        tlog = out / r["sitl_tlog"]
        assert odometry_count(tlog) > 1000  # the SITL's own record of the flight
        assert (out / r["companion_out"] / "metrics.json").is_file()
        # lockstep: every state the SITL published was answered
        assert r["states_missed"] == 0
        # on its lines and heights (issue 8's bound: cross-track RMS < 5 m)
        assert r["cross_track_rms_m"] < 5.0 and r["height_fraction_max"] < 0.2
        oks = [r[f"ok_{b}"] for b in ("height_fraction", "airspeed_fraction", "course_deg",
                                      "roll_deg", "cross_track_rms_m", "throttle_deviation",
                                      "lane_gap_fraction", "photos_missing_fraction",
                                      "touchdown_m")]
        assert r["passed"] == (False not in oks)
        assert r["failed_bounds"] == ",".join(
            b for b, ok in zip(("height_fraction", "airspeed_fraction", "course_deg",
                                "roll_deg", "cross_track_rms_m", "throttle_deviation",
                                "lane_gap_fraction", "photos_missing_fraction",
                                "touchdown_m"), oks, strict=True) if ok is False)
    for r in rows:
        assert r["touchdown_m"] < 3.0 and r["lanes"] is None
        # the fixed wing's bounds and the lanes' do not apply to a copter's mission
        assert r["ok_course_deg"] is None and r["ok_lane_gap_fraction"] is None
        assert r["items_reached"] == r["items"] - 1  # all but the home row
    # the wind moved the copters: the calm flights and the windy ones differ
    calm, windy = rows[0], rows[2]
    assert calm["cross_track_max_m"] != windy["cross_track_max_m"]


def test_the_table_the_parquet_and_the_plots(campaign: tuple[Path, Path, CampaignReport]
                                             ) -> None:
    _, out, report = campaign
    assert pq.read_table(out / "results.parquet").equals(report.table)
    assert report.plots == ("constraints_vs_wind.png",)
    assert (out / "plots" / "constraints_vs_wind.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "4 scenarios:" in report.summary and "4 done" in report.summary


def test_a_rerun_skips_what_is_done(campaign: tuple[Path, Path, CampaignReport],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    spec, out, report = campaign
    results = sorted((out / "scenarios").glob("*/result.json"))
    stamps = [p.stat().st_mtime_ns for p in results]
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2"]) == 0
    captured = capsys.readouterr()
    assert "4 of 4 scenarios done before, 0 to run" in captured.err
    assert "4 scenarios:" in captured.out and "results.parquet" in captured.out
    assert [p.stat().st_mtime_ns for p in results] == stamps  # nothing ran again
    assert pq.read_table(out / "results.parquet").equals(report.table)
    # one result gone: only that scenario runs again, to the same row
    keys = [k for k, _ in iter_keys(load_spec(spec).scenarios)]
    (out / "scenarios" / keys[3] / "result.json").unlink()
    again = run_campaign(spec, out, workers=2)
    assert (again.ran, again.skipped) == (1, 3)
    assert [p.stat().st_mtime_ns for p in results if keys[3] not in str(p)] == [
        s for p, s in zip(results, stamps, strict=True) if keys[3] not in str(p)]
    assert machine_free(again.table).equals(machine_free(report.table))


def test_the_same_spec_twice_gives_the_same_table(
        campaign: tuple[Path, Path, CampaignReport], tmp_path: Path) -> None:
    spec, _, report = campaign
    second = run_campaign(spec, tmp_path / "again", workers=2)
    assert second.ran == 4
    first_rows = machine_free(report.table).to_pylist()
    second_rows = machine_free(second.table).to_pylist()
    for a, b in zip(first_rows, second_rows, strict=True):
        assert a == b, {k: (a[k], b[k]) for k in a if a[k] != b[k]}


def test_a_killed_scenario_is_reported_not_lost(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    text = SPEC.split("[[scenarios]]")[0].replace("wind_m_s = [0.0, 2.0]", "wind_m_s = [0.0]")
    spec = write_spec(tmp_path / "spec", text)
    out = tmp_path / "out"
    victim = next(k for k, s in iter_keys(load_spec(spec).scenarios) if s.seed == 1)
    record = str(out / "scenarios" / victim / "run.tlog")
    killed: list[int] = []

    def kill_its_sitl() -> None:  # mid-flight: once its recording has grown
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not killed:
            path = Path(record)
            if path.is_file() and path.stat().st_size > 200_000:
                for pid in processes_with(record):
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
            time.sleep(0.2)

    watcher = threading.Thread(target=kill_its_sitl, daemon=True)
    watcher.start()
    status = main(["campaign", str(spec), "--out", str(out), "--workers", "2"])
    watcher.join(timeout=5)
    captured = capsys.readouterr()
    assert killed, "the scenario's SITL was never seen running"
    assert status == 1  # a scenario could not be judged
    rows = {r["key"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}
    assert rows[victim]["outcome"] == "error"
    assert "sitl ended by SIGKILL" in rows[victim]["reason"]
    assert [r["outcome"] for k, r in rows.items() if k != victim] == ["done"]
    assert "error" in captured.out and "sitl ended by SIGKILL" in captured.out
    # the progress bar (stderr, not a terminal: a line per finished scenario)
    bars = [ln for ln in captured.err.splitlines() if ln.startswith("campaign [")]
    assert len(bars) == 2 and {ln.split(" - ")[1] for ln in bars} == {
        "seed=1: error", "seed=2: done"}
    assert bars[-1].startswith("campaign [" + "#" * 30 + "] 2/2: 1 done, 1 error, ")
    assert bars[0].startswith("campaign [" + "#" * 15 + "." * 15 + "] 1/2: 1 ")
    assert not processes_with(str(out))  # nothing of it left running
    # a resume runs the killed one again, and only it
    again = run_campaign(spec, out, workers=2)
    assert (again.ran, again.skipped) == (1, 1)
    assert again.table.column("outcome").to_pylist() == ["done", "done"]


def test_a_scenario_past_its_deadline_is_killed_and_reported(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a copter's flight takes longer than 3 s of wall time (its companion's start alone is ~2 s)
    text = ('[campaign]\ndeadline_s = 3\n[fixed]\nvehicle = "copter"\n'
            'controller = "autopilot"\nmission = "copter.waypoints"\n')
    spec = write_spec(tmp_path / "spec", text)
    out = tmp_path / "out"
    started = time.monotonic()
    status = main(["campaign", str(spec), "--out", str(out), "--workers", "1"])
    assert status == 1
    (row,) = pq.read_table(out / "results.parquet").to_pylist()
    assert row["outcome"] == "timeout" and row["passed"] is False
    assert row["reason"] == "past the deadline of 3 s of wall time: both process groups killed"
    assert 3.0 <= row["wall_s"] < 30.0 and time.monotonic() - started < 120.0
    assert not processes_with(str(out))  # the SITL and the companion are gone
    assert "timeout" in capsys.readouterr().out


def test_a_running_scheduler_takes_the_tasks(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from distributed import LocalCluster

    text = SPEC.split("[[scenarios]]")[0].replace("wind_m_s = [0.0, 2.0]", "wind_m_s = [2.0]")
    text = text.replace("seed = [1, 2]", "seed = [3]")
    spec = write_spec(tmp_path / "spec", text)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster:
        status = main(["campaign", str(spec), "--out", str(tmp_path / "out"), "--scheduler",
                       cluster.scheduler_address])
        assert status == 0, capsys.readouterr().err
        # the scenario ran on that cluster's worker
        assert cluster.scheduler.task_prefixes.keys() >= {"scenario"}
    (row,) = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    assert (row["outcome"], row["seed"], row["wind_m_s"]) == ("done", 3, 2.0)


def test_a_lossy_scenario_runs_through_the_relay(tmp_path: Path) -> None:
    text = ('[campaign]\ndeadline_s = 600\n[fixed]\nvehicle = "copter"\n'
            'controller = "autopilot"\nmission = "copter.waypoints"\nseed = 1\nloss = 0.005\n')
    spec = write_spec(tmp_path / "spec", text)
    report = run_campaign(spec, tmp_path / "out", workers=1)
    (row,) = report.table.to_pylist()
    assert row["outcome"] == "done", row["reason"]
    assert row["items_reached"] == row["items"] - 1  # the whole mission, through the losses
    relay = json.loads((tmp_path / "out" / row["folder"] / "result.json").read_text())["relay"]
    both = (relay["sitl_to_companion"], relay["companion_to_sitl"])
    # the link ran through the relay both ways, and it dropped some of each
    assert all(d["forwarded"] > 1000 and d["dropped"] > 0 for d in both)
    assert row["datagrams_dropped"] == sum(d["dropped"] for d in both)
