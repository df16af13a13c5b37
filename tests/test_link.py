"""mission_io.link: connection strings, UDP/TCP/serial links on loopback, signing, tlog."""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import shutil
import socket
import sys
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mission_io.errors import LinkError, LinkTimeoutError
from mission_io.link import Endpoint, Heartbeat, Link, LinkSettings, open_link, parse_url

VEHICLE = LinkSettings(
    system_id=1,
    component_id=1,
    heartbeat=Heartbeat(
        mav_type=mavlink2.MAV_TYPE_QUADROTOR, autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    ),
)
GCS = LinkSettings()  # 255/190, MAV_TYPE_GCS
KEY = bytes(range(32))


async def wait_until(predicate: Callable[[], bool], timeout_s: float = 2.0) -> None:
    """Poll a counter that has no event of its own, under a deadline."""
    async with asyncio.timeout(timeout_s):
        while not predicate():  # noqa: ASYNC110 - stats counters have no event to wait on
            await asyncio.sleep(0.002)


def at_least(get: Callable[[], int], target: int) -> Callable[[], bool]:
    return lambda: get() >= target


@contextlib.asynccontextmanager
async def link_pair(
    transport: str, server: LinkSettings = VEHICLE, client: LinkSettings = GCS
) -> AsyncIterator[tuple[Link, Link]]:
    """A listener (udpin/tcpin) on a free loopback port and a client connected to it."""
    async with open_link(f"{transport}in:127.0.0.1:0", server) as listener:
        assert listener.local_address is not None
        port = listener.local_address[1]
        client_url = f"udpout:127.0.0.1:{port}" if transport == "udp" else f"tcp:127.0.0.1:{port}"
        async with open_link(client_url, client) as talker:
            yield listener, talker


def named_int(link: Link, value: int, name: bytes = b"n") -> Any:
    return link.mav.named_value_int_encode(0, name, value)


# --------------------------------------------------------------------------- connection strings

GOOD_URLS = [
    ("udpin:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
    ("udpin:0.0.0.0:0", Endpoint("udpin", "0.0.0.0", 0)),
    ("udp:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
    ("udpout:10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550)),
    ("tcp:localhost:5760", Endpoint("tcp", "localhost", 5760)),
    ("tcpin:0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
    ("/dev/ttyUSB0,921600", Endpoint("serial", device="/dev/ttyUSB0", baud=921600)),
    ("/dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
    ("udp://127.0.0.1:14540", Endpoint("udpout", "127.0.0.1", 14540)),
    ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("udpout://127.0.0.1:14540", Endpoint("udpout", "127.0.0.1", 14540)),
    ("tcp://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
    ("tcpout://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
    ("tcpin://127.0.0.1:5760", Endpoint("tcpin", "127.0.0.1", 5760)),
    ("serial:///dev/ttyUSB0:57600", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
    ("serial:///dev/ttyACM0", Endpoint("serial", device="/dev/ttyACM0", baud=57600)),
    (
        "serial:///dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:115200",
        Endpoint("serial", device="/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0", baud=115200),
    ),
    ("udpin:[::1]:14550", Endpoint("udpin", "::1", 14550)),
    ("  UDPIN:127.0.0.1:14550\n", Endpoint("udpin", "127.0.0.1", 14550)),
]

BAD_URLS = [
    "",
    "udpin",
    "udpin:127.0.0.1",
    "udpin::14550",
    "udpin://:14550",
    "udpin:host:port",
    "udpin:1.2.3.4:70000",
    "udpin:::1:14550",
    "udpin:[::1:14550",
    "udpout:127.0.0.1:0",
    "tcp://127.0.0.1:0",
    "udpbcast:1.2.3.4:5",
    "http://example.com:80",
    "ttyUSB0",
    "COM3",
    "/dev/ttyUSB0,",
    "/dev/ttyUSB0,fast",
    "/dev/ttyUSB0,0",
    "serial://ttyUSB0:57600",
    "serial:///dev/ttyUSB0:",
]


@pytest.mark.parametrize(("url", "expected"), GOOD_URLS)
def test_parse_url_accepts_pymavlink_and_mavsdk_forms(url: str, expected: Endpoint) -> None:
    endpoint = parse_url(url)
    assert endpoint == expected
    assert parse_url(endpoint.url) == endpoint  # the canonical form reads back


@pytest.mark.parametrize("url", BAD_URLS)
def test_parse_url_rejects_bad_strings_in_one_line(url: str) -> None:
    with pytest.raises(LinkError) as info:
        parse_url(url)
    message = str(info.value)
    assert "\n" not in message
    assert repr(url) in message
    assert "expected" in message


def test_settings_are_validated() -> None:
    bad: dict[str, Any]
    for bad in (
        {"system_id": 0},
        {"system_id": 256},
        {"component_id": 0},
        {"heartbeat_rate_hz": -1.0},
        {"heartbeat_rate_hz": float("nan")},
        {"queue_size": 0},
        {"signing_key": b"too short"},
        {"allow_unsigned_types": frozenset({"NOT_A_MESSAGE"})},
        {"connect_timeout_s": 0.0},
    ):
        with pytest.raises(ValueError):
            LinkSettings(**bad)
    with pytest.raises(TypeError):
        LinkSettings(sysid=1)  # type: ignore[call-arg]
    with pytest.raises(ValueError):
        Heartbeat(custom_mode=-1)


# --------------------------------------------------------------------------- two links talking


@pytest.mark.parametrize("transport", ["udp", "tcp"])
async def test_pair_exchanges_heartbeats_and_messages(transport: str) -> None:
    async with link_pair(transport) as (vehicle, gcs):
        assert await vehicle.wait_heartbeat(timeout_s=2) == (255, 190)
        assert await gcs.wait_heartbeat((1, 1), timeout_s=2) == (1, 1)
        hb = gcs.peers[(1, 1)].heartbeat
        assert hb is not None
        assert (hb.mav_type, hb.autopilot) == (
            mavlink2.MAV_TYPE_QUADROTOR,
            mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
        )
        peer = vehicle.peers[(255, 190)]
        assert peer.heartbeat is not None and peer.heartbeat.mav_type == mavlink2.MAV_TYPE_GCS
        assert peer.last_heartbeat_s is not None and peer.messages >= 1

        with vehicle.subscribe(["MISSION_COUNT"]) as at_vehicle, gcs.subscribe(
            ["MISSION_ACK"]
        ) as at_gcs:
            gcs.send(gcs.mav.mission_count_encode(1, 1, 7, 0))
            async with asyncio.timeout(2):
                count = await at_vehicle.get()
            assert (count.count, count.get_srcSystem(), count.get_srcComponent()) == (7, 255, 190)
            vehicle.send(vehicle.mav.mission_ack_encode(255, 190, 0, 0))
            async with asyncio.timeout(2):
                ack = await at_gcs.get()
            assert ack.type == 0 and ack.get_srcSystem() == 1
        assert vehicle.stats.messages_in >= 2 and gcs.stats.messages_out >= 2
        assert vehicle.stats.parse_errors == 0 and gcs.stats.parse_errors == 0


async def test_tcpin_serves_several_clients() -> None:
    async with open_link("tcpin:127.0.0.1:0", VEHICLE) as server:
        assert server.local_address is not None
        url = f"tcp://127.0.0.1:{server.local_address[1]}"
        async with open_link(url, LinkSettings(system_id=250)) as c1, open_link(
            url, LinkSettings(system_id=251)
        ) as c2:
            await server.wait_heartbeat((250, 0), timeout_s=2)
            await server.wait_heartbeat((251, 0), timeout_s=2)
            assert len(server.remote_addresses) == 2
            with c1.subscribe(["NAMED_VALUE_INT"]) as s1, c2.subscribe(["NAMED_VALUE_INT"]) as s2:
                server.send(named_int(server, 42))
                async with asyncio.timeout(2):
                    assert (await s1.get()).value == 42
                    assert (await s2.get()).value == 42


async def test_wire_is_mavlink2_and_udpout_heartbeats_at_once() -> None:
    received: asyncio.Queue[bytes] = asyncio.Queue(maxsize=100)

    class Sink(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: Any) -> None:
            received.put_nowait(data)

    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(Sink, local_addr=("127.0.0.1", 0))
    try:
        port = transport.get_extra_info("sockname")[1]
        async with open_link(f"udpout:127.0.0.1:{port}", GCS):
            async with asyncio.timeout(2):
                first = await received.get()
        assert first[0] == mavlink2.PROTOCOL_MARKER_V2
        parser = mavlink2.MAVLink(None)
        (msg,) = parser.parse_buffer(first)
        assert msg.get_type() == "HEARTBEAT" and msg.type == mavlink2.MAV_TYPE_GCS
    finally:
        transport.close()


async def test_subscriptions_filter_by_type_and_source() -> None:
    async with open_link("udpin:127.0.0.1:0", VEHICLE) as vehicle:
        assert vehicle.local_address is not None
        url = f"udpout:127.0.0.1:{vehicle.local_address[1]}"
        quiet_2 = LinkSettings(system_id=2, component_id=1, heartbeat_rate_hz=0.0)
        quiet_3 = LinkSettings(system_id=3, component_id=7, heartbeat_rate_hz=0.0)
        async with open_link(url, quiet_2) as a, open_link(url, quiet_3) as b:
            with vehicle.subscribe(["NAMED_VALUE_INT"]) as ints, \
                    vehicle.subscribe(source=(2, 0)) as from_2, \
                    vehicle.subscribe(["NAMED_VALUE_INT"], source=(3, 7)) as from_3_7, \
                    vehicle.subscribe(["NAMED_VALUE_INT"], source=(3, 8)) as from_3_8, \
                    vehicle.subscribe() as everything:
                for i in range(5):
                    a.send(named_int(a, i))
                    b.send(named_int(b, 100 + i))
                a.send(a.mav.named_value_float_encode(0, b"f", 1.5))
                await wait_until(lambda: len(everything) == 11)
                assert sorted(m.value for m in ints.drain()) == [*range(5), *range(100, 105)]
                got_2 = from_2.drain()
                assert {m.get_srcSystem() for m in got_2} == {2} and len(got_2) == 6
                assert [m.value for m in from_3_7.drain()] == list(range(100, 105))
                assert len(from_3_8) == 0
        assert set(vehicle.peers) == {(2, 1), (3, 7)}
        with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
            vehicle.subscribe(["NOT_A_MESSAGE"])


async def test_udpin_replies_to_a_bounded_set_of_remotes_newest_kept() -> None:
    async with open_link("udpin:127.0.0.1:0", LinkSettings(max_remotes=2)) as listener:
        assert listener.local_address is not None
        url = f"udpout:127.0.0.1:{listener.local_address[1]}"
        async with contextlib.AsyncExitStack() as stack:
            talkers = []
            for sysid in (10, 11, 12):
                talker = await stack.enter_async_context(
                    open_link(url, LinkSettings(system_id=sysid))
                )
                await listener.wait_heartbeat((sysid, 0), timeout_s=2)
                talkers.append(talker)
            newest = {t.local_address for t in talkers[1:]}
            assert set(listener.remote_addresses) == newest
            with talkers[0].subscribe(["NAMED_VALUE_INT"]) as old, \
                    talkers[2].subscribe(["NAMED_VALUE_INT"]) as new:
                listener.send(named_int(listener, 3))
                async with asyncio.timeout(2):
                    assert (await new.get()).value == 3
                # The forgotten talker speaks again, is a remote again, and the next message
                # reaches it: had the listener still sent it the 3, the 3 would come first
                # (one socket's datagrams stay in order on loopback).
                talkers[0].send(named_int(talkers[0], 0))
                await listener.wait_message(["NAMED_VALUE_INT"], source=(10, 0), timeout_s=2)
                listener.send(named_int(listener, 4))
                async with asyncio.timeout(2):
                    assert (await old.get()).value == 4


async def test_messages_for_other_targets_are_filtered() -> None:
    promiscuous = LinkSettings(system_id=1, component_id=1, promiscuous=True)
    for settings, expected in ((VEHICLE, 3), (promiscuous, 6)):
        async with link_pair("udp", server=settings) as (vehicle, gcs):
            with vehicle.subscribe(["COMMAND_LONG", "SET_MODE"]) as sub, \
                    vehicle.subscribe(["NAMED_VALUE_INT"]) as marker:
                for target in ((1, 1), (1, 0), (0, 0), (2, 1), (1, 2)):
                    gcs.send(gcs.mav.command_long_encode(*target, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                gcs.send(gcs.mav.set_mode_encode(2, 1, 4))  # target_system only
                gcs.send(named_int(gcs, 1))  # sent last, so handled last: everything is in
                async with asyncio.timeout(2):
                    await marker.get()
                got = sub.drain()
            assert len(got) == expected
            assert vehicle.stats.filtered == 6 - expected
            if expected == 3:
                assert {(m.target_system, m.target_component) for m in got} == {
                    (1, 1), (1, 0), (0, 0)
                }


@pytest.mark.parametrize(
    ("policy", "kept"), [("drop_oldest", list(range(15, 20))), ("drop_newest", list(range(5)))]
)
async def test_full_queue_drops_per_policy_and_counts(policy: Any, kept: list[int]) -> None:
    async with link_pair("udp") as (vehicle, gcs):
        with vehicle.subscribe(["NAMED_VALUE_INT"], maxsize=5, policy=policy) as small, \
                vehicle.subscribe(["NAMED_VALUE_INT"]) as big:
            for i in range(20):
                gcs.send(named_int(gcs, i))
            await wait_until(lambda: len(big) == 20)
            assert [m.value for m in small.drain()] == kept
            assert small.dropped == 15
            assert vehicle.stats.queue_drops == 15


async def test_signed_peers_talk_and_others_are_rejected() -> None:
    signed_vehicle = LinkSettings(system_id=1, component_id=1, signing_key=KEY,
                                  allow_unsigned_types=frozenset({"RADIO_STATUS"}))
    async with open_link("udpin:127.0.0.1:0", signed_vehicle) as vehicle:
        assert vehicle.local_address is not None
        url = f"udpout:127.0.0.1:{vehicle.local_address[1]}"
        with vehicle.subscribe(["NAMED_VALUE_INT", "RADIO_STATUS"]) as sub:
            async with open_link(url, LinkSettings(signing_key=KEY, signing_link_id=3)) as good:
                assert await good.wait_heartbeat((1, 1), timeout_s=2) == (1, 1)
                good.send(named_int(good, 1))
                async with asyncio.timeout(2):
                    msg = await sub.get()
                assert msg.value == 1 and msg.get_signed() and msg.get_link_id() == 3
            assert vehicle.stats.signing_rejects == 0

            for intruder in (LinkSettings(system_id=200),
                             LinkSettings(system_id=201, signing_key=bytes(32))):
                rejects = vehicle.stats.signing_rejects
                async with open_link(url, intruder) as bad:
                    bad.send(named_int(bad, 666))
                    await wait_until(at_least(lambda: vehicle.stats.signing_rejects, rejects + 2))
                assert (intruder.system_id, 190) not in vehicle.peers

            async with open_link(url, LinkSettings(system_id=202)) as radio:
                radio.send(radio.mav.radio_status_encode(200, 180, 50, 10, 20, 0, 0))
                async with asyncio.timeout(2):
                    msg = await sub.get()
                assert msg.get_type() == "RADIO_STATUS" and not msg.get_signed()
        assert len(sub) == 0  # nothing unsigned or wrongly signed got through


async def test_a_forged_frame_cannot_block_a_genuine_stream() -> None:
    # pymavlink's own check records the timestamp of a badly signed frame; ours does not.
    signed = LinkSettings(system_id=1, component_id=1, signing_key=KEY)
    async with link_pair("udp", server=signed, client=LinkSettings(signing_key=KEY)) as (
        vehicle, gcs
    ):
        await vehicle.wait_heartbeat((255, 190), timeout_s=2)
        forger = mavlink2.MAVLink(None, 255, 190)  # same ids and link id as the genuine GCS
        forger.signing.secret_key = bytes(32)
        forger.signing.sign_outgoing = True
        forger.signing.timestamp = gcs.mav.signing.timestamp + 10**9  # far in the future
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            asyncio.DatagramProtocol, remote_addr=vehicle.local_address
        )
        try:
            with vehicle.subscribe(["NAMED_VALUE_INT"]) as sub:
                transport.sendto(named_int(gcs, 13).pack(forger))
                await wait_until(at_least(lambda: vehicle.stats.signing_rejects, 1))
                gcs.send(named_int(gcs, 14))
                async with asyncio.timeout(2):
                    assert (await sub.get()).value == 14
        finally:
            transport.close()


async def test_tlog_is_readable_by_mavutil_and_mavlogdump(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "flight.tlog"
    recording = LinkSettings(tlog_path=str(path), signing_key=KEY)
    signed_vehicle = LinkSettings(system_id=1, component_id=1, signing_key=KEY)
    async with link_pair("udp", server=signed_vehicle, client=recording) as (vehicle, gcs):
        await gcs.wait_heartbeat((1, 1), timeout_s=2)
        gcs.send(gcs.mav.mission_count_encode(1, 1, 3, 0))
        await wait_until(lambda: vehicle.stats.messages_in >= 2)
        vehicle.send(vehicle.mav.mission_ack_encode(255, 190, 0, 0))
        await wait_until(lambda: gcs.stats.messages_in >= 2)
    n_logged = gcs.stats.messages_in + gcs.stats.messages_out  # final: the link is closed

    monkeypatch.setenv("MAVLINK20", "1")  # mavutil sets it when it meets a v2 frame; undo after
    log = mavutil.mavlink_connection(str(path))
    seen = []
    while (msg := log.recv_match()) is not None:
        seen.append((msg.get_type(), msg.get_srcSystem(), msg._timestamp))
    log.close()
    assert len(seen) == n_logged
    types = {(t, s) for t, s, _ in seen}
    assert {("HEARTBEAT", 255), ("HEARTBEAT", 1), ("MISSION_COUNT", 255),
            ("MISSION_ACK", 1)} <= types
    stamps = [ts for _, _, ts in seen]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60

    script = shutil.which("mavlogdump.py") or str(Path(sys.executable).parent / "mavlogdump.py")
    if not Path(script).is_file():  # noqa: ASYNC240 - one stat, in a test
        pytest.skip("mavlogdump.py not installed")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, script, str(path),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )
    async with asyncio.timeout(20):
        out, err = await proc.communicate()
    assert proc.returncode == 0, err.decode()
    text = out.decode()
    assert "MISSION_COUNT" in text and "MISSION_ACK" in text and "HEARTBEAT" in text


# --------------------------------------------------------------------------- behaviour at the edges


async def test_wait_heartbeat_times_out_with_a_timeout_error() -> None:
    async with open_link("udpin:127.0.0.1:0", VEHICLE) as link:
        with pytest.raises(LinkTimeoutError) as info:
            await link.wait_heartbeat(timeout_s=0.05)
        assert isinstance(info.value, TimeoutError) and isinstance(info.value, LinkError)
        link.send(named_int(link, 1))  # nobody heard yet: dropped, not raised
        assert link.stats.send_drops >= 2 and link.stats.bytes_out == 0


async def test_garbage_and_truncated_datagrams_are_skipped() -> None:
    loop = asyncio.get_running_loop()
    async with open_link("udpin:127.0.0.1:0", VEHICLE) as vehicle:
        encoder = mavlink2.MAVLink(None, 9, 1)
        frame = [named_int(vehicle, v).pack(encoder) for v in range(3)]
        transport, _ = await loop.create_datagram_endpoint(
            asyncio.DatagramProtocol, remote_addr=vehicle.local_address
        )
        try:
            with vehicle.subscribe(["NAMED_VALUE_INT"]) as sub:
                transport.sendto(b"\x00\x01garbage" + frame[0])  # junk, then a good frame
                transport.sendto(frame[1][:-3])  # truncated: must not swallow the next one
                transport.sendto(frame[2])
                bad_crc = bytearray(frame[0])
                bad_crc[-1] ^= 0xFF
                transport.sendto(bytes(bad_crc))
                await wait_until(lambda: vehicle.stats.parse_errors >= 3 and len(sub) >= 2)
                assert [m.value for m in sub.drain()] == [0, 2]
        finally:
            transport.close()


async def test_udpin_learns_remotes_only_from_datagrams_with_a_valid_frame() -> None:
    received: asyncio.Queue[bytes] = asyncio.Queue(maxsize=100)

    class Peer(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: Any) -> None:
            received.put_nowait(data)

    def value(n: int) -> Any:
        return mavlink2.MAVLink_named_value_int_message(0, b"n", n)

    noise = bytes(b if b not in (0xFD, 0xFE) else 0 for b in random.Random(7).randbytes(64))
    broken = bytearray(value(1).pack(mavlink2.MAVLink(None, 9, 1)))
    broken[-1] ^= 0xFF  # its CRC fails
    unsigned = value(2).pack(mavlink2.MAVLink(None, 9, 1))  # rejected: the link wants signatures
    signed = LinkSettings(system_id=1, component_id=1, signing_key=KEY)
    loop = asyncio.get_running_loop()
    async with open_link("udpin:127.0.0.1:0", signed) as vehicle:
        transport, _ = await loop.create_datagram_endpoint(
            Peer, remote_addr=vehicle.local_address
        )

        def rejected() -> int:
            return vehicle.stats.parse_errors + vehicle.stats.signing_rejects

        try:
            for datagram in (noise, bytes(broken), unsigned):
                before = rejected()
                transport.sendto(datagram)
                await wait_until(at_least(rejected, before + 1))
                assert vehicle.remote_addresses == ()  # handled, and nobody learnt
            signer = mavlink2.MAVLink(None, 9, 1)
            signer.signing.secret_key = KEY
            signer.signing.sign_outgoing = True
            signer.signing.timestamp = vehicle.mav.signing.timestamp
            transport.sendto(value(3).pack(signer))
            async with asyncio.timeout(2):  # a frame it accepts: learnt, and greeted at once
                first = await received.get()
            (greeting,) = mavlink2.MAVLink(None).parse_buffer(first)
            assert greeting.get_type() == "HEARTBEAT" and greeting.get_srcSystem() == 1
            assert vehicle.remote_addresses == (transport.get_extra_info("sockname"),)
        finally:
            transport.close()


async def test_set_heartbeat_changes_what_peers_see() -> None:
    async with link_pair("udp") as (vehicle, gcs):
        await gcs.wait_heartbeat((1, 1), timeout_s=2)
        armed_guided = (
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        )
        new = vehicle.set_heartbeat(base_mode=armed_guided, custom_mode=4, send_now=True)
        assert new == vehicle.heartbeat and new.armed
        assert new.mav_type == mavlink2.MAV_TYPE_QUADROTOR  # unchanged fields kept
        msg = await gcs.wait_message(["HEARTBEAT"], source=(1, 1), timeout_s=2,
                                     condition=lambda m: m.custom_mode == 4)
        assert msg.base_mode == armed_guided
        hb = gcs.peers[(1, 1)].heartbeat
        assert hb is not None and hb.armed and hb.custom_mode == 4


async def test_closing_wakes_getters_and_ends_iteration() -> None:
    async with open_link("udpin:127.0.0.1:0", VEHICLE) as link:
        sub = link.subscribe()
        getter = asyncio.create_task(sub.get())

        async def iterate() -> int:
            return len([m async for m in link.subscribe(["HEARTBEAT"])])

        iterator = asyncio.create_task(iterate())
        await asyncio.sleep(0.01)
    async with asyncio.timeout(2):
        with pytest.raises(LinkError):
            await getter
        assert await iterator == 0
    with pytest.raises(LinkError):
        link.send(named_int(link, 1))


async def test_body_exception_propagates_unwrapped() -> None:
    with pytest.raises(KeyError):
        async with open_link("udpin:127.0.0.1:0", VEHICLE):
            raise KeyError("mine")


async def test_cancellation_closes_transports() -> None:
    bound: asyncio.Future[int] = asyncio.get_running_loop().create_future()

    async def owner() -> None:
        async with open_link("udpin:127.0.0.1:0", VEHICLE) as link:
            assert link.local_address is not None
            bound.set_result(link.local_address[1])
            await asyncio.Event().wait()

    task = asyncio.create_task(owner())
    async with asyncio.timeout(2):
        port = await bound
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    await asyncio.sleep(0)  # transports finish closing on the next loop iteration
    async with open_link(f"udpin:127.0.0.1:{port}", VEHICLE) as again:  # the port is free again
        assert again.local_address == ("127.0.0.1", port)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_tcp_client_fails_fast_then_reconnects() -> None:
    port = free_tcp_port()
    with pytest.raises(LinkError, match=f"tcp:127.0.0.1:{port}"):
        async with open_link(f"tcp:127.0.0.1:{port}", GCS):
            pass
    server_url, client_url = f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"
    first_server = open_link(server_url, VEHICLE)
    server = await first_server.__aenter__()
    try:
        async with open_link(client_url, LinkSettings(reconnect_interval_s=0.05)) as client:
            await client.wait_heartbeat((1, 1), timeout_s=2)
            await first_server.__aexit__(None, None, None)
            await wait_until(lambda: not client.remote_addresses)
            drops = client.stats.send_drops
            client.send(named_int(client, 6))  # disconnected: dropped, not raised
            assert client.stats.send_drops == drops + 1
            async with open_link(server_url, VEHICLE) as second_server:  # same port, new server
                await second_server.wait_heartbeat((255, 190), timeout_s=2)
                with second_server.subscribe(["NAMED_VALUE_INT"]) as sub:
                    client.send(named_int(client, 7))
                    async with asyncio.timeout(2):
                        assert (await sub.get()).value == 7
    finally:
        if not server.closed:
            await first_server.__aexit__(None, None, None)


async def test_serial_over_a_pty_pair() -> None:
    master, slave = os.openpty()
    loop = asyncio.get_running_loop()
    try:
        device = os.ttyname(slave)
        async with open_link(f"{device},115200", VEHICLE) as link:
            assert link.local_address is None
            peer = mavlink2.MAVLink(None, 255, 190)
            os.write(master, peer.heartbeat_encode(6, 8, 0, 0, 4).pack(peer))
            assert await link.wait_heartbeat(timeout_s=2) == (255, 190)

            got: asyncio.Queue[Any] = asyncio.Queue(maxsize=100)

            def on_master_readable() -> None:
                for msg in peer.parse_buffer(os.read(master, 4096)) or ():
                    got.put_nowait(msg)

            loop.add_reader(master, on_master_readable)
            try:
                link.send(named_int(link, 77))
                async with asyncio.timeout(2):
                    while (msg := await got.get()).get_type() != "NAMED_VALUE_INT":
                        pass
                assert msg.value == 77 and msg.get_srcSystem() == 1
            finally:
                loop.remove_reader(master)
    finally:
        os.close(master)
        os.close(slave)


async def test_serial_open_failure_is_a_link_error(tmp_path: Path) -> None:
    with pytest.raises(LinkError, match="cannot open"):
        async with open_link(f"{tmp_path}/no-such-tty,57600"):
            pass


@pytest.mark.parametrize("transport", ["udp", "tcp"])
async def test_send_many_packs_frames_into_few_datagrams_in_order(transport: str) -> None:
    async with link_pair(transport, client=replace(GCS, heartbeat_rate_hz=0)) as (
            listener, talker):
        with listener.subscribe(["NAMED_VALUE_INT"]) as sub:
            if transport == "udp":  # the listener learns the talker's address first
                talker.send(named_int(talker, -1))
                async with asyncio.timeout(2):
                    assert (await sub.get()).value == -1
            port = talker._port
            assert port is not None
            writes: list[int] = []
            plain_write = port.write

            def counting_write(data: bytes) -> int:
                writes.append(len(data))
                return plain_write(data)

            port.write = counting_write  # type: ignore[method-assign]
            talker.send_many([named_int(talker, i) for i in range(100)])
            async with asyncio.timeout(2):
                got = [(await sub.get()).value for _ in range(100)]
    assert got == list(range(100))  # every frame, in order
    frame = len(named_int(talker, 0).pack(talker.mav))
    assert sum(writes) == 100 * frame
    assert len(writes) == -(-100 * frame // (1400 // frame * frame))  # full batches, then the rest
    assert max(writes) <= 1400


class _WouldBlockOnce:
    """A socket whose first `send` would block (a full send buffer), then sends as the real one."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.blocked = 0

    def send(self, data: bytes) -> int:
        if not self.blocked:
            self.blocked += 1
            raise BlockingIOError
        return self.sock.send(data)

    def close(self) -> None:
        self.sock.close()


async def test_a_send_that_would_block_is_queued_not_dropped_and_order_is_kept() -> None:
    """udpout writes go straight to the socket; one that would block goes to the transport's
    queue instead, and the datagrams still arrive, all of them, in the order sent."""
    received: asyncio.Queue[bytes] = asyncio.Queue(maxsize=100)

    class Sink(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: Any) -> None:
            received.put_nowait(data)

    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(Sink, local_addr=("127.0.0.1", 0))
    try:
        port = transport.get_extra_info("sockname")[1]
        async with open_link(f"udpout:127.0.0.1:{port}", replace(GCS, heartbeat_rate_hz=0)) as link:
            udp: Any = link._port
            udp._sock = _WouldBlockOnce(udp._sock)
            for seq in range(5):
                link.send(link.mav.mission_request_int_encode(1, 1, seq, 0))
            seqs: list[int] = []
            async with asyncio.timeout(2):
                while len(seqs) < 5:
                    (msg,) = mavlink2.MAVLink(None).parse_buffer(await received.get())
                    seqs.append(msg.seq)
            assert seqs == [0, 1, 2, 3, 4]
            assert udp._sock.blocked == 1 and link.stats.send_drops == 0
            assert link.stats.messages_out == 5
    finally:
        transport.close()
