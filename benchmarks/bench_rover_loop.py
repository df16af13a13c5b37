"""The 4WS rover's closed loop in lockstep: `companion run --vehicle rover4ws` against the `sitl`
rover, two processes, as the closed-loop tests run it (tests/test_rover_loop.py).

    python -m benchmarks.bench_rover_loop [--map DIR] [--lanes N]

On the synthetic Parcel F map (built here unless --map), from lane 0's mouth in the end
headland: the route planned in the job, its first `lanes` lanes driven (the QP's wheel speeds).
Reported: vehicle seconds against wall seconds (the real-time factor, overall and without the
planning's wall time, during which the lockstep SITL is answered stamp-only), each process's
CPU (user + system, from `os.wait4`'s resource usage) per simulated second and the real-time
factor that CPU allows (the two take turns in lockstep), and the controller's step (CPU, µs:
the steering law and the wheel QP, with the MAVLink interface) from metrics.json. Wall-clock figures
depend on the machine's load and are reported as measured.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Any

import numpy as np

from benchmarks.bench_planning import build_parcel_f
from companion.planning.lanes import lane_passes
from companion.planning.mapdata import load_map
from companion.rover4ws import RoverGeometry

_PORT = re.compile(rb"listening on \S+:(\d+)")


def _cpu_s(pid: int) -> float:
    """Wait for a child and return its user + system CPU seconds."""
    _, _, usage = os.wait4(pid, 0)
    return float(usage.ru_utime + usage.ru_stime)


def _port(stream: IO[bytes], timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    seen = b""
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        seen += line
        m = _PORT.search(line)
        if m:
            return int(m.group(1))
    raise RuntimeError(f"companion run printed no port: {seen.decode(errors='replace')}")


def drive(map_dir: Path, out: Path, lanes: int) -> dict[str, Any]:
    vmap = load_map(map_dir)
    p = next(p for p in lane_passes(vmap, RoverGeometry()) if p.lane == 0).mouth("end")
    lon, lat = vmap.to_lonlat(np.array([p[0]]), np.array([p[1]]))
    wall0 = time.perf_counter()
    companion = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--vehicle", "rover4ws", "--connect",
         "udpin:127.0.0.1:0", "--map", str(map_dir), "--out", str(out), "--lanes", str(lanes),
         "--timeout", "60"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    assert companion.stdout is not None
    port = _port(companion.stdout, 60.0)
    drain = threading.Thread(target=companion.stdout.read, daemon=True)
    drain.start()
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--vehicle", "rover4ws", "--autopilot", "ardupilot",
         "--connect", f"udpout:127.0.0.1:{port}", "--lockstep", "--terrain",
         str(map_dir / "dem.tif"), "--home", f"{float(lat[0])!r},{float(lon[0])!r}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    companion_cpu = _cpu_s(companion.pid)
    companion.returncode = 0  # reaped by wait4
    wall = time.perf_counter() - wall0
    sitl.terminate()
    sitl_cpu = _cpu_s(sitl.pid)
    sitl.returncode = 0
    metrics = json.loads((out / "metrics.json").read_text())
    rover = metrics.get("rover", {})
    vehicle_s = float(metrics["durations"]["vehicle_s"])
    planning_s = float(rover.get("route", {}).get("planning_s") or 0.0)
    return {
        "outcome": metrics["outcome"], "reason": metrics["reason"],
        "lanes_driven": rover.get("lanes", {}).get("driven"),
        "vehicle_s": round(vehicle_s, 2), "wall_s": round(wall, 2),
        "planning_wall_s": round(planning_s, 2),
        "real_time_factor_under_load": round(vehicle_s / wall, 2),
        "real_time_factor_without_planning_under_load":
            round(vehicle_s / max(wall - planning_s, 1e-9), 2),
        "companion_cpu_s": round(companion_cpu, 2), "sitl_cpu_s": round(sitl_cpu, 2),
        "companion_cpu_ms_per_sim_s": round(1e3 * companion_cpu / vehicle_s, 1),
        "sitl_cpu_ms_per_sim_s": round(1e3 * sitl_cpu / vehicle_s, 1),
        # lockstep: the two processes take turns, so with the machine to themselves the
        # loop runs at most this much faster than real time
        "cpu_bound_real_time_factor": round(vehicle_s / (companion_cpu + sitl_cpu), 2),
        "states_commanded": metrics.get("states", {}).get("commanded"),
        "controller_step_cpu_us": rover.get("controller_step_us", {}).get("cpu"),
        "cross_track_lanes_m": rover.get("cross_track_m", {}).get("lanes"),
    }


def run(map_folder: str | None = None, lanes: int = 1) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-rover-loop-") as tmp:
        folder = Path(map_folder) if map_folder else build_parcel_f(Path(tmp))
        result = drive(folder, Path(tmp) / "out", lanes)
    result["note"] = ("measured under load on a shared 2-core machine; the companion's CPU "
                      "includes its planning of the whole route")
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default=None, help="an existing Parcel F map folder")
    parser.add_argument("--lanes", type=int, default=1)
    args = parser.parse_args()
    print(json.dumps(run(args.map, args.lanes), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
