"""Run every benchmark and print one JSON document (also written to benchmarks/results/).

    python -m benchmarks.run_all [--quick]

Benchmarks are measurements, not tests: nothing here fails on time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import sys
import time
from pathlib import Path

from benchmarks import (
    bench_campaign,
    bench_clock_group,
    bench_copter_loop,
    bench_copter_mpc,
    bench_coverage,
    bench_demo,
    bench_estate,
    bench_lockstep,
    bench_mapping,
    bench_mission_transfer,
    bench_onboard,
    bench_param_fetch,
    bench_plane_loop,
    bench_planning,
    bench_plants,
    bench_rover_control,
    bench_rover_loop,
    bench_step_cost,
    bench_trmpc,
    bench_vehicle,
    bench_waypoints_read,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--estate-quick", action="store_true",
                        help="only the estate benchmark small (its full run takes longest)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "latest.json"))
    args = parser.parse_args()
    repeats = 3 if args.quick else 10
    results = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                    "processor": platform.processor()},
        "started_unix_s": time.time(),
        "waypoints_read": bench_waypoints_read.run(repeats=repeats),
        "mission_transfer": asyncio.run(bench_mission_transfer.run(repeats=repeats)),
        "plants": bench_plants.run(repeats=repeats),
        "onboard_controllers": bench_onboard.run(repeats=repeats),
        # the flying wing's TRMPC: set-up stages, per-step cost, DAQP next to OSQP
        "trmpc": bench_trmpc.run(repeats=repeats, seconds=10.0 if args.quick else 40.0),
        # the 4WS rover: wheel-speed QP (DAQP next to OSQP), steering law, controller step
        "rover_control": bench_rover_control.run(20.0 if args.quick else 60.0),
        # the quadrotor's linear MPC: set-up, per-step cost, DAQP next to OSQP, warm and cold
        "copter_mpc": bench_copter_mpc.run(repeats=repeats,
                                           seconds=10.0 if args.quick else 40.0),
        # the quadrotor's in-row flight, companion and SITL in lockstep: sim-to-wall, CPU
        "copter_loop": bench_copter_loop.run(1, 1 if args.quick else 3),
        "lockstep": bench_lockstep.run(2.0 if args.quick else 4.0, 1 if args.quick else 3),
        # three SITLs in one clock group and alone: sim/wall ratio, CPU per process
        "clock_group": bench_clock_group.run(3.0 if args.quick else 5.0,
                                             1 if args.quick else 2),
        "param_fetch": bench_param_fetch.run(1 if args.quick else 3),
        # the companion's offboard runner: CPU per vehicle per simulated second
        "vehicle_runner": asyncio.run(bench_vehicle.run(20.0 if args.quick else 60.0)),
        # map build at full Parcel F density (~17 M points); --quick: one reduced density
        # map from-survey: footprints, views per cell, points kept (CPU time)
        "coverage": bench_coverage.run(150.0 if args.quick else 1500.0),
        "mapping": bench_mapping.run((150.0,) if args.quick else (375.0, 750.0, 1500.0)),
        # the rover's RRT* next to OMPL's RRTstar and without its quartile bins; DWA; route
        "planning": bench_planning.run(quick=args.quick),
        # companion campaign: scenarios per minute with 1 and 2 Dask workers, overhead per
        # scenario against the same closed loops run by hand
        "campaign": bench_campaign.run(seeds=2 if args.quick else 4),
        # the tiled map build on Dask: Parcel F and a 4-parcel estate (~17 M and ~69 M points
        # at 1500 / m^2: the longest benchmark); --quick or --estate-quick: 150 / m^2
        "estate": bench_estate.run(quick=args.quick or args.estate_quick),
        # the plane's job in lockstep (companion + SITL, the Parcel F survey): real-time
        # factor, CPU per process while it flies, while it waits and without a peer
        "plane_loop": bench_plane_loop.run("px4", 1 if args.quick else 2),
        # the rover's closed loop in lockstep: real-time factor, CPU per process
        "rover_loop": bench_rover_loop.run(lanes=1 if args.quick else 2),
        # what one simulated state costs around the controllers: CPU and Python calls per
        # state, SITL and companion side by side, plane, rover and copter in lockstep
        "step_cost": bench_step_cost.run(states=200 if args.quick else 500,
                                         warm=50 if args.quick else 100),
        # companion demo as a user runs it: wall, sim-to-wall and CPU per process, per phase
        # (--quick: survey and map, the cloud at 150 points/m^2)
        "demo": (bench_demo.run("survey,map", 150.0) if args.quick else bench_demo.run()),
    }
    text = json.dumps(results, indent=2)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
