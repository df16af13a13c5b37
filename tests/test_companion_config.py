"""`companion run --config FILE`: the example in docs/ loads; the file's keys are the options'
dests and flags override them (even a flag given at its default value); an unknown key, a table
or a bad value is one line naming file, line and key, exit 2; options added to the parser are
keys at once; `mission = "autopilot"` reaches the jobs that fly a mission."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.cli import _parser, main
from companion.config import ConfigError, defer_defaults, load_config, resolve_args
from companion.run import check_args, resolve
from mission_io.link import read_signing_key

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "docs" / "daemon.example.toml"


def parse(argv: list[str]) -> argparse.Namespace:
    return _parser().parse_args(["run", *argv])


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "daemon.toml"
    path.write_text(text)
    return path


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        status = main(argv)
    except SystemExit as exc:
        status = int(exc.code or 0)
    return status, capsys.readouterr().err


def test_the_documented_example_loads_and_passes_the_checks(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)  # its paths are relative to the directory the daemon starts in
    args = parse(["--config", str(EXAMPLE)])
    link = resolve(args)
    assert (args.vehicle, args.connect, args.flavour, args.mission) == (
        "copter", "udpin:0.0.0.0:14550", "ardupilot", "autopilot")
    assert (args.timeout_s, args.max_time_s, args.status_hz, args.out) == (
        30.0, 1800.0, 1.0, "runs/copter")
    # not loopback: signed, with the example's key
    assert link.signing_key == read_signing_key(ROOT / "docs" / "daemon.example.key")
    assert link.signing_key is not None and len(link.signing_key) == 32
    assert args.seed == 1 and args.controller is None  # not in the file: the defaults
    check_args(args)  # what `companion run` checks before connecting: all fine


def test_flags_override_the_file_even_at_their_default_value(tmp_path: Path) -> None:
    config = write(tmp_path, 'vehicle = "copter"\nconnect = "udpout:127.0.0.1:9"\n'
                             "seed = 7\ntimeout_s = 30\nmax_time_s = 60\nsigning = false\n")
    args = parse(["--config", str(config), "--seed", "1", "--timeout", "10",
                  "--vehicle", "plane", "--signing"])
    resolve_args(args)
    assert (args.vehicle, args.seed, args.timeout_s) == ("plane", 1, 10.0)  # the flags
    assert args.max_time_s == 60.0 and isinstance(args.max_time_s, float)  # the file
    assert args.signing is True
    assert args.connect == "udpout:127.0.0.1:9"


def test_without_a_file_the_defaults_are_argparses() -> None:
    args = parse(["--vehicle", "copter", "--connect", "udpin:127.0.0.1:0"])
    resolve_args(args)
    assert (args.timeout_s, args.max_time_s, args.seed, args.return_agl_m, args.signing,
            args.mission, args.status_hz) == (10.0, 3600.0, 1, 3.0, None, None, 1.0)


@pytest.mark.parametrize(("text", "says"), [
    ('vehicle = "copter"\nspeed = 3\n', "daemon.toml:2: speed: unknown key"),
    ('vehicle = "copter"\ntimeout = 3\n', "daemon.toml:2: timeout: unknown key: not an "
     "option of companion run; did you mean 'timeout_s'?"),
    ('vehicle = "copter"\n\n[controller]\nname = "mpc"\n',
     "daemon.toml:3: [controller]: tables are not used"),
    ('vehicle = "boat"\n', "daemon.toml:1: vehicle: 'boat' is not one of plane, copter, "
     "rover4ws"),
    ('vehicle = "copter"\ntimeout_s = -1\n', "daemon.toml:2: timeout_s = -1: must be a "
     "number > 0"),
    ('vehicle = "copter"\ntimeout_s = "ten"\n', "daemon.toml:2: timeout_s: expected a "
     "number, not 'ten'"),
    ("lanes = 2.5\n", "daemon.toml:1: lanes: expected an integer, not 2.5"),
    ("lanes = 0\n", "daemon.toml:1: lanes = 0: must be >= 1"),
    ("seed = true\n", "daemon.toml:1: seed: expected an integer, not true/false"),
    ('signing = "no"\n', "daemon.toml:1: signing: expected true or false, not 'no'"),
    ('connect = "udpout:nowhere"\n', "daemon.toml:1: connect = 'udpout:nowhere': bad "
     "connection string"),
    ('vehicle = "copter"\nvehicle = "plane"\n', "daemon.toml:2: not valid TOML: Cannot "
     "overwrite a value"),
    ('vehicle = copter\n', "daemon.toml:1: not valid TOML"),
])
def test_a_bad_file_is_one_line_naming_file_line_and_key_exit_2(
        tmp_path: Path, text: str, says: str, capsys: pytest.CaptureFixture[str]) -> None:
    config = write(tmp_path, text)
    status, err = run_main(["run", "--config", str(config), "--vehicle", "copter",
                            "--connect", "udpin:127.0.0.1:0", "--mission", "autopilot"],
                           capsys)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"companion run: {tmp_path}/")
    assert says in lines[0], lines[0]


def test_an_unreadable_file_is_one_line(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    status, err = run_main(["run", "--config", str(tmp_path / "none.toml")], capsys)
    assert status == 2
    assert err.strip() == f"companion run: --config {tmp_path / 'none.toml'}: cannot read: " \
                          "No such file or directory"


def test_required_options_may_come_from_the_file_or_are_missing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = write(tmp_path, 'connect = "udpin:127.0.0.1:0"\n')
    status, err = run_main(["run", "--config", str(config)], capsys)
    assert status == 2
    assert err.strip() == ("companion run: --vehicle is required (on the command line, or as "
                           "vehicle in a --config file)")
    args = parse(["--config", str(config), "--vehicle", "rover4ws"])
    resolve_args(args)
    assert args.connect == "udpin:127.0.0.1:0"


def test_a_value_from_the_file_that_a_job_refuses_is_named_by_file_and_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = write(tmp_path, 'vehicle = "copter"\nconnect = "udpin:127.0.0.1:0"\n'
                             'signing_key = "/nonexistent.key"\n')
    status, err = run_main(["run", "--config", str(config), "--mission", "autopilot"], capsys)
    assert status == 2
    assert err.strip() == (f"companion run: {config}:3: signing_key: signing key "
                           "/nonexistent.key: cannot read: No such file or directory")


def test_options_added_to_the_parser_are_keys_without_edits(tmp_path: Path) -> None:
    """What engineers adding flags to `companion run` get: their dests are keys."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--config")
    parser.add_argument("--work", metavar="FILE")
    parser.add_argument("--headlands", action="store_true")
    parser.add_argument("--gap-m", type=float, default=2.0)
    parser.add_argument("--avoid", action="append", default=[])
    parser.add_argument("--verbose", "-v", action="count", default=0)
    parser.add_argument("--side", choices=["left", "right"], default="left")
    defer_defaults(parser)
    config = write(tmp_path, 'work = "w.json"\nheadlands = true\ngap_m = 3\n'
                             'avoid = ["a", "b"]\nverbose = 2\nside = "right"\n')
    args = parser.parse_args(["--config", str(config), "--avoid", "c"])
    resolve_args(args)
    assert (args.work, args.headlands, args.gap_m, args.avoid, args.verbose, args.side) == (
        "w.json", True, 3.0, ["c"], 2, "right")
    args = parser.parse_args(["-vvv"])
    resolve_args(args)
    assert (args.work, args.headlands, args.gap_m, args.avoid, args.verbose, args.side) == (
        None, False, 2.0, [], 3, "left")
    with pytest.raises(ConfigError, match=r"daemon.toml:1: side: 'up' is not one of left, "):
        load_config(write(tmp_path, 'side = "up"\n'), vars(parser.parse_args([]))[
            "_config_options"])


def test_mission_autopilot_reaches_the_mission_jobs(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    config = write(tmp_path, 'connect = "udpin:127.0.0.1:0"\nmission = "autopilot"\n')
    for vehicle in ("copter", "plane"):  # the copter's mission job, the plane's survey
        check_args(parse(["--config", str(config), "--vehicle", vehicle]))
    with pytest.raises(Exception, match="the rover's job drives a route"):
        check_args(parse(["--config", str(config), "--vehicle", "rover4ws"]))
    status, err = run_main(["run", "--vehicle", "copter", "--connect", "udpin:127.0.0.1:0"],
                           capsys)
    assert status == 2 and "or --mission autopilot (the one on board)" in err


def test_the_flavour_asked_for_is_checked_against_the_autopilot(
        capsys: pytest.CaptureFixture[str]) -> None:
    """A PX4 copter answers a daemon configured for ArduPilot: exit 2, one line."""
    autopilot = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1,
                                           source_component=1)
    port = autopilot.port.getsockname()[1]
    stop = threading.Event()

    def answer() -> None:  # heartbeats to whoever was heard, until told to stop
        while not stop.is_set():
            if autopilot.recv_match(blocking=True, timeout=0.2) is not None or \
                    autopilot.last_address is not None:
                autopilot.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR,
                                             mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    try:
        status, err = run_main(["run", "--vehicle", "copter", "--flavour", "ardupilot",
                                "--connect", f"udpout:127.0.0.1:{port}", "--mission",
                                "autopilot", "--status-hz", "0"], capsys)
    finally:
        stop.set()
        thread.join(timeout=5)
        autopilot.close()
    assert status == 2
    assert err.strip().splitlines()[-1] == (f"companion run: --flavour ardupilot: the "
                                            f"autopilot at udpout:127.0.0.1:{port} is px4")
