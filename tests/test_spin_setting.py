"""The mission client's poll-before-block is a setting: `LinkSettings.spin_s`, off by default,
and `--spin-ms` on `mission-io upload` / `download`."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io import cli
from mission_io.link import Heartbeat, Link, LinkSettings, open_link
from mission_io.mission import Mission, MissionItem, MissionType
from mission_io.protocol import MissionServer, serve_missions, upload_mission
from mission_io.waypoints import write_waypoints

VEHICLE = LinkSettings(system_id=1, component_id=1, heartbeat=Heartbeat(
    mav_type=mavlink2.MAV_TYPE_GROUND_ROVER, autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA))


def items(n: int) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=3, command=16, x=44.6 + i * 1e-5, y=7.9, z=30.0)
            for i in range(n)]


@contextlib.asynccontextmanager
async def vehicle() -> AsyncIterator[tuple[Link, MissionServer]]:
    server = MissionServer()
    async with open_link("udpin:127.0.0.1:0", VEHICLE) as link, asyncio.TaskGroup() as group:
        serving = group.create_task(serve_missions(link, server))
        yield link, server
        serving.cancel()


def test_spin_is_off_by_default_and_validated() -> None:
    assert LinkSettings().spin_s == 0.0
    for bad in (-0.001, float("nan"), float("inf"), 2.0):
        with pytest.raises(ValueError, match="spin_s"):
            LinkSettings(spin_s=bad)


@pytest.mark.parametrize(("spin_s", "polls"), [(0.0, False), (0.05, True)])
async def test_run_operation_polls_the_loop_only_when_asked(
        spin_s: float, polls: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    zero_sleeps = 0
    plain_sleep = asyncio.sleep

    async def counting_sleep(delay: float, result: Any = None) -> Any:
        nonlocal zero_sleeps
        zero_sleeps += delay == 0
        return await plain_sleep(delay, result)

    async with vehicle() as (link, server):
        assert link.local_address is not None
        url = f"udpout:127.0.0.1:{link.local_address[1]}"
        async with open_link(url, LinkSettings(heartbeat_rate_hz=0, spin_s=spin_s)) as gcs:
            gcs.send(gcs.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, 0, 0, 0, 0))
            await gcs.wait_heartbeat((1, 1), timeout_s=5)
            monkeypatch.setattr(asyncio, "sleep", counting_sleep)
            await upload_mission(gcs, (1, 1), items(20))
            monkeypatch.undo()
    assert len(server.stored[MissionType.MISSION]) == 20
    assert (zero_sleeps > 0) == polls


def test_spin_ms_must_be_a_number_of_milliseconds(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in ("-1", "nan", "fast", "5000"):
        with pytest.raises(SystemExit) as info:
            cli.main(["upload", "m.waypoints", "--connect", "udpout:127.0.0.1:9",
                      "--spin-ms", bad])
        assert info.value.code == 2
        assert "--spin-ms" in capsys.readouterr().err


async def test_upload_spin_ms_reaches_the_link(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "m.waypoints"
    write_waypoints(Mission.from_items(items(5), home_at_seq0=True), path)
    opened: list[LinkSettings] = []
    plain_open_link = cli.open_link

    def recording_open_link(url: str, settings: LinkSettings) -> Any:
        opened.append(settings)
        return plain_open_link(url, settings)

    monkeypatch.setattr(cli, "open_link", recording_open_link)
    async with vehicle() as (link, server):
        assert link.local_address is not None
        argv = ["upload", str(path), "--connect", f"udpout:127.0.0.1:{link.local_address[1]}",
                "--spin-ms", "2.5"]
        assert await asyncio.to_thread(cli.main, argv) == 0
    assert [settings.spin_s for settings in opened] == [0.0025]
    assert len(server.stored[MissionType.MISSION]) == 5
