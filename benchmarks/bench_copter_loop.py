"""The quadrotor's in-row flight closed in lockstep against the SITL: `companion run --vehicle
copter --map` and `python -m sitl --lockstep` as two processes, as a user runs them.

    python -m benchmarks.bench_copter_loop [--quick] [--autopilot px4|ardupilot]

A small synthetic block (8 rows of 30 m at 2.5 m, 37 degrees: tests/planning_maps.py's
"angle_37") is mapped once (`companion map build`'s pipeline, not timed); then per flight:
simulated seconds, wall seconds, the simulated-to-wall ratio (the issue's target: >= 20x in
lockstep), and each process's CPU (os.wait4's rusage: user + system) per simulated second,
with the companion's MPC solve times from its metrics.json. On a shared machine wall time
includes waiting for a core: read the CPU figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.jobs.copter_plan import home_beside_first_lane
from companion.mapping import synth
from companion.mapping.occupancy import OccupancySettings
from companion.mapping.pipeline import MapSettings, build_map, write_map
from companion.mapping.synth import grid_layout
from companion.planning.copter import CopterProfile

ROOT = Path(__file__).resolve().parent.parent


def _map(folder: Path) -> Path:
    s = synth.generate(grid_layout(azimuth_deg=37.0), synth.SynthSettings(density_per_m2=120.0),
                       np.random.default_rng(2))
    write_map(build_map(s.cloud, MapSettings(pictures=False,
                                             occupancy=OccupancySettings(resolution_m=0.1))),
              folder)
    return folder


def _wait(proc: subprocess.Popen[bytes], timeout_s: float) -> tuple[int, float]:
    """Exit status and CPU seconds (user + system) of a child, reaped with os.wait4."""
    deadline = time.monotonic() + timeout_s
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return proc.returncode, usage.ru_utime + usage.ru_stime
        if time.monotonic() > deadline:
            proc.kill()
        time.sleep(0.05)


def fly_once(folder: Path, out: Path, autopilot: str, lanes: int) -> dict[str, Any]:
    home = home_beside_first_lane(folder, CopterProfile(max_lanes=lanes))
    start = time.monotonic()
    companion = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--vehicle", "copter", "--connect",
         "udpin:127.0.0.1:0", "--map", str(folder), "--lanes", str(lanes), "--return-agl-m",
         "3.3", "--timeout", "60", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    assert companion.stdout is not None
    line = companion.stdout.readline().decode()
    port = int(line.strip().rsplit(":", 1)[1])
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--vehicle", "copter", "--autopilot", autopilot,
         "--connect", f"udpout:127.0.0.1:{port}", "--lockstep", "--seed", "1",
         "--terrain", str(folder / "dem.tif"), "--home", f"{home.lat_deg!r},{home.lon_deg!r}"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    status, companion_cpu = _wait(companion, 1200.0)
    wall = time.monotonic() - start
    sitl.terminate()
    _, sitl_cpu = _wait(sitl, 30.0)
    metrics = json.loads((out / "metrics.json").read_text())
    vehicle_s = float(metrics["durations"]["vehicle_s"])
    flight = metrics.get("flight", {})
    return {
        "autopilot": autopilot, "exit_status": status, "outcome": metrics["outcome"],
        "vehicle_s": round(vehicle_s, 2), "wall_s": round(wall, 2),
        "sim_to_wall": round(vehicle_s / wall, 2),
        "companion_cpu_s": round(companion_cpu, 2), "sitl_cpu_s": round(sitl_cpu, 2),
        "sim_to_cpu_both": round(vehicle_s / (companion_cpu + sitl_cpu), 2),
        "companion_cpu_ms_per_sim_s": round(1e3 * companion_cpu / vehicle_s, 1),
        "sitl_cpu_ms_per_sim_s": round(1e3 * sitl_cpu / vehicle_s, 1),
        "mpc_solver_us": flight.get("solver_us"), "steps": flight.get("steps"),
        "companion_cpu_commanding_s": flight.get("cpu_commanding_s"),
        "companion_cpu_per_step_us": flight.get("cpu_per_step_us"),
        "note": "wall includes start-up (imports, map read, planning, the MPC's design) "
                "and waiting for a core on a shared machine",
    }


def run(flights: int = 1, lanes: int = 1, autopilots: tuple[str, ...] = ("px4", "ardupilot")
        ) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-copter-loop-") as tmp:
        folder = _map(Path(tmp) / "map")
        runs = []
        for autopilot in autopilots:
            for n in range(flights):
                runs.append(fly_once(folder, Path(tmp) / f"out-{autopilot}-{n}", autopilot,
                                     lanes))
    return {"map": "grid 8 x 30 m, 2.5 m, 37 deg", "lanes": lanes, "flights": runs,
            "load_average": os.getloadavg()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), action="append")
    args = parser.parse_args()
    autopilots = tuple(args.autopilot) if args.autopilot else ("px4", "ardupilot")
    print(json.dumps(run(1, 1 if args.quick else 3, autopilots), indent=2))


if __name__ == "__main__":
    main()
