"""Our mission server in its own process, timing each transfer on the wire for the benchmark.

    python -m benchmarks.mission_wire_server

Serves as `mission-io serve` does (the same MissionServer, commands and link), and prints one
JSON line per finished transfer, seen from the server's side of the socket:

- upload: from receiving MISSION_COUNT to sending the final MISSION_ACK;
- download: from sending MISSION_COUNT to receiving the client's final MISSION_ACK;

with the server process's CPU time over the same span. Times are `time.perf_counter()`
(CLOCK_MONOTONIC, shared by every process on the machine). The first line says where it listens
(``listening on udpin:127.0.0.1:PORT``, a port the OS picked).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Iterable
from typing import Any

from mission_io.link import Heartbeat, Link, LinkSettings, open_link
from mission_io.protocol import MissionServer, ServerSettings, serve_missions
from mission_io.standalone import AUTOPILOTS, StandaloneSettings, vehicle_commands


class WireClock:
    """Stamps the first MISSION_COUNT and the final MISSION_ACK of each transfer."""

    def __init__(self, link: Link) -> None:
        self.link = link
        self.kind: str | None = None
        self.start_s = 0.0
        self.start_cpu_s = 0.0
        self.start_messages = (0, 0)

    def _begin(self, kind: str) -> None:
        self.kind = kind
        self.start_s = time.perf_counter()
        self.start_cpu_s = time.process_time()
        stats = self.link.stats
        self.start_messages = (stats.messages_in, stats.messages_out)

    def _end(self) -> None:
        end_s, end_cpu_s = time.perf_counter(), time.process_time()
        stats = self.link.stats
        print(json.dumps({"kind": self.kind, "wire_s": end_s - self.start_s,
                          "server_cpu_s": end_cpu_s - self.start_cpu_s,
                          "messages_in": stats.messages_in - self.start_messages[0],
                          "messages_out": stats.messages_out - self.start_messages[1],
                          "start_s": self.start_s, "end_s": end_s}), flush=True)
        self.kind = None

    def received(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "MISSION_COUNT" and self.kind is None:
            self._begin("upload")
        elif kind == "MISSION_ACK" and self.kind == "download":
            self._end()

    def sent(self, msgs: Iterable[Any]) -> None:
        for msg in msgs:
            kind = msg.get_type()
            if kind == "MISSION_COUNT" and self.kind is None:
                self._begin("download")
            elif kind == "MISSION_ACK" and self.kind == "upload":
                self._end()


def watch_sends(link: Link, clock: WireClock) -> None:
    """Let `clock` see every message the server sends (the drivers use both methods)."""
    send, send_many = link.send, link.send_many

    def stamped_send(msg: Any) -> None:
        send(msg)
        clock.sent((msg,))

    def stamped_send_many(msgs: Iterable[Any]) -> None:
        msgs = list(msgs)
        send_many(msgs)
        clock.sent(msgs)

    link.send = stamped_send  # type: ignore[method-assign]
    link.send_many = stamped_send_many  # type: ignore[method-assign]


async def main() -> None:
    settings = StandaloneSettings()
    link_settings = LinkSettings(
        system_id=settings.system_id, component_id=settings.component_id,
        heartbeat=Heartbeat(mav_type=settings.vehicle_type,
                            autopilot=AUTOPILOTS[settings.autopilot]))
    async with open_link("udpin:127.0.0.1:0", link_settings) as link:
        clock = WireClock(link)
        assert link.local_address is not None
        watch_sends(link, clock)
        with link.listen(["MISSION_COUNT", "MISSION_ACK"], clock.received):
            print(f"listening on udpin:127.0.0.1:{link.local_address[1]}", flush=True)
            server = MissionServer(ServerSettings(settings.capacity, settings.timing))
            await serve_missions(link, server, vehicle_commands(settings))


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(main())
