"""`companion demo` as a user runs it (one subprocess), measured from its own record
(demo.json, written by `companion.demo.cli`):

- per phase: wall seconds, simulated seconds (the clock group's, off a SITL's tlog), their
  ratio, and the CPU seconds of every process during that phase (user + system: wait4(2)'s
  figure once a process has exited, /proc before);
- per process: its CPU and wall seconds over the whole run, and its exit status;
- the whole run's wall time, and the demo's own CPU (it supervises; it should use little).

python -m benchmarks.bench_demo [--phases survey,map,field] [--cloud-density N]

Defaults: the whole demo at the paper's settings. `run_all --quick` measures survey,map at
150 points/m². Wall-clock figures depend on the machine's load: read the CPU figures.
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

ROOT = Path(__file__).resolve().parent.parent


def run(phases: str = "survey,map,field", cloud_density: float = 1500.0,
        timeout_s: float = 3600.0) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as tmp:
        out = Path(tmp) / "demo-out"
        start = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "companion", "demo", "--out", str(out),
                               "--phases", phases, "--cloud-density", f"{cloud_density:g}"],
                              cwd=ROOT, capture_output=True, text=True, timeout=timeout_s,
                              check=False)
        wall_s = time.monotonic() - start
        try:
            record: dict[str, Any] = json.loads((out / "demo.json").read_text())
        except (OSError, ValueError):
            return {"phases": phases, "status": done.returncode, "wall_s": wall_s,
                    "error": done.stderr.strip().splitlines()[-1:]}
    per_phase = {}
    for r in record["results"]:
        sim = r["sim_s"]
        per_phase[r["name"]] = {
            "completed": r["completed"], "error": r["error"], "wall_s": r["wall_s"],
            "sim_s": sim, "sim_to_wall": (sim / r["wall_s"] if sim and r["wall_s"] else None),
            "cpu_s": r["cpu_s"], "cpu_total_s": round(sum(r["cpu_s"].values()), 3)}
    return {
        "phases": phases, "cloud_density": cloud_density, "status": done.returncode,
        "ended": record["ended"], "wall_s": round(wall_s, 3),
        "load_average_1min": os.getloadavg()[0],
        "per_phase": per_phase,
        "processes": {p["name"]: {"cpu_s": p["cpu_s"], "wall_s": p["wall_s"],
                                  "status": p["status"]} for p in record["processes"]},
        "demo_cpu_s": record["demo_cpu_s"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--phases", default="survey,map,field")
    parser.add_argument("--cloud-density", type=float, default=1500.0)
    args = parser.parse_args()
    print(json.dumps(run(args.phases, args.cloud_density), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
