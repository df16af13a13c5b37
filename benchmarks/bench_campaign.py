"""`companion campaign` on this machine: scenarios per minute against the number of Dask
workers (1, 2), and the overhead per scenario against running the same closed loop by hand.

The scenario: the copter's short mission (take-off to 10 m, two waypoints, land; ~40 s of
vehicle time) in 2 m/s wind with 0.8 m/s turbulence, `n` seeds. "By hand" is what a user
would type, one scenario after another: `companion run --connect udpin:127.0.0.1:0` listening,
`sitl --lockstep --connect udpout:...` sent to it, wait for the job's end, stop the SITL — no
Dask, no metrics. The campaign runs the same scenarios into a fresh folder (cluster start,
tasks, metrics from each .tlog, result files, table, plots) with 1 and then 2 workers.

Reported: wall time (measured under load — the machine is shared: read it as such), the CPU
time of everything involved (this process and all its children, reaped: the SITLs, the
companions, the Dask scheduler and workers), scenarios per minute, the overhead per scenario
(campaign minus by hand, over n, with 1 worker), and its parts: the LocalCluster's start and
stop, and the CPU the metrics of one scenario's .tlog take.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.atomic import write_text_atomic
from mission_io.geo import LocalFrame
from mission_io.mission import Mission, MissionItem
from mission_io.waypoints import write_waypoints
from sitl.process import run_with_peer

HOME = (44.61535, 7.9253, 270.0)  # the SITL's default home


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def write_mission(path: Path) -> Path:
    frame = LocalFrame(*HOME)

    def item(command: int, north: float, east: float, alt: float) -> MissionItem:
        lat, lon = frame.to_geodetic(north, east)
        return MissionItem(0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, command, x=lat, y=lon,
                           z=alt)

    home = MissionItem(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, x=HOME[0],
                       y=HOME[1], z=HOME[2])
    write_waypoints(Mission.from_items([
        home, item(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 10.0),
        item(mavlink.MAV_CMD_NAV_WAYPOINT, 25.0, 0.0, 10.0),
        item(mavlink.MAV_CMD_NAV_WAYPOINT, 25.0, 15.0, 12.0),
        item(mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0)], home_at_seq0=True), path)
    return path


def by_hand(mission: Path, out: Path, seed: int) -> float:
    """One closed loop as a user runs it; its wall time."""
    start = time.perf_counter()
    run = run_with_peer(
        [sys.executable, "-m", "companion", "run", "--vehicle", "copter", "--connect",
         "udpin:127.0.0.1:0", "--mission", str(mission), "--out", str(out)],
        lambda port: [sys.executable, "-m", "sitl", "--vehicle", "copter", "--autopilot",
                      "ardupilot", "--connect", f"udpout:127.0.0.1:{port}", "--lockstep",
                      "--seed", str(seed), "--wind", "2,270", "--turbulence", "0.8", "--home",
                      ",".join(map(str, HOME)), "--record", str(out / "sitl.tlog")],
        timeout_s=600.0, listen_timeout_s=120.0, cwd=out.parent,
        listener_stderr=subprocess.DEVNULL)
    if run.status != 0:
        raise RuntimeError(f"companion run exited {run.status}")
    return time.perf_counter() - start


def _spec(folder: Path, seeds: int) -> Path:
    write_mission(folder / "copter.waypoints")
    path = folder / "bench.toml"
    path.write_text(
        '[campaign]\nname = "bench"\ndeadline_s = 900\n[fixed]\nvehicle = "copter"\n'
        'controller = "autopilot"\nmission = "copter.waypoints"\nwind_m_s = 2.0\n'
        "wind_dir_deg = 270.0\nturbulence_m_s = 0.8\n[grid]\n"
        f"seed = {list(range(1, seeds + 1))}\n")
    return path


def _cluster_start_stop_s(workers: int) -> dict[str, float]:
    from companion.campaign.cluster import open_client

    t0 = time.perf_counter()
    client, cluster = open_client(None, workers)
    t1 = time.perf_counter()
    client.close()
    if cluster is not None:
        cluster.close()
    return {"start_s": t1 - t0, "stop_s": time.perf_counter() - t1}


def run(seeds: int = 4) -> dict[str, Any]:
    from companion.campaign.driver import run_campaign

    out: dict[str, Any] = {"scenarios": seeds, "scenario": "copter mission, ~40 s of vehicle "
                           "time, wind 2 m/s + turbulence 0.8 m/s", "load_average":
                           list(os.getloadavg())}
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        root = Path(tmp)
        spec = _spec(root, seeds)
        cpu0 = _cpu_s()
        walls = []
        for seed in range(1, seeds + 1):
            folder = root / f"hand{seed}"
            folder.mkdir()
            walls.append(by_hand(root / "copter.waypoints", folder / "out", seed))
        out["by_hand"] = {"wall_s": sum(walls), "wall_s_per_scenario": sum(walls) / seeds,
                          "cpu_s": _cpu_s() - cpu0,
                          "scenarios_per_min": 60.0 * seeds / sum(walls)}
        for workers in (1, 2):
            out[f"cluster_{workers}_worker"] = _cluster_start_stop_s(workers)
            cpu0, t0 = _cpu_s(), time.perf_counter()
            report = run_campaign(spec, root / f"campaign{workers}", workers=workers)
            wall = time.perf_counter() - t0
            rows = report.table.to_pylist()
            results = [json.loads((root / f"campaign{workers}" / r["folder"] /
                                   "result.json").read_text()) for r in rows]
            out[f"campaign_{workers}_worker"] = {
                "wall_s": wall, "cpu_s": _cpu_s() - cpu0,
                "scenarios_per_min": 60.0 * seeds / wall,
                "outcomes": sorted({r["outcome"] for r in rows}),
                "task_wall_s_mean": sum(r["wall_s"] for r in results) / seeds,
            }
        one = out["campaign_1_worker"]
        out["overhead_per_scenario_s"] = {
            "wall": (one["wall_s"] - out["by_hand"]["wall_s"]) / seeds,
            "cpu": (one["cpu_s"] - out["by_hand"]["cpu_s"]) / seeds,
            "task_minus_by_hand_wall": one["task_wall_s_mean"]
            - out["by_hand"]["wall_s_per_scenario"],
        }
        out["speedup_2_workers"] = (out["campaign_2_worker"]["scenarios_per_min"]
                                    / one["scenarios_per_min"])
        # the task's own work beyond the closed loop: the metrics from one scenario's .tlog
        from companion.campaign.track import flight_metrics

        tlog = root / "campaign1" / rows[0]["sitl_tlog"]
        t0 = time.process_time()
        flight_metrics(tlog, fixed_wing=False)
        out["overhead_per_scenario_s"]["metrics_cpu"] = time.process_time() - t0
    return out


def main() -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "campaign.json"),
                        help="where the JSON goes (also printed)")
    args = parser.parse_args()
    text = json.dumps(run(args.seeds), indent=2)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
