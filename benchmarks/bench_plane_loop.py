"""The plane's job in lockstep: `companion run --vehicle plane --controller trmpc` flying the
Parcel F survey (150 m, 12 m/s) against `sitl --vehicle plane --lockstep`, two processes.

Measured per run (CPU from /proc/PID/stat, user + system):

- waiting: the companion alone for `wait_s`, listening for an autopilot that is not there
  yet: its CPU per wall second (nothing may busy-wait);
- flying: from the SITL's start to the companion's exit (take-off, the survey, the landing):
  the simulated seconds (metrics.json), the wall seconds, their ratio (the real-time factor),
  and each process's CPU, in total and per simulated second;
- the SITL once its lockstep peer has gone (it then runs in real time, waiting for none):
  its CPU per wall second over `wait_s`.

python -m benchmarks.bench_plane_loop [--autopilot px4|ardupilot] [--repeats N]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sitl.process import start_listening, stop

ROOT = Path(__file__).resolve().parent.parent
PARCEL_F = ROOT / "tests" / "fixtures" / "parcels" / "parcel_f.geojson"
_CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat fields 14 and 15)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * _CLOCK_TICK_S


def plan(out_dir: Path) -> Path:
    from mission_io.cli import main as mission_io_main

    path = out_dir / "parcel_f_150.waypoints"
    with contextlib.redirect_stdout(io.StringIO()):  # its summary; ours is the JSON
        status = mission_io_main(["survey", str(PARCEL_F), "--camera", "rededge",
                                  "--height-m", "150", "--terrain", "parcel-f",
                                  "--out", str(path)])
    if status != 0:
        raise RuntimeError("mission-io survey failed")
    return path


def one_run(mission: Path, out: Path, autopilot: str, wait_s: float) -> dict[str, Any]:
    companion, port = start_listening(
        [sys.executable, "-m", "companion", "run", "--vehicle", "plane", "--connect",
         "udpin:127.0.0.1:0", "--mission", str(mission), "--terrain", "parcel-f",
         "--controller", "trmpc", "--out", str(out), "--timeout", "300"],
        120.0, cwd=ROOT, stderr=subprocess.DEVNULL)
    sitl = None
    try:
        c0, w0 = _proc_cpu_s(companion.pid), time.monotonic()
        time.sleep(wait_s)
        waiting = {"wall_s": time.monotonic() - w0,
                   "companion_cpu_s": _proc_cpu_s(companion.pid) - c0}
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sitl", "--vehicle", "plane", "--autopilot", autopilot,
             "--connect", f"udpout:127.0.0.1:{port}", "--lockstep", "--terrain", "parcel-f",
             "--seed", "1"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        start = time.monotonic()
        c_start = _proc_cpu_s(companion.pid)
        # until the companion exits; WNOWAIT leaves it a zombie, whose /proc/PID/stat still
        # holds its CPU times, until `wait` reaps it
        while os.waitid(os.P_PID, companion.pid,
                        os.WEXITED | os.WNOHANG | os.WNOWAIT) is None:
            time.sleep(0.2)
        wall = time.monotonic() - start
        c_cpu = _proc_cpu_s(companion.pid) - c_start
        s_cpu = _proc_cpu_s(sitl.pid)
        status = companion.wait()
        s0, w1 = _proc_cpu_s(sitl.pid), time.monotonic()
        time.sleep(wait_s)
        alone = {"wall_s": time.monotonic() - w1, "sitl_cpu_s": _proc_cpu_s(sitl.pid) - s0}
    finally:
        if companion.poll() is None:
            companion.kill()
            companion.wait()
        stop(sitl, 60.0)
    metrics = json.loads((out / "metrics.json").read_text())
    vehicle_s = float(metrics["durations"]["vehicle_s"])
    return {
        "exit_status": status, "outcome": metrics["outcome"],
        "waiting": {**waiting, "companion_cpu_per_wall_s": waiting["companion_cpu_s"]
                    / waiting["wall_s"]},
        "flying": {"vehicle_s": vehicle_s, "wall_s": wall, "real_time_factor": vehicle_s / wall,
                   "companion_cpu_s": c_cpu, "sitl_cpu_s": s_cpu,
                   "companion_cpu_per_vehicle_s": c_cpu / vehicle_s,
                   "sitl_cpu_per_vehicle_s": s_cpu / vehicle_s,
                   "cpu_bound_real_time_factor": vehicle_s / (c_cpu + s_cpu),
                   "commanded_states": metrics["states"]["commanded"],
                   "stamp_only_states": metrics["states"]["stamp_only"]},
        "sitl_without_peer": {**alone, "sitl_cpu_per_wall_s": alone["sitl_cpu_s"]
                              / alone["wall_s"]},
    }


def run(autopilot: str = "px4", repeats: int = 1, wait_s: float = 3.0) -> dict[str, Any]:
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_plane_loop") as tmp:
        mission = plan(Path(tmp))
        for k in range(repeats):
            runs.append(one_run(mission, Path(tmp) / f"out{k}", autopilot, wait_s))

    def median(section: str, key: str) -> float:
        return statistics.median(r[section][key] for r in runs)

    return {
        "autopilot": autopilot, "repeats": repeats,
        "load_average_1min": os.getloadavg()[0],
        "median": {
            "real_time_factor": median("flying", "real_time_factor"),
            "cpu_bound_real_time_factor": median("flying", "cpu_bound_real_time_factor"),
            "companion_cpu_per_vehicle_s": median("flying", "companion_cpu_per_vehicle_s"),
            "sitl_cpu_per_vehicle_s": median("flying", "sitl_cpu_per_vehicle_s"),
            "companion_waiting_cpu_per_wall_s": median("waiting", "companion_cpu_per_wall_s"),
            "sitl_without_peer_cpu_per_wall_s": median("sitl_without_peer",
                                                       "sitl_cpu_per_wall_s"),
        },
        "runs": runs,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    print(json.dumps(run(args.autopilot, args.repeats), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
