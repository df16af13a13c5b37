"""`sitl clock-group`: the coordinator that makes several `sitl` processes share one simulated
time (`sitl.clockgroup.coordinator`).

    sitl clock-group --members N [--listen HOST:PORT] [--quantum-ms MS]
                     [--member-timeout-s S] [--join-timeout-s S]

Start it first, then each vehicle with `sitl ... --clock-group HOST:PORT`. It prints one line
`sitl clock-group: listening on udp:HOST:PORT for N members (quantum MS ms)` (port 0 becomes
the port the OS chose), then a line per join, the start, every member dropped or leaving, and
the end. It ends when every member has left or been dropped, or on SIGINT/SIGTERM. Exit status:
0 after the group ran; 1 if no member joined in time; 2 for bad arguments or an address in use.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from collections.abc import Sequence
from typing import NoReturn

from sitl.clockgroup.coordinator import Address, Coordinator, GroupSettings, run_coordinator
from sitl.clockgroup.member import parse_group_address
from sitl.errors import ClockGroupError, SitlError, UsageError

PROG = "sitl clock-group"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, required=True, metavar="N",
                        help="how many vehicles the group waits for before it starts")
    parser.add_argument("--listen", default="127.0.0.1:0", metavar="HOST:PORT",
                        help="UDP address to listen on (default 127.0.0.1:0, a free port)")
    parser.add_argument("--quantum-ms", type=float, default=10.0, metavar="MS",
                        help="simulated time a member may run ahead of the slowest "
                             "(default 10 ms: one plant step)")
    parser.add_argument("--member-timeout-s", type=float, default=5.0, metavar="S",
                        help="wall seconds without progress before a member is dropped "
                             "(default 5)")
    parser.add_argument("--join-timeout-s", type=float, default=60.0, metavar="S",
                        help="wall seconds to wait for all members before starting with "
                             "those that joined (default 60)")
    return parser


def settings_from_args(argv: Sequence[str]) -> tuple[GroupSettings, Address]:
    args = build_parser().parse_args(list(argv))
    try:
        host, port = parse_group_address(args.listen, "--listen", lowest_port=0)
    except ClockGroupError as exc:
        raise UsageError(str(exc)) from None
    if not (args.quantum_ms * 1000 >= 1):
        raise UsageError(f"--quantum-ms must be >= 0.001, not {args.quantum_ms:g}")
    try:
        settings = GroupSettings(args.members, round(args.quantum_ms * 1000),
                                 args.member_timeout_s, args.join_timeout_s)
    except SitlError as exc:
        raise UsageError(str(exc)) from None
    return settings, (host, port)


async def _serve(settings: GroupSettings, address: Address) -> Coordinator | None:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, task.cancel)

    def log(line: str) -> None:
        print(f"{PROG}: {line}", flush=True)

    def ready(bound: Address) -> None:
        log(f"listening on udp:{bound[0]}:{bound[1]} for {settings.members} members "
            f"(quantum {settings.quantum_us / 1000:g} ms)")

    try:
        return await run_coordinator(settings, *address, on_ready=ready, log=log)
    except asyncio.CancelledError:
        return None
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def main(argv: Sequence[str]) -> int:
    try:
        settings, address = settings_from_args(argv)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    try:
        core = asyncio.run(_serve(settings, address))
    except OSError as exc:
        print(f"{PROG}: error: udp:{address[0]}:{address[1]}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    if core is not None and core.failure is not None:
        return 1
    return 0
