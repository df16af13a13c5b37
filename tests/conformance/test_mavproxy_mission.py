"""MAVProxy as a ground station loading fixture files into our mission server."""

from __future__ import annotations

import asyncio
import os
import shutil
import sys
from pathlib import Path

import pytest

from conftest import MISSIONS, bound_port
from mission_io.files import read_mission, write_mission
from mission_io.link import LinkSettings, open_link
from mission_io.mission import MissionItem, MissionType
from mission_io.protocol import MissionServer, download_mission
from mission_io.standalone import StandaloneSettings, serve

pytestmark = pytest.mark.conformance

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


def assert_same_as_file(got: list[MissionItem], expected: list[MissionItem]) -> None:
    """MAVProxy truncates lat/lon to degE7 (docs/peers.md): compare with a +-1 degE7 tolerance."""
    assert len(got) == len(expected)
    for ours, theirs in zip(got, expected, strict=True):
        a, b = ours.on_wire(), theirs.on_wire()
        (ax, ay), (bx, by) = a.wire_xy(), b.wire_xy()
        assert abs(ax - bx) <= 1 and abs(ay - by) <= 1, (a, b)
        key = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3",
               "param4", "z")
        assert [getattr(a, k) for k in key] == [getattr(b, k) for k in key], (a, b)


@pytest.mark.parametrize("fixture", ["ap_ap-terrain.txt", "mavproxy_cmac-foamy-mission-cw.txt"])
async def test_mavproxy_wp_load_into_our_server(fixture: str, tmp_path: Path) -> None:
    path = MISSIONS / fixture
    expected = read_mission(str(path))
    ready: asyncio.Future[tuple[MissionServer, int]] = asyncio.get_running_loop().create_future()
    async with asyncio.TaskGroup() as tg:
        server_task = tg.create_task(serve(
            "udpin:127.0.0.1:0", StandaloneSettings(),
            on_ready=lambda link, server: ready.set_result((server, bound_port(link)))))
        try:
            server, port = await asyncio.wait_for(ready, 5)
            proc = await asyncio.create_subprocess_exec(
                sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{port}",
                "--no-state", "--daemon", "--state-basedir", str(tmp_path),
                "--cmd", f"set requireexit True; repeat add 4 wp load {path}; repeat add 7 exit",
                stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.STDOUT, cwd=tmp_path,
                env={**os.environ, "PYTHONUNBUFFERED": "1"})
            try:
                async with asyncio.timeout(60):
                    output, _ = await proc.communicate()
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
            stored = list(server.stored[MissionType.MISSION])
            assert stored, f"MAVProxy uploaded nothing:\n{output.decode(errors='replace')}"
            assert_same_as_file(stored, list(expected.items))
            # then our client downloads the same mission from our server
            async with open_link(f"udpout:127.0.0.1:{port}",
                                 LinkSettings(system_id=254)) as link:
                target = await link.wait_heartbeat((1, 1), timeout_s=5)
                downloaded = await download_mission(link, target)
            assert downloaded == stored
        finally:
            server_task.cancel()


@pytest.mark.parametrize(("kind", "fixture", "mtype"), [
    ("fence", "pymavlink_fence-110.txt", MissionType.FENCE),
    ("rally", "pymavlink_rally-110.txt", MissionType.RALLY),
])
async def test_mavproxy_loads_the_fence_and_rally_files_we_write(
        kind: str, fixture: str, mtype: MissionType, tmp_path: Path) -> None:
    ours = read_mission(str(MISSIONS / fixture))
    path = tmp_path / f"ours-{kind}.waypoints"
    write_mission(ours, path)  # numbered from 1, no home row (mission_io.waypoints)
    ready: asyncio.Future[tuple[MissionServer, int]] = \
        asyncio.get_running_loop().create_future()
    async with asyncio.TaskGroup() as tg:
        server_task = tg.create_task(serve(
            "udpin:127.0.0.1:0", StandaloneSettings(),
            on_ready=lambda link, server: ready.set_result((server, bound_port(link)))))
        try:
            server, port = await asyncio.wait_for(ready, 5)
            proc = await asyncio.create_subprocess_exec(
                sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{port}",
                "--no-state", "--daemon", "--state-basedir", str(tmp_path),
                "--cmd", f"set requireexit True; repeat add 4 {kind} load {path}; "
                "repeat add 7 exit",
                stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.STDOUT, cwd=tmp_path,
                env={**os.environ, "PYTHONUNBUFFERED": "1", "MAVLINK20": "1"})
            try:
                async with asyncio.timeout(60):
                    output, _ = await proc.communicate()
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
            stored = list(server.stored[mtype])
            assert stored, f"MAVProxy uploaded nothing:\n{output.decode(errors='replace')}"
            assert_same_as_file(stored, list(ours.items))
        finally:
            server_task.cancel()
