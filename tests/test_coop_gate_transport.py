"""The headland gate over loopback TCP (companion.coop.server + companion.coop.client): grants
and releases between two vehicles, sync, a vehicle that disconnects or goes silent losing its
holds, a server that goes away making the gate lost, bad lines refused."""

from __future__ import annotations

import asyncio

import pytest

from companion.coop.client import GateClient, GateLostError, headland_gate
from companion.coop.gate import HeadlandGate
from companion.coop.server import GateServerSettings, HeadlandServer, serve_headlands
from companion.coop.wire import decode, encode
from companion.planning.cooperative import HeadlandKey

A: HeadlandKey = (0, "start")
B: HeadlandKey = (0, "end")


def addr(server: HeadlandServer) -> str:
    return f"{server.address[0]}:{server.address[1]}"


async def test_grant_release_and_handover_between_two_vehicles() -> None:
    async with asyncio.timeout(20), serve_headlands() as server:
        async with headland_gate(addr(server), "rover", 5.0) as rover, \
                headland_gate(addr(server), "copter", 5.0) as copter:
            gate: HeadlandGate = rover  # the protocol the jobs take
            gate.request(A)
            assert not gate.granted(A)  # nothing heard yet: not granted
            await rover.sync()
            assert rover.granted(A)
            copter.request(A)
            await copter.sync()
            assert not copter.granted(A)
            assert server.core.queue(A) == ("copter",)
            rover.release(A)
            assert not rover.granted(A)  # at once, locally
            await rover.sync()
            await copter.sync()
            assert copter.granted(A) and not rover.granted(A)
            # one headland at a time: a second request is refused and the gate lost
            copter.request(B)
            with pytest.raises(GateLostError, match="one headland at a time"):
                await copter.sync()
            assert copter.lost is not None and not copter.granted(A)
        events = [(e.vehicle, e.event) for e in server.events]
        assert ("copter", "granted") in events and events.count(("rover", "granted")) == 1


async def test_a_vehicle_that_disconnects_loses_its_hold() -> None:
    async with asyncio.timeout(20), serve_headlands() as server, \
            headland_gate(addr(server), "copter", 5.0) as copter:
        async with headland_gate(addr(server), "rover", 5.0) as rover:
            rover.request(A)
            await rover.sync()
            copter.request(A)
            await copter.sync()
            assert not copter.granted(A)
        # the rover's connection closed: the copter is granted without asking again
        async with asyncio.timeout(5):
            while not copter.granted(A):
                await copter.sync()
        left = [e for e in server.events if e.event == "left"]
        assert left[0].vehicle == "rover" and "released" in left[0].note


async def test_a_silent_vehicle_is_dropped_after_the_heartbeat_deadline() -> None:
    settings = GateServerSettings(heartbeat_timeout_s=0.5)
    async with asyncio.timeout(20), serve_headlands(settings=settings) as server:
        reader, writer = await asyncio.open_connection(*server.address)
        writer.write(encode({"op": "hello", "vehicle": "rover"}))
        writer.write(encode({"op": "request", "id": 1, "headland": [0, "start"]}))
        await writer.drain()
        assert decode(await reader.readline())["op"] == "welcome"
        answer = decode(await reader.readline())
        assert answer == {"op": "state", "id": 1, "held": [0, "start"], "waiting": None}
        async with headland_gate(addr(server), "copter", 5.0) as copter:
            copter.request(A)
            await copter.sync()
            assert not copter.granted(A)
            # the raw rover sends nothing more: dropped after 0.5 s, the copter granted
            async with asyncio.timeout(5):
                while not copter.granted(A):
                    await copter.sync()
            assert await reader.readline() == b""  # the server closed the silent one
        left = next(e for e in server.events if e.event == "left")
        assert "silent for 0.5 s" in left.note
        writer.close()


async def test_the_gate_is_lost_when_the_server_goes_away() -> None:
    async with asyncio.timeout(20):
        async with serve_headlands() as server:
            address = addr(server)
            gate_cm = headland_gate(address, "rover", 1.0)
            rover: GateClient = await gate_cm.__aenter__()
            rover.request(A)
            await rover.sync()
            assert rover.granted(A)
        # the server stopped: the connection closes, nothing is granted any more
        with pytest.raises(GateLostError, match="closed the connection"):
            await rover.sync()
        assert rover.lost is not None and not rover.granted(A)
        await gate_cm.__aexit__(None, None, None)
        with pytest.raises(GateLostError, match=address):
            async with headland_gate(address, "rover", 1.0):
                pass


async def test_bad_lines_and_names_are_refused() -> None:
    async with asyncio.timeout(20), serve_headlands() as server:
        async with headland_gate(addr(server), "rover", 5.0):
            with pytest.raises(GateLostError, match="already connected"):
                async with headland_gate(addr(server), "rover", 5.0):
                    pass
        reader, writer = await asyncio.open_connection(*server.address)
        writer.write(encode({"op": "hello", "vehicle": "copter"}))
        writer.write(b"not json\n")
        writer.write(encode({"op": "request", "id": 2, "headland": [0, "middle"]}))
        await writer.drain()
        assert decode(await reader.readline())["op"] == "welcome"
        assert "not a JSON line" in decode(await reader.readline())["error"]
        bad = decode(await reader.readline())
        assert bad["id"] == 2 and "side one of" in bad["error"]
        writer.close()
    with pytest.raises(GateLostError, match="expected HOST:PORT"):
        async with headland_gate("nowhere", "rover", 1.0):
            pass


async def test_the_client_pings_within_the_servers_deadline() -> None:
    """A vehicle's own deadline may be long (60 s): it pings by the server's (0.6 s), so it
    is not dropped while it keeps quiet."""
    settings = GateServerSettings(heartbeat_timeout_s=0.6)
    async with asyncio.timeout(20), serve_headlands(settings=settings) as server, \
            headland_gate(addr(server), "rover", 60.0) as rover:
        rover.request(A)
        await rover.sync()
        await asyncio.sleep(2.0)  # three deadlines with no op from the job
        assert rover.granted(A) and rover.lost is None
        assert server.core.holder(A) == "rover"
        assert not [e for e in server.events if e.event == "left"]
