"""A vehicle's companion while it waits for its work: connected, commanding nothing, answering
every state of the control stream with the stamp-only answer (`companion.services.offboard`),
until SIGTERM/SIGINT.

    python -m companion.demo.standby URL [--timeout S]

Why the demo needs it: in a clock group the group goes at the pace of its slowest member, and
a lockstep SITL that nobody answers runs at real time (README, `sitl --lockstep`). During the
survey the rover and the quadrotor stand in their headlands; answered by this, they keep up
with the plane's lockstep loop instead of holding the whole group to real time. It is stopped
before the vehicle's own job starts (a second answerer would release the SITL's states before
the job's commands). Exit 0 when stopped by a signal, 1 if the vehicle is never heard.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from collections.abc import Sequence

from companion.errors import VehicleError
from companion.services.offboard import OffboardRunner
from companion.vehicle import VehicleSettings, open_vehicle
from mission_io.errors import LinkError

PROG = "companion standby"


async def _standby(url: str, timeout_s: float) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with open_vehicle(url, VehicleSettings(connect_timeout_s=timeout_s)) as vehicle, \
            OffboardRunner(vehicle) as runner:
        print(f"{PROG}: answering system {vehicle.target[0]} ({vehicle.kind.value}) on {url}",
              flush=True)
        await stop.wait()
        print(f"{PROG}: stopped after {runner.stats.answered} states", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("url")
    parser.add_argument("--timeout", type=float, default=60.0, dest="timeout_s")
    args = parser.parse_args(argv)
    try:
        asyncio.run(_standby(args.url, args.timeout_s))
    except (VehicleError, LinkError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
