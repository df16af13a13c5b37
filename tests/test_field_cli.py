"""`companion field` without vehicles: bad input in one line (exit 2); the split, the work
orders and plan.json written; one companion failing stops the other cleanly; SIGINT stops
both and still writes field.json; the judge's lane and motion measures on hand-made tracks."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from field_support import small_block
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from shapely.geometry import box

from companion.cli import main as companion_main
from companion.coop.field import (
    FieldInputs,
    VehicleRun,
    judge,
    lanes_on_track,
    motion_span,
    run_companions,
)
from companion.coop.work import read_work_order
from companion.planning.cooccupancy import Track
from companion.planning.cooperative import (
    Headland,
    LaneWork,
    lane_works,
    read_headlands,
    split_work,
)
from companion.planning.mapdata import VineyardMap, load_map
from conftest import LISTENING

ROOT = Path(__file__).resolve().parent.parent


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    base = ["field", "--rover", "udpin:127.0.0.1:0", "--copter", "udpin:127.0.0.1:0",
            "--out", str(tmp_path / "out")]
    assert companion_main([*base, "--map", str(tmp_path / "nowhere")]) == 2
    assert companion_main(["field", "--map", str(small_block()), "--rover", "bogus:x",
                           "--copter", "udpin:127.0.0.1:0", "--out", str(tmp_path)]) == 2
    assert companion_main([*base, "--map", str(small_block()), "--timeout-s", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("companion field: ") for line in err)
    assert "--rover" in err[1] and "--timeout-s" in err[2]
    assert not (tmp_path / "out").exists()


def _script(code: str) -> list[str]:
    return [sys.executable, "-c", code]


SLEEPER = ("import signal, sys, time\n"
           "print('listening', flush=True)\n"
           "try:\n    time.sleep(60)\n"
           "except KeyboardInterrupt:\n    print('handed back', flush=True); sys.exit(1)\n")


async def test_one_companion_failing_stops_the_other_cleanly(tmp_path: Path) -> None:
    # the rover fails once the copter has surely started (its SIGINT handler in place)
    runs = {"rover": VehicleRun("rover", _script("import sys, time; time.sleep(3); "
                                                 "print('no route'); sys.exit(1)")),
            "copter": VehicleRun("copter", _script(SLEEPER))}
    logs: dict[str, IO[str]] = {v: open(tmp_path / f"{v}.log", "w") for v in runs}  # noqa: SIM115, ASYNC230
    t0 = time.monotonic()
    try:
        why = await run_companions(runs, logs, 120.0)
    finally:
        for f in logs.values():
            f.close()
    assert time.monotonic() - t0 < 30.0
    assert why == "the rover's companion failed (exit 1)"
    assert runs["rover"].status == 1 and runs["rover"].last_line == "no route"
    # the copter got SIGINT (a clean stop: its handler ran), not a kill
    assert runs["copter"].status == 1 and runs["copter"].stopped == why
    assert (tmp_path / "copter.log").read_text().splitlines() == ["listening", "handed back"]


async def test_the_deadline_stops_both(tmp_path: Path) -> None:
    runs = {v: VehicleRun(v, _script(SLEEPER)) for v in ("rover", "copter")}
    logs: dict[str, IO[str]] = {v: open(tmp_path / f"{v}.log", "w") for v in runs}  # noqa: SIM115, ASYNC230
    try:
        why = await run_companions(runs, logs, 2.0)
    finally:
        for f in logs.values():
            f.close()
    assert "--timeout-s 2 s" in why
    assert all(r.status == 1 and r.stopped == why for r in runs.values())


def test_sigint_stops_both_companions_and_writes_field_json(tmp_path: Path) -> None:
    """The real command, its companions waiting for vehicles that never come: SIGINT to
    `companion field` stops both (each says so) and field.json says it failed."""
    out = tmp_path / "out"
    field = subprocess.Popen(
        [sys.executable, "-m", "companion", "field", "--map", str(small_block()), "--rover",
         "udpin:127.0.0.1:0", "--copter", "udpin:127.0.0.1:0", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert field.stdout is not None
        listening: set[str] = set()
        seen: list[str] = []
        while len(listening) < 2:
            line = field.stdout.readline().decode()
            assert line, "".join(seen)
            seen.append(line)
            for v in ("rover", "copter"):
                if line.startswith(f"companion field: {v}: ") and LISTENING.search(line):
                    listening.add(v)
        field.send_signal(signal.SIGINT)
        _, stderr = field.communicate(timeout=60)
    finally:
        if field.poll() is None:
            field.kill()
            field.wait()
    assert field.returncode == 1
    assert "companion field: fail:" in stderr.decode()
    result = json.loads((out / "field.json").read_text())
    assert result["pass"] is False and result["stopped"] == "stopped by SIGINT"
    for v in ("rover", "copter"):
        assert result["vehicles"][v]["exit"] == 1
        assert "stopped by SIGINT" in result["vehicles"][v]["last_line"]
    orders = {v: read_work_order(out / f"{v}.json") for v in ("rover", "copter")}
    plan = json.loads((out / "plan.json").read_text())
    assert sorted(orders["rover"].lanes + orders["copter"].lanes) == [(0, 0), (0, 1), (0, 2)]
    assert [tuple(k) for k in plan["work"]["rover"]["lanes"]] == list(orders["rover"].lanes)


def test_lanes_on_track_and_motion_span() -> None:
    heads = (Headland(0, "start", box(-10.0, -5.0, 2.0, 20.0)),
             Headland(0, "end", box(28.0, -5.0, 40.0, 20.0)))
    lanes = [LaneWork(0, i, np.array([[-3.0, 2.5 * i], [33.0, 2.5 * i]]), True,
                      {"start": 5.0, "end": 5.0}) for i in range(3)]
    t = np.arange(0.0, 40.0, 0.1)
    x = np.clip(t - 5.0, -3.0, 33.0)
    # along lane 1 with 0.2 m of weave, standing 2 s before and after
    on_1 = Track("a", t, x, 2.5 + 0.2 * np.sin(x))
    assert lanes_on_track(on_1, lanes, heads) == [(0, 1)]
    half = Track("b", t, np.clip(x, None, 15.0), np.full_like(t, 5.0))  # half of lane 2
    assert lanes_on_track(half, lanes, heads) == []
    off = Track("c", t, x, np.full_like(t, 1.25 + 0.7))  # between lanes 0 and 1, 0.55 m off 1
    assert lanes_on_track(off, lanes, heads) == []
    span = motion_span(on_1)
    assert span is not None and 2.0 < span[0] < 3.0 and 37.5 < span[1] < 38.2
    assert motion_span(Track("d", t, np.zeros_like(t), np.zeros_like(t))) is None


def _write_track(path: Path, vmap: VineyardMap, sysid: int, lines: list[np.ndarray],
                 speed_m_s: float, t0_s: float) -> None:
    """A tlog of GLOBAL_POSITION_INT at 10 Hz along `lines` one after the other (straight
    between them), from time t0_s on."""
    pts = np.vstack(lines)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1] / speed_m_s, 0.1)
    x, y = np.interp(t * speed_m_s, s, pts[:, 0]), np.interp(t * speed_m_s, s, pts[:, 1])
    lon, lat = vmap.to_lonlat(x, y)
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    with open(path, "wb") as f:
        for k in range(len(t)):
            msg = mavlink.MAVLink_global_position_int_message(
                int((t0_s + t[k]) * 1000), round(float(lat[k]) * 1e7),
                round(float(lon[k]) * 1e7), 0, 0, 0, 0, 0, 0)
            f.write(int((t0_s + t[k]) * 1e6).to_bytes(8, "big"))
            f.write(msg.pack(mav))


def test_the_judge_on_recorded_tracks(tmp_path: Path) -> None:
    """Tracks that work each vehicle's lanes: pass; the quadrotor in the start headland
    while the rover is still there: the co-occupancy is found and it fails."""
    vmap = load_map(small_block())
    headlands = read_headlands(vmap)
    lanes = lane_works(vmap, headlands)
    plan = split_work(lanes)
    by_key = {ln.key: ln for ln in lanes}

    def lines(v: str) -> list[np.ndarray]:
        w = plan.work[v]
        return [by_key[k].line if side == "start" else by_key[k].line[::-1]
                for k, side in zip(w.lanes, w.entry_sides, strict=True)]

    runs = {v: VehicleRun(v, [], status=0) for v in ("rover", "copter")}

    def judged(copter_t0_s: float) -> dict[str, Any]:
        _write_track(tmp_path / "rover.tlog", vmap, 1, lines("rover"), 1.2, 0.0)
        _write_track(tmp_path / "copter.tlog", vmap, 2, lines("copter"), 3.0, copter_t0_s)
        inputs = FieldInputs(str(small_block()), vmap, {}, tmp_path, 1, 10.0,
                             {"rover": tmp_path / "rover.tlog",
                              "copter": tmp_path / "copter.tlog"})
        return judge(inputs, plan, lanes, headlands, runs, "", [])

    apart = judged(6.0)  # the quadrotor enters once the rover has left, and is ahead of it
    assert apart["pass"], apart["checks"]
    assert apart["vehicles"]["rover"]["lanes_worked"] == [list(k) for k in
                                                          plan.work["rover"].lanes]
    assert sorted(map(tuple, apart["vehicles"]["copter"]["lanes_worked"])) == sorted(
        plan.work["copter"].lanes)
    assert apart["co_occupancy"]["count"] == 0
    assert apart["makespan_s"] > 20.0
    together = judged(0.0)  # both enter the start headland at once
    assert not together["pass"]
    assert together["co_occupancy"]["count"] >= 1
    assert together["co_occupancy"]["intervals"][0]["side"] == "start"
