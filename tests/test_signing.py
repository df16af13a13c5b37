"""MAVLink 2 signing as the daemon and the SITL use it: pymavlink's own signing
(`mavutil.setup_signing`) as the outside peer interoperates with our links both ways; a signing
`sitl` refuses an unsigned COMMAND_LONG (no effect, logged) and obeys a signed one; the signing
policy of `companion run` (on off loopback unless disabled, the key from a file)."""

from __future__ import annotations

import asyncio
import json
import os
import re
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from daemon_support import (
    start_companion,
    start_sitl,
    stop,
    tlog_messages,
    write_square_mission,
)
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.cli import _parser
from companion.run import RunInputError, resolve
from conftest import listening_port, port_in_line
from mission_io.errors import SigningKeyError
from mission_io.link import (
    LinkSettings,
    describe_frame,
    open_link,
    parse_url,
    read_signing_key,
)

KEY = bytes(range(1, 33))
ROOT = Path(__file__).resolve().parent.parent


def key_file(tmp_path: Path, key: bytes = KEY, *, hex_text: bool = True) -> Path:
    path = tmp_path / ("key.hex" if hex_text else "key.bin")
    path.write_bytes(key.hex().encode() + b"\n" if hex_text else key)
    return path


@pytest.fixture(autouse=True)
def mavlink2_mavutil() -> Iterator[None]:
    """mavutil speaks MAVLink 1 until it hears MAVLink 2 (then it sets MAVLINK20 itself, for
    the whole process); a peer that must sign from its first frame starts in MAVLink 2."""
    had = "MAVLINK20" in os.environ
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("ardupilotmega")
    yield
    if not had:
        del os.environ["MAVLINK20"]
        mavutil.set_dialect("ardupilotmega")


def pymavlink_peer(url: str, system_id: int, key: bytes | None) -> Any:
    peer = mavutil.mavlink_connection(url, source_system=system_id, source_component=190)
    if key is not None:
        peer.setup_signing(key, sign_outgoing=True)
    return peer


# --- the key file and the policy ----------------------------------------------------------------

def test_a_key_file_holds_32_bytes_or_64_hex_digits(tmp_path: Path) -> None:
    assert read_signing_key(key_file(tmp_path)) == KEY
    assert read_signing_key(key_file(tmp_path, hex_text=False)) == KEY
    short = tmp_path / "short"
    short.write_bytes(b"abc")
    with pytest.raises(SigningKeyError, match=r"expected 32 bytes or 64 hex digits, found 3"):
        read_signing_key(short)


@pytest.mark.parametrize(("url", "loopback"), [
    ("udpin:127.0.0.1:14550", True), ("udpout:localhost:14550", True),
    ("tcp:[::1]:5760", True), ("udpin:0.0.0.0:14550", False), ("udpin:[::]:14550", False),
    ("udpout:192.168.1.20:14550", False), ("udpout:sitl-plane:14550", False),
    ("/dev/ttyAMA0,921600", False),
])
def test_what_counts_as_loopback(url: str, loopback: bool) -> None:
    assert parse_url(url).is_loopback is loopback


def resolved(argv: list[str]) -> Any:
    return resolve(_parser().parse_args(["run", "--vehicle", "copter", *argv]))


def test_signing_policy_of_companion_run(tmp_path: Path) -> None:
    key = key_file(tmp_path)
    assert resolved(["--connect", "udpin:127.0.0.1:0"]).signing_key is None  # loopback
    assert resolved(["--connect", "udpin:127.0.0.1:0", "--signing-key", str(key)]
                    ).signing_key == KEY
    assert resolved(["--connect", "udpin:0.0.0.0:14550", "--signing-key", str(key)]
                    ).signing_key == KEY
    assert resolved(["--connect", "udpin:0.0.0.0:14550", "--no-signing"]).signing_key is None
    with pytest.raises(RunInputError, match=r"^--connect: udpin:0.0.0.0:14550 is not a "
                       r"loopback link, so MAVLink 2 signing is on: give --signing-key FILE"):
        resolved(["--connect", "udpin:0.0.0.0:14550"])
    with pytest.raises(RunInputError, match=r"^--connect: signing is on \(--signing\)"):
        resolved(["--connect", "udpin:127.0.0.1:0", "--signing"])
    with pytest.raises(RunInputError, match=r"^--signing-key with --signing off"):
        resolved(["--connect", "udpin:0.0.0.0:1", "--no-signing", "--signing-key", str(key)])
    with pytest.raises(RunInputError, match=r"^--signing-key: signing key /nonexistent"):
        resolved(["--connect", "udpin:0.0.0.0:1", "--signing-key", "/nonexistent"])


# --- pymavlink's signing as the peer of our link --------------------------------------------

async def test_pymavlink_signing_and_ours_interoperate_both_ways() -> None:
    rejected: list[bytes] = []
    two = asyncio.Event()

    def on_reject(frame: bytes) -> None:
        rejected.append(frame)
        if len(rejected) == 2:
            two.set()

    ours = LinkSettings(system_id=1, component_id=1, signing_key=KEY,
                        on_signing_reject=on_reject)
    async with open_link("udpin:127.0.0.1:0", ours) as link:
        assert link.local_address is not None
        url = f"udpout:127.0.0.1:{link.local_address[1]}"
        good = pymavlink_peer(url, 250, KEY)
        wrong = pymavlink_peer(url, 251, bytes(32))
        bare = pymavlink_peer(url, 252, None)
        try:
            # theirs -> ours: pymavlink's signature accepted, a wrong one and none refused
            for peer in (wrong, bare, good):
                peer.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                           mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                           0, 0, 0, 0, 0, 0)
            msg = await link.wait_message(["COMMAND_LONG"], timeout_s=5)
            assert msg.get_srcSystem() == 250
            await asyncio.wait_for(two.wait(), timeout=5)
            assert sorted(describe_frame(f) for f in rejected) == [
                "COMMAND_LONG from 251:190, badly signed", "COMMAND_LONG from 252:190, unsigned"]
            assert link.stats.signing_rejects == 2
            # ours -> theirs: pymavlink checks our signature and takes the message
            link.send(link.mav.command_ack_encode(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                                  mavlink.MAV_RESULT_ACCEPTED, 0, 0, 250, 190))
            ack = await asyncio.to_thread(good.recv_match, type="COMMAND_ACK", blocking=True,
                                          timeout=5)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert good.mav.signing.goodsig_count >= 1 and good.mav.signing.badsig_count == 0
        finally:
            for peer in (good, wrong, bare):
                peer.close()


async def test_a_frame_signed_with_another_key_teaches_our_link_nothing() -> None:
    refused = asyncio.Event()
    settings = LinkSettings(system_id=1, component_id=1, signing_key=bytes(32),
                            on_signing_reject=lambda frame: refused.set())
    async with open_link("udpin:127.0.0.1:0", settings) as link:
        assert link.local_address is not None
        peer = pymavlink_peer(f"udpout:127.0.0.1:{link.local_address[1]}", 250, KEY)
        try:
            peer.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            await asyncio.wait_for(refused.wait(), timeout=5)
            assert link.stats.signing_rejects >= 1
            assert link.remote_addresses == ()  # a refused frame teaches it no address
        finally:
            peer.close()


# --- a signing SITL -------------------------------------------------------------------------

def read_line(stream: Any, timeout_s: float) -> str:
    with selectors.DefaultSelector() as selector:
        selector.register(stream, selectors.EVENT_READ)
        if not selector.select(timeout_s):
            raise AssertionError(f"no line within {timeout_s} s")
    return str(stream.readline())


def test_a_signing_sitl_refuses_an_unsigned_command_and_obeys_a_signed_one(
        tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--vehicle", "copter", "--autopilot", "ardupilot",
         "--connect", "udpin:127.0.0.1:0", "--signing-key", str(key_file(tmp_path))],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
    signed = unsigned = None
    try:
        assert proc.stdout is not None and proc.stderr is not None
        line = read_line(proc.stdout, 60)
        assert line.rstrip().endswith("(speed-up 1, signed)")
        url = f"udpout:127.0.0.1:{port_in_line(line)}"
        signed = pymavlink_peer(url, 255, KEY)
        unsigned = pymavlink_peer(url, 250, None)
        signed.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        before = signed.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert before is not None and before.get_srcSystem() == 1  # our signature verified
        assert signed.mav.signing.goodsig_count >= 1
        guided = 4  # ArduCopter GUIDED
        assert before.custom_mode != guided
        unsigned.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                       mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, guided,
                                       0, 0, 0, 0, 0)
        # the SITL says it refused it: from then on its heartbeats show whether it acted
        assert read_line(proc.stderr, 10).strip() == (
            "sitl: refused COMMAND_LONG from 250:190, unsigned: signing is on")
        signed.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        after = signed.recv_match(type=["HEARTBEAT", "COMMAND_ACK"], blocking=True, timeout=5)
        assert after is not None and after.get_type() == "HEARTBEAT"  # no ACK to anyone
        assert after.custom_mode == before.custom_mode
        # the same command signed: done
        signed.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                     mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, guided,
                                     0, 0, 0, 0, 0)
        ack = signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 5
        mode = None
        while mode != guided and time.monotonic() < deadline:
            hb = signed.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            mode = hb.custom_mode if hb is not None else mode
        assert mode == guided
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        assert "frame(s) refused for their signature" in out
    finally:
        for peer in (signed, unsigned):
            if peer is not None:
                peer.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sitl_signing_key_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    done = subprocess.run([sys.executable, "-m", "sitl", "--vehicle", "copter", "--autopilot",
                           "px4", "--connect", "udpin:127.0.0.1:0", "--signing-key", str(bad)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip() == (f"sitl: error: --signing-key: signing key {bad}: expected 32 "
                                   "bytes or 64 hex digits, found 9 bytes")


# --- the daemon and the SITL, both signing -------------------------------------------------

def test_a_signed_companion_flies_a_signed_sitl(tmp_path: Path) -> None:
    key = key_file(tmp_path)
    mission = write_square_mission(tmp_path / "square.waypoints", side_m=15.0)
    sitl, port = start_sitl("--vehicle", "copter", "--autopilot", "ardupilot", "--connect",
                            "udpin:127.0.0.1:0", "--lockstep", "--signing-key", str(key))
    out = tmp_path / "signed"
    try:
        signed = start_companion("--vehicle", "copter", "--connect",
                                 f"udpout:127.0.0.1:{port}", "--mission", str(mission),
                                 "--timeout", "60", "--signing-key", str(key), "--out",
                                 str(out))
        stdout, err = signed.communicate(timeout=600)
        assert signed.returncode == 0, err
        assert "companion run: done: mission flown to its last item (6), landed and " \
               "disarmed" in stdout
    finally:
        _, sitl_err = stop(sitl)
    assert "refused" not in sitl_err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["signed"] is True and metrics["link"]["signing_rejects"] == 0
    assert metrics["mission"]["reached"] == [1, 2, 3, 4, 5, 6]
    # what we sent, signed: every frame from us (255) in our tlog carries a signature
    ours = [m for m in tlog_messages(out / "run.tlog", ["HEARTBEAT", "MISSION_COUNT",
                                                         "COMMAND_LONG", "SYSTEM_TIME"])
            if m.get_srcSystem() == 255]
    assert len(ours) > 100 and all(m.get_msgbuf()[2] & 1 for m in ours)
    # and the daemon's log said so, in key=value lines
    assert re.search(r"^companion run: event=connected vehicle=copter flavour=ardupilot "
                     r"system=1 .* signed=1 job=mission$", err, re.M), err
    assert re.search(r"^companion run: event=end outcome=done ", err, re.M)
    assert re.search(r"^companion run: event=status t_s=\S+ phase=flying mode=AUTO armed=1 "
                     r"item=\d(?:/7)? north_m=\S+ east_m=\S+ up_m=\S+ errors=0 signing_rejects=0 "
                     r"parse_errors=0$", err, re.M), err


def test_an_unsigned_companion_is_refused_by_a_signing_sitl(tmp_path: Path) -> None:
    """It hears the SITL (it holds no key, so it checks nothing), but nothing it says counts:
    its commands go unanswered, and the SITL says why."""
    mission = write_square_mission(tmp_path / "square.waypoints", side_m=15.0)
    companion = start_companion("--vehicle", "copter", "--connect", "udpin:127.0.0.1:0",
                                "--mission", str(mission), "--timeout", "60", "--out",
                                str(tmp_path / "out"))
    sitl = None
    try:
        port = listening_port(companion, timeout_s=120)
        sitl, _ = start_sitl("--vehicle", "copter", "--autopilot", "ardupilot", "--connect",
                             f"udpout:127.0.0.1:{port}", "--lockstep", "--signing-key",
                             str(key_file(tmp_path)))
        _, err = companion.communicate(timeout=300)
    finally:
        if companion.poll() is None:
            companion.kill()
        sitl_out, sitl_err = stop(sitl) if sitl is not None else ("", "")
    assert companion.returncode == 1, err
    assert "companion run: aborted: the vehicle did not do as asked" in err
    # its first command (the state stream's rate) already: no effect, and logged
    assert "sitl: refused COMMAND_LONG from 255:191, unsigned: signing is on" in sitl_err
    assert re.search(r", [1-9]\d* frame\(s\) refused for their signature$", sitl_out.strip())
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["signed"] is False and metrics["outcome"] == "aborted"
    assert metrics["mode_changes"][-1]["armed"] is False  # it never armed
