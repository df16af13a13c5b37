"""Where our mission client's time per item goes, for profilers: repeated 500-item uploads
and downloads against our server in its own process (benchmarks/mission_wire_server.py, as in
bench_mission_transfer), with the client's CPU time (user and system), context switches and
the server's wire time per transfer. JSON out; not part of run_all (it measures one client).

    python -m benchmarks.mission_client_cost --rounds 20
    python -m cProfile -s tottime -m benchmarks.mission_client_cost
    valgrind --tool=callgrind python -m benchmarks.mission_client_cost --rounds 1   # and 3

Callgrind counts user-space instructions of the client process alone (the server runs
outside it): the difference between a 3-round and a 1-round run, over the 2000 items of the
two extra rounds, is the client's instructions per item, free of start-up. docs/peers.md
has the numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import time
from typing import Any

from benchmarks.bench_mission_transfer import make_items, wire_server
from mission_io.link import LinkSettings, open_link
from mission_io.protocol import download_mission, upload_mission


async def run(rounds: int, n: int, spin_s: float) -> dict[str, Any]:
    items = make_items(n)
    load_before = os.getloadavg()
    async with wire_server() as server, open_link(
            f"udpout:127.0.0.1:{server.port}", LinkSettings(spin_s=spin_s)) as link:
        target = await link.wait_heartbeat((1, 1), timeout_s=10)
        rows: dict[str, list[dict[str, float]]] = {"upload": [], "download": []}
        for round_ in range(rounds + 1):  # round 0: warm-up
            for kind in ("upload", "download"):
                cpu0 = time.process_time()
                usage0 = resource.getrusage(resource.RUSAGE_SELF)
                if kind == "upload":
                    await upload_mission(link, target, items)
                else:
                    assert len(await download_mission(link, target)) == n
                cpu_s = time.process_time() - cpu0
                usage1 = resource.getrusage(resource.RUSAGE_SELF)
                wire = await server.transfer(kind)
                if round_:
                    rows[kind].append({
                        "client_cpu_s": cpu_s,
                        "client_user_s": usage1.ru_utime - usage0.ru_utime,
                        "client_system_s": usage1.ru_stime - usage0.ru_stime,
                        "client_voluntary_switches": usage1.ru_nvcsw - usage0.ru_nvcsw,
                        "client_involuntary_switches": usage1.ru_nivcsw - usage0.ru_nivcsw,
                        "wire_s": wire["wire_s"], "server_cpu_s": wire["server_cpu_s"]})
    out: dict[str, Any] = {"items": n, "rounds": rounds, "spin_s": spin_s,
                           "load_average_1min_before_after": [load_before[0],
                                                              os.getloadavg()[0]]}
    for kind, kind_rows in rows.items():
        if not kind_rows:
            continue
        summary = {}
        for key in kind_rows[0]:
            values = sorted(row[key] for row in kind_rows)
            summary[f"{key}_median"] = values[len(values) // 2]
        summary["client_cpu_us_per_item_median"] = summary["client_cpu_s_median"] / n * 1e6
        summary["server_cpu_us_per_item_median"] = summary["server_cpu_s_median"] / n * 1e6
        out[kind] = summary
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--items", type=int, default=500)
    parser.add_argument("--spin-s", type=float, default=0.0)
    args = parser.parse_args()
    print(json.dumps(asyncio.run(run(args.rounds, args.items, args.spin_s)), indent=2))


if __name__ == "__main__":
    main()
