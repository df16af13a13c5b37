"""Three SITL processes (plane, rover, copter) with and without one clock group
(`sitl clock-group` + `sitl --clock-group`): the simulated/wall ratio of each vehicle and the
CPU of every process, per wall second and per simulated second.

Cases, each a fresh set of processes:

- `lockstep_grouped` / `lockstep_alone`: `sitl --lockstep`, each answered by a stamp-only
  controller (SYSTEM_TIME with the state's time_boot_ms, as the companion's loop runner answers
  while it is not commanding), the three controllers in this process; with and without the
  group. Alone, each pair runs as fast as it can; grouped, all go at the pace of the slowest.
- `realtime_grouped` / `realtime_alone`: real time, nobody answering: the group keeps real
  time (ratio ~1) and should cost little more CPU than three lone SITLs (nothing polls).
- `*_quantum_20ms`: the group with `--quantum-ms 20` (one barrier per 50 Hz state instead of
  per 100 Hz plant step): half the datagrams, up to 20 ms of simulated skew.

CPU: each SITL and the coordinator from /proc/PID/stat (user + system), the controllers as
this process's own CPU time, over the measured window (after a warm-up). The runs of all
cases alternate, repetition by repetition. Wall-clock figures depend on the machine's load.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks.bench_lockstep import _proc_cpu_s
from mission_io.link import Link, LinkSettings, open_link
from mission_io.protocol.common import Message

VEHICLES = (("plane", 1), ("rover4ws", 2), ("copter", 3))
#: case: (lockstep, quantum in ms; 0: no group)
CASES = {"lockstep_grouped": (True, 10.0), "lockstep_grouped_quantum_20ms": (True, 20.0),
         "lockstep_alone": (True, 0.0), "realtime_grouped": (False, 10.0),
         "realtime_grouped_quantum_20ms": (False, 20.0), "realtime_alone": (False, 0.0)}
WARMUP_S = 2.0
STARTUP_S = 300.0


def _spawn(args: list[str], stdout: int = subprocess.DEVNULL) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "sitl", *args], stdout=stdout,
                            stderr=subprocess.DEVNULL, text=True)


async def _case(lockstep: bool, quantum_ms: float, measure_s: float) -> dict[str, Any]:
    grouped = quantum_ms > 0
    procs: dict[str, subprocess.Popen[str]] = {}
    latest_us: dict[int, int] = {}
    try:
        group_args: list[str] = []
        if grouped:
            procs["coordinator"] = _spawn(["clock-group", "--members", "3", "--listen",
                                           "127.0.0.1:0", "--quantum-ms", f"{quantum_ms:g}"],
                                          subprocess.PIPE)
            stdout = procs["coordinator"].stdout
            assert stdout is not None
            line = await asyncio.wait_for(asyncio.to_thread(stdout.readline), STARTUP_S)
            group_args = ["--clock-group", line.split("udp:")[1].split()[0]]
        async with contextlib.AsyncExitStack() as stack:
            links: dict[int, Link] = {}
            for vehicle, sysid in VEHICLES:
                link = await stack.enter_async_context(
                    open_link("udpin:127.0.0.1:0", LinkSettings(heartbeat_rate_hz=0)))
                assert link.local_address is not None
                links[sysid] = link
                procs[vehicle] = _spawn(
                    ["--vehicle", vehicle, "--autopilot", "ardupilot", "--sysid", str(sysid),
                     "--connect", f"udpout:127.0.0.1:{link.local_address[1]}", "--seed", "1",
                     *(["--lockstep"] if lockstep else []), *group_args])

                def on_odometry(msg: Message, link: Link = link, sysid: int = sysid) -> None:
                    latest_us[sysid] = msg.time_usec
                    if lockstep:
                        link.send(mavlink.MAVLink_system_time_message(0, msg.time_usec // 1000))

                stack.enter_context(link.listen(["ODOMETRY"], on_odometry))
            deadline = time.monotonic() + STARTUP_S
            while len(latest_us) < 3:
                if time.monotonic() > deadline:
                    raise RuntimeError("the SITLs did not start")
                await asyncio.sleep(0.2)
            await asyncio.sleep(WARMUP_S)

            def mark() -> tuple[float, float, dict[str, float], dict[int, int]]:
                return (time.perf_counter(), time.process_time(),
                        {name: _proc_cpu_s(p.pid) for name, p in procs.items()},
                        dict(latest_us))

            w0, c0, p0, s0 = mark()
            await asyncio.sleep(measure_s)
            w1, c1, p1, s1 = mark()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                await asyncio.to_thread(p.wait, 30)
            if p.poll() is None:
                p.kill()
                p.wait()
    wall = w1 - w0
    sim = {v: (s1[s] - s0[s]) / 1e6 for v, s in VEHICLES}
    cpu = {name: p1[name] - p0[name] for name in p1}
    cpu["controllers (this process)" if lockstep else "listener (this process)"] = c1 - c0
    return {"wall_s": wall, "sim_s": sim,
            "sim_to_wall": {v: s / wall for v, s in sim.items()},
            "cpu_s": cpu, "cpu_per_wall_s": {k: v / wall for k, v in cpu.items()},
            "cpu_s_per_sim_s": {v: cpu[v] / sim[v] for v, _ in VEHICLES if sim[v] > 0}}


def _median(runs: list[dict[str, Any]], key: str) -> dict[str, float]:
    names = runs[0][key].keys()
    return {n: round(float(statistics.median(r[key][n] for r in runs)), 4) for n in names}


def run(measure_s: float = 5.0, repeats: int = 2) -> dict[str, Any]:
    raw: dict[str, list[dict[str, Any]]] = {case: [] for case in CASES}
    for _ in range(repeats):
        for case, (lockstep, quantum_ms) in CASES.items():
            raw[case].append(asyncio.run(_case(lockstep, quantum_ms, measure_s)))
    out: dict[str, Any] = {"cpus": os.cpu_count(), "measure_s": measure_s,
                           "load_average_at_end": os.getloadavg()}
    for case, runs in raw.items():
        out[case] = {key: _median(runs, key) for key in
                     ("sim_to_wall", "cpu_per_wall_s", "cpu_s_per_sim_s")}
        out[case]["repetitions"] = len(runs)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--measure-s", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    print(json.dumps(run(args.measure_s, args.repeats), indent=2))


if __name__ == "__main__":
    main()
