"""`companion field` end to end: the rover and the quadrotor share the small block's lanes, two
SITLs stepping one simulated time (`sitl clock-group`, lockstep), judged on the SITLs' own
.tlogs: every lane worked once (by the vehicle the split gave it to), never both in one
headland at the same time, both jobs finished.

Needs the quadrotor's `companion run --vehicle copter --map DIR --work FILE --headlands
HOST:PORT` (the copter's work-order job): until that is in this build, the copter flies its
own whole route instead and this test fails on the lanes and the headlands.
"""

from __future__ import annotations

import contextlib
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
from field_support import G, into_lane_deg, mouth, small_block

from companion.coop.field import lanes_on_track
from companion.planning.cooccupancy import co_occupancy, track_from_tlog
from companion.planning.cooperative import lane_works, read_headlands
from companion.planning.lanes import lane_passes
from companion.planning.mapdata import load_map
from conftest import LISTENING

ROOT = Path(__file__).resolve().parent.parent


def read_ports(stream: IO[bytes], names: tuple[str, ...], timeout_s: float,
               seen: list[str]) -> dict[str, int]:
    """The port each companion (relayed `companion field: NAME: ... listening on ...` lines)
    listens on."""
    ports: dict[str, int] = {}
    deadline = time.monotonic() + timeout_s
    while len(ports) < len(names):
        if time.monotonic() > deadline:
            raise AssertionError("no listening lines in time:\n" + "".join(seen))
        line = stream.readline().decode(errors="replace")
        if not line:
            raise AssertionError("companion field ended first:\n" + "".join(seen))
        seen.append(line)
        for name in names:
            match = LISTENING.search(line)
            if line.startswith(f"companion field: {name}: ") and match:
                ports[name] = int(match.group("port"))
    return ports


def copter_home(folder: Path) -> tuple[float, float]:
    """(lat, lon) 3 m beyond the end-side mouth of the last lane, in the end headland: the
    split of this block gives the rover lane 0 from the start side (it parks in it, short of
    the end headland), so only the quadrotor uses the end headland, and it waits there on the
    ground without meeting the rover."""
    vmap = load_map(folder)
    last = max(lane_passes(vmap, G), key=lambda p: p.lane)
    heading = last.outward_rad("end")
    p = last.mouth("end") + 3.0 * np.array([math.cos(heading), math.sin(heading)])
    lon, lat = vmap.to_lonlat(np.array([p[0]]), np.array([p[1]]))
    return float(lat[0]), float(lon[0])


def test_rover_and_quadrotor_share_the_lanes_never_one_headland(tmp_path: Path) -> None:
    folder = small_block()
    vmap = load_map(folder)
    out = tmp_path / "field"
    group = subprocess.Popen([sys.executable, "-m", "sitl", "clock-group", "--members", "2"],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    procs: list[subprocess.Popen[bytes]] = [group]
    seen: list[str] = []
    stack = contextlib.ExitStack()
    try:
        assert group.stdout is not None
        line = group.stdout.readline().decode()
        host_port = line.rsplit("udp:", 1)[1].split()[0]
        # the rover at lane 0's start mouth, the quadrotor in the end headland (copter_home):
        # companion field is told where they stand, so each enters its first lane there
        rover_home = mouth(vmap, 0, "start")
        copter_at = copter_home(folder)
        field = subprocess.Popen(
            [sys.executable, "-m", "companion", "field", "--map", str(folder), "--rover",
             "udpin:127.0.0.1:0", "--copter", "udpin:127.0.0.1:0", "--out", str(out),
             "--timeout-s", "1500", "--rover-start", f"{rover_home[0]!r},{rover_home[1]!r}",
             "--copter-start", "{!r},{!r}".format(*copter_at)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(field)
        assert field.stdout is not None
        ports = read_ports(field.stdout, ("rover", "copter"), 120.0, seen)
        split = json.loads((out / "plan.json").read_text())["work"]
        assert split["rover"] == {"lanes": [[0, 0]], "entry_sides": ["start"]}, split
        assert split["copter"]["entry_sides"][0] == "end", split
        sitls = {
            "rover": ["--vehicle", "rover4ws", "--sysid", "1", "--home",
                      f"{rover_home[0]!r},{rover_home[1]!r},,"
                      f"{into_lane_deg(vmap, 0, 'start')!r}"],
            "copter": ["--vehicle", "copter", "--sysid", "2", "--home",
                       "{!r},{!r}".format(*copter_at)],
        }
        tlogs = {v: tmp_path / f"{v}.sitl.tlog" for v in sitls}
        for v, args in sitls.items():
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "sitl", *args, "--autopilot", "ardupilot", "--connect",
                 f"udpout:127.0.0.1:{ports[v]}", "--lockstep", "--terrain",
                 str(folder / "dem.tif"), "--clock-group", host_port, "--record",
                 str(tlogs[v])], cwd=ROOT, stdout=subprocess.DEVNULL,
                stderr=stack.enter_context(open(tmp_path / f"{v}.sitl.err", "wb"))))  # noqa: SIM115
        stdout, stderr = field.communicate(timeout=1800)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        stack.close()
    log = "".join(seen) + stdout.decode(errors="replace") + stderr.decode(errors="replace")
    result: dict[str, Any] = json.loads((out / "field.json").read_text())
    assert field.returncode == 0 and result["pass"], log[-4000:]
    for v in ("rover", "copter"):
        assert result["vehicles"][v]["exit"] == 0

    # the judge of this test: the SITLs' own records, not the companions'
    plan = json.loads((out / "plan.json").read_text())
    assigned = {v: [tuple(k) for k in w["lanes"]] for v, w in plan["work"].items()}
    headlands = read_headlands(vmap)
    works = lane_works(vmap, headlands)
    tracks = {v: track_from_tlog(tlogs[v], vmap, name=v) for v in tlogs}
    worked = {v: lanes_on_track(t, works, headlands) for v, t in tracks.items()}
    every = sorted(ln.key for ln in works)
    assert sorted(worked["rover"] + worked["copter"]) == every  # each lane once
    for v in ("rover", "copter"):
        assert sorted(worked[v]) == sorted(assigned[v]), (v, worked[v], assigned[v])
    both = co_occupancy(tracks["rover"], tracks["copter"], headlands)
    assert both == [], [c.to_dict() for c in both]
    common = (min(tracks["rover"].t_s[-1], tracks["copter"].t_s[-1])
              - max(tracks["rover"].t_s[0], tracks["copter"].t_s[0]))
    assert common > 30.0  # they worked at the same time (one simulated clock)
    assert math.isfinite(result["makespan_s"]) and result["makespan_s"] > 0
