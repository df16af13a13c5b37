"""500-item upload and download on loopback: our client without and with spinning, next to
MAVSDK's C++ client, against our mission server, in one run.

Each client has its own server process (benchmarks/mission_wire_server.py: the server of
`mission-io serve`, which times each transfer on the wire from its side of the socket: first
MISSION_COUNT to the final MISSION_ACK). The clients take turns (upload, then download), in an
order rotated every round, so load that comes and goes on the machine falls on all of them
alike; medians over the rounds. For every transfer: the wall time the caller waited, the time
on the wire, the CPU time of the client process (all its threads: MAVSDK's core runs in ours)
and of the server process over the same transfer.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import statistics
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from benchmarks.ports import listening_port
from mission_io.link import LinkSettings, open_link
from mission_io.mission import MissionItem
from mission_io.protocol import download_mission, upload_mission

SPIN_S = 0.002  # "spin on": the 2 ms the mission client polled for before it became a setting
KINDS = ("upload", "download")


def make_items(n: int) -> list[MissionItem]:
    # MAVSDK refuses a mission without exactly one current item (CURRENT_INVALID)
    items = [MissionItem(0, 0, 16, current=1, x=44.6153, y=7.9253, z=280.0)]
    items += [MissionItem(i, 3, 16, x=44.615 + i * 1e-6, y=7.9244 + i * 2e-6, z=30.0)
              for i in range(1, n)]
    return items


@dataclass
class WireServer:
    port: int
    lines: asyncio.StreamReader

    async def transfer(self, kind: str) -> dict[str, Any]:
        """The server's record of the transfer that just ended."""
        async with asyncio.timeout(10):
            record = json.loads(await self.lines.readline())
        assert record["kind"] == kind, record
        return dict(record)


@contextlib.asynccontextmanager
async def wire_server() -> AsyncIterator[WireServer]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "benchmarks.mission_wire_server",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL)
    try:
        assert proc.stdout is not None
        yield WireServer(await listening_port(proc.stdout, timeout_s=10), proc.stdout)
    finally:
        proc.terminate()
        await proc.wait()


Transfer = Callable[[str], Awaitable[None]]  # run one transfer of the kind named


@dataclass
class Client:
    name: str
    server: WireServer
    transfer: Transfer
    records: dict[str, list[dict[str, float]]] = field(
        default_factory=lambda: {kind: [] for kind in KINDS})

    async def turn(self, record: bool) -> None:
        for kind in KINDS:
            cpu0, t0 = time.process_time(), time.perf_counter()
            await self.transfer(kind)
            t1, cpu1 = time.perf_counter(), time.process_time()
            wire = await self.server.transfer(kind)
            if record:
                self.records[kind].append({
                    "wall_s": t1 - t0, "wire_s": wire["wire_s"], "client_cpu_s": cpu1 - cpu0,
                    "server_cpu_s": wire["server_cpu_s"],
                    "server_messages_in": wire["messages_in"],
                    "server_messages_out": wire["messages_out"]})

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for kind, rows in self.records.items():
            out[kind] = {f"{key}_median": statistics.median(row[key] for row in rows)
                         for key in rows[0]}
            wires = sorted(row["wire_s"] for row in rows)
            out[kind]["wire_s_min"], out[kind]["wire_s_max"] = wires[0], wires[-1]
        return out


@contextlib.asynccontextmanager
async def ours(name: str, spin_s: float, items: list[MissionItem]) -> AsyncIterator[Client]:
    async with wire_server() as server, open_link(
            f"udpout:127.0.0.1:{server.port}", LinkSettings(spin_s=spin_s)) as link:
        target = await link.wait_heartbeat((1, 1), timeout_s=10)

        async def transfer(kind: str) -> None:
            if kind == "upload":
                await upload_mission(link, target, items)
            else:
                assert len(await download_mission(link, target)) == len(items)

        yield Client(name, server, transfer)


@contextlib.asynccontextmanager
async def mavsdk(items: list[MissionItem]) -> AsyncIterator[Client]:
    from mavsdk import log_subscribe
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.plugins.mission_raw import MissionItem as MavsdkItem

    log_subscribe(lambda *a: True)
    theirs = [MavsdkItem(it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                         it.param2, it.param3, it.param4, *it.wire_xy(), it.z, 0) for it in items]
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with wire_server() as server, Mavsdk(config) as gcs:
        await gcs.add_any_connection(f"udpout://127.0.0.1:{server.port}")
        system = await gcs.first_autopilot(timeout_s=10)
        assert system is not None
        mission_raw = MissionRawAsync(system)

        async def transfer(kind: str) -> None:
            if kind == "upload":
                await mission_raw.upload_mission(theirs)
            else:
                assert len(await mission_raw.download_mission()) == len(items)

        yield Client("mavsdk", server, transfer)


async def run(repeats: int = 10, n: int = 500) -> dict[str, Any]:
    items = make_items(n)
    load_before = os.getloadavg()
    async with ours("ours_spin_off", 0.0, items) as off, \
            ours("ours_spin_on", SPIN_S, items) as on, mavsdk(items) as theirs:
        clients = [off, on, theirs]
        for client in clients:  # warm-up: first-call costs, not timed
            await client.turn(record=False)
        for round_ in range(repeats):
            for client in clients[round_ % 3:] + clients[:round_ % 3]:
                await client.turn(record=True)
    load_after = os.getloadavg()
    summary = {client.name: client.summary() for client in clients}
    ratios, paired = {}, {}
    for client in (off, on):
        for kind in KINDS:
            for key in ("wire_s", "wall_s", "client_cpu_s"):
                label = f"{client.name}_over_mavsdk_{kind}_{key}"
                ratios[label] = (summary[client.name][kind][f"{key}_median"]
                                 / summary["mavsdk"][kind][f"{key}_median"])
                # the same ratio within each round (turns minutes apart see different load)
                paired[label] = statistics.median(
                    ours[key] / theirs_[key] for ours, theirs_ in
                    zip(client.records[kind], theirs.records[kind], strict=True))
    return {
        "items": n,
        "rounds": repeats,
        "server": "our MissionServer (as mission-io serve), one process per client",
        "wire": "first MISSION_COUNT to the final MISSION_ACK, timed by the server",
        "spin_on_s": SPIN_S,
        "load_average_1min_before_after": [load_before[0], load_after[0]],
        **summary,
        "ratios_of_medians": ratios,
        "medians_of_paired_ratios": paired,
    }


if __name__ == "__main__":
    print(json.dumps(asyncio.run(run()), indent=2))
