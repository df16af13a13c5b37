"""Two lockstep SITLs in one clock group, in this process, each answered by its own stamp-only
controller, one of them slow (4 ms of wall time per answer): each vehicle still waits for its
own controller (every state answered, none missed), and the fast pair is held to the slow
pair's simulated time (never more than one state period + one quantum ahead)."""

from __future__ import annotations

import asyncio
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import bound_port
from mission_io.link import LinkSettings, open_link
from sitl.autopilot import Autopilot, AutopilotSettings, Flavour, VehicleKind
from sitl.autopilot.endpoint import RunResult, run_autopilot
from sitl.clock import ClockSettings
from sitl.clockgroup.coordinator import Address, GroupSettings, run_coordinator

SECONDS = 3.0
ODOMETRY_PERIOD_MS = 20  # the gated state, 50 Hz
QUANTUM_MS = 10


async def test_lockstep_pairs_wait_for_their_own_controller_and_for_each_other() -> None:
    arrivals: list[tuple[int, int]] = []  # (sysid, time_usec) as the controllers got them
    lines: list[str] = []
    loop = asyncio.get_running_loop()
    bound: asyncio.Future[Address] = loop.create_future()

    async def pair(sysid: int, delay_s: float, group: Address) -> RunResult:
        ap = Autopilot(AutopilotSettings(
            vehicle=VehicleKind.COPTER, flavour=Flavour.ARDUPILOT, system_id=sysid, seed=sysid,
            clock=ClockSettings(mode="lockstep", lockstep_timeout_s=2.0)))
        async with open_link("udpin:127.0.0.1:0", LinkSettings(heartbeat_rate_hz=0)) as link:

            def answer(msg: Any) -> None:
                arrivals.append((sysid, msg.time_usec))
                reply = mavlink.MAVLink_system_time_message(0, msg.time_usec // 1000)
                if delay_s > 0:
                    loop.call_later(delay_s, link.send, reply)
                else:
                    link.send(reply)

            with link.listen(["ODOMETRY"], answer):
                return await run_autopilot(ap, f"udpout:127.0.0.1:{bound_port(link)}",
                                           clock_group=group,
                                           until=lambda a: a.clock.time_s >= SECONDS)

    async with asyncio.timeout(120), asyncio.TaskGroup() as tg:
        coordinator = tg.create_task(run_coordinator(
            GroupSettings(2, QUANTUM_MS * 1000), "127.0.0.1", 0,
            on_ready=bound.set_result, log=lines.append))
        group = await bound
        fast = tg.create_task(pair(1, 0.0, group))
        slow = tg.create_task(pair(2, 0.004, group))
    core = coordinator.result()
    assert core.finished and "started with 2 members at 0.000 s" in lines
    for result in (fast.result(), slow.result()):
        assert result.sim_time_s >= SECONDS
        assert result.lockstep_missed == 0
        assert result.lockstep_answered >= SECONDS * 1000 / ODOMETRY_PERIOD_MS - 1
    latest: dict[int, int] = {}
    worst_us = 0
    for sysid, t_us in arrivals:
        latest[sysid] = t_us
        if len(latest) == 2 and max(latest.values()) < SECONDS * 1e6:
            worst_us = max(worst_us, t_us - min(latest.values()))
    assert len(latest) == 2
    assert worst_us <= (ODOMETRY_PERIOD_MS + QUANTUM_MS) * 1000
