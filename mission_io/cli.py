"""`mission-io`: validate, convert, upload, download and serve missions.

Exit status: 0 on success; 2 for bad input (the file, the arguments, an address we cannot
listen on), printed as one line `FILE:LINE: message`; 1 when the vehicle refuses or does not
answer (the result is named).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_io.cliargs import OneLineParser, attach_negative_values
from mission_io.errors import (
    LinkError,
    MissionFileError,
    MissionIoError,
    MissionValidationError,
    ProtocolError,
)
from mission_io.files import (
    held_lists,
    holds_one_list,
    read_lists,
    summarize,
    write_lists,
)
from mission_io.link import Endpoint, Link, LinkSettings, open_link, parse_url
from mission_io.mission import CMD_NAV_WAYPOINT, Mission, MissionItem, MissionType
from mission_io.protocol.common import ProtocolTiming
from mission_io.protocol.drivers import download_mission, upload_mission
from mission_io.standalone import StandaloneSettings, serve
from mission_io.survey_cli import add_survey_parser, run_survey

TYPES = {t.name.lower(): t for t in MissionType}
TYPE_CHOICES = "|".join(TYPES)
# HOME_POSITION asked for with MAV_CMD_REQUEST_MESSAGE (common.xml): sent up to this many
# times, this far apart (MAVSDK retries a command every 0.5 s and gives up after ~2 s).
HOME_REQUEST_TRIES = 3
HOME_REQUEST_INTERVAL_S = 0.5


def _int_in(low: int, high: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is not in {low}..{high}")
        return value
    return parse


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} is not a positive number of seconds")
    return value


def _connection(text: str) -> Endpoint:
    try:
        return parse_url(text)
    except LinkError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


#: options whose value may be a negative number (southern latitudes, western longitudes, bearings)
_NUMERIC_OPTIONS = frozenset({"--home", "--angle-deg", "--launch-bearing-deg",
                              "--land-bearing-deg"})
_SYSID = _int_in(1, 255)  # MAVLink system ids (0 is the broadcast address)


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="mission-io", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    p = sub.add_parser("validate", help="check a mission file and summarise it")
    p.add_argument("file")

    p = sub.add_parser("convert", help="convert by extension: .waypoints/.txt, .plan, .geojson")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--type", choices=list(TYPES), default=None, dest="list_type",
                   help="which list of the input to convert (needed when it holds several "
                        "and the output holds one)")

    for name, what in (("upload", "a mission file to a vehicle"),
                       ("download", "the vehicle's mission to a file")):
        p = sub.add_parser(name, help=f"{name} {what}")
        p.add_argument("file")
        p.add_argument("--connect", required=True, type=_connection,
                       help="e.g. udpout:127.0.0.1:14550")
        p.add_argument("--target-system", type=_SYSID, default=None,
                       help="vehicle sysid (default: the first autopilot heard)")
        if name == "upload":
            p.add_argument("--type", choices=list(TYPES), default=None, dest="list_type",
                           help="which list of the file to upload (default: every list it "
                                "holds, mission first, as QGroundControl does)")
        else:
            p.add_argument("--type", "--mission-type", choices=list(TYPES), default="mission",
                           dest="list_type", help="which list to download (default: mission)")
        p.add_argument("--timeout", type=_positive_seconds, default=10.0, dest="timeout_s",
                       help="seconds to wait for the vehicle's heartbeat")
        p.add_argument("--sysid", type=_SYSID, default=255, help="our MAVLink system id")
        p.add_argument("--spin-ms", type=_spin_ms, default=0.0, metavar="MS",
                       help="poll the event loop for up to MS ms after each answer instead of "
                            "blocking (default 0: never; a busy core for a faster transfer)")

    p = sub.add_parser("serve", help="a standalone vehicle-side mission server")
    p.add_argument("--listen", required=True, type=_connection,
                   help="e.g. udpin:127.0.0.1:14550 (port 0: any free port; the line "
                        "'listening on ...' names the one bound)")
    p.add_argument("--sysid", type=_SYSID, default=1)
    p.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot")
    # MISSION_COUNT.count is a uint16 (common.xml)
    p.add_argument("--capacity", type=_int_in(0, 0xFFFF), default=1000,
                   help="items per mission type")

    add_survey_parser(sub)
    return parser


def _spin_ms(text: str) -> float:
    value = float(text)
    if not 0 <= value <= 1000:  # NaN fails too
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of ms in 0..1000")
    return value


async def _find_vehicle(link: Link, target_system: int | None, timeout_s: float
                        ) -> tuple[tuple[int, int], int]:
    """The first autopilot heard (component 1, as MAVSDK requires), and its MAV_AUTOPILOT."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    source = (target_system or 0, 1)  # sysid 0 is the link's wildcard
    max_age_s = 3.0  # a heartbeat heard while the link opened counts, then only new ones
    try:
        while True:
            heard = await link.wait_heartbeat(source, timeout_s=max(deadline - loop.time(), 0),
                                              max_age_s=max_age_s)
            heartbeat = link.peers[heard].heartbeat
            if heartbeat is not None and heartbeat.mav_type != mavlink.MAV_TYPE_GCS:
                return heard, heartbeat.autopilot
            max_age_s = 0.0
    except TimeoutError:
        raise ProtocolError("TIMEOUT", f"no vehicle heartbeat within {timeout_s:g} s") from None


async def _home_position(link: Link, target: tuple[int, int]) -> MissionItem | None:
    """The vehicle's HOME_POSITION as a home item (NAV_WAYPOINT, frame 0: AMSL, as Mission
    Planner writes home), asked for with MAV_CMD_REQUEST_MESSAGE; None if it never comes."""
    with link.subscribe(["HOME_POSITION"], source=target) as sub:
        for confirmation in range(HOME_REQUEST_TRIES):
            link.send(mavlink.MAVLink_command_long_message(
                target[0], target[1], mavlink.MAV_CMD_REQUEST_MESSAGE, confirmation,
                float(mavlink.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0))
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(HOME_REQUEST_INTERVAL_S):
                    home = await sub.get()
                    # HOME_POSITION: latitude/longitude degE7, altitude mm above MSL
                    return MissionItem(0, 0, CMD_NAV_WAYPOINT, x=home.latitude / 1e7,
                                       y=home.longitude / 1e7, z=home.altitude / 1000.0)
    return None


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr)


def _the_list(lists: dict[MissionType, Mission], wanted: MissionType | None, source: str,
              target: str) -> Mission:
    """The one list of `lists` to write to a one-list file (or to upload on its own)."""
    if wanted is not None:
        if wanted not in lists or (wanted != MissionType.MISSION and not lists[wanted].items):
            raise MissionFileError(source, None, f"holds no {wanted.name.lower()} list")
        return lists[wanted]
    held = held_lists(lists)
    if len(held) > 1:
        what = ", ".join(f"{t.name.lower()} ({len(lists[t].body)} items)" for t in held)
        raise MissionFileError(source, None, f"holds several lists: {what}; {target} holds "
                               f"one: choose it with --type {TYPE_CHOICES}")
    return lists[held[0]] if held else next(iter(lists.values()))


async def _upload(args: argparse.Namespace) -> str:
    lists = read_lists(args.file)
    wanted = None if args.list_type is None else TYPES[args.list_type]
    if wanted is not None or len(held_lists(lists)) <= 1:
        chosen = [_the_list(lists, wanted, args.file, "")]
    else:
        chosen = [lists[t] for t in held_lists(lists)]
    for mission in chosen:
        for warning in mission.warnings:
            _warn(warning)
    done = []
    settings = LinkSettings(system_id=args.sysid, spin_s=args.spin_ms / 1000)
    async with open_link(args.connect, settings) as link:
        target, autopilot = await _find_vehicle(link, args.target_system, args.timeout_s)
        for mission in chosen:
            # Home is explicit: PX4 wants no home item, ArduPilot keeps it at seq 0
            # (docs: README "Home is handled explicitly").
            px4 = autopilot == mavlink.MAV_AUTOPILOT_PX4
            wire = mission.to_px4() if px4 else mission.to_ardupilot()
            await upload_mission(link, target, wire.items, wire.mission_type, ProtocolTiming())
            done.append(f"{len(wire.items)} {wire.mission_type.name.lower()} items")
    return f"uploaded {' + '.join(done)} to system {target[0]}"


async def _download(args: argparse.Namespace) -> str:
    mtype = TYPES[args.list_type]
    settings = LinkSettings(system_id=args.sysid, spin_s=args.spin_ms / 1000)
    async with open_link(args.connect, settings) as link:
        target, autopilot = await _find_vehicle(link, args.target_system, args.timeout_s)
        items = await download_mission(link, target, mtype)
        px4 = autopilot == mavlink.MAV_AUTOPILOT_PX4
        home = None
        if mtype == MissionType.MISSION and px4:
            # PX4 keeps no home item; the file's home row comes from HOME_POSITION.
            home = await _home_position(link, target)
            if home is None:
                _warn(f"home position unknown (no HOME_POSITION from system {target[0]} "
                      f"within {HOME_REQUEST_TRIES * HOME_REQUEST_INTERVAL_S:g} s): the home "
                      "row is 0, 0, 0")
    if mtype != MissionType.MISSION:
        mission = Mission.from_items(items, mission_type=mtype)
    elif px4:
        mission = Mission.from_items(items, mission_type=mtype)
        if home is not None:
            mission = mission.to_ardupilot(home)
    else:
        # ArduPilot sends its home as item 0, a NAV_WAYPOINT
        home_at_seq0 = bool(items) and items[0].command == CMD_NAV_WAYPOINT
        if items and not home_at_seq0:
            _warn(f"item 0 from system {target[0]} is command {items[0].command}, not a "
                  "NAV_WAYPOINT home: kept as a mission item")
        mission = Mission.from_items(items, mission_type=mtype, home_at_seq0=home_at_seq0)
    write_lists({mtype: mission}, args.file)
    return f"downloaded {len(items)} {mtype.name.lower()} items to {args.file}"


def _convert(args: argparse.Namespace) -> str:
    lists = read_lists(args.input)
    wanted = None if args.list_type is None else TYPES[args.list_type]
    if holds_one_list(args.output):
        chosen = _the_list(lists, wanted, args.input, args.output)
        out = {chosen.mission_type: chosen}
    else:
        out = lists if wanted is None else {wanted: _the_list(lists, wanted, args.input, "")}
    for mission in out.values():
        for warning in mission.warnings:
            _warn(warning)
    try:
        write_lists(out, args.output)
    except MissionValidationError as exc:  # what the output format cannot hold, by seq
        raise MissionFileError(args.input, None, f"{exc} (writing {args.output})") from None
    return f"wrote {args.output} (" + ", ".join(
        f"{len(m.items)} {t.name.lower()} items" for t, m in out.items()) + ")"


def _serve(args: argparse.Namespace) -> int:
    settings = StandaloneSettings(system_id=args.sysid, autopilot=args.autopilot,
                                  capacity=args.capacity)

    def ready(link: Link, server: object) -> None:
        # Printed once the endpoint is open, with the port it bound (port 0: any free one),
        # so "listening" is true when it is read.
        endpoint = link.endpoint
        bound = link.local_address
        if bound is not None:
            endpoint = Endpoint(endpoint.kind, host=endpoint.host, port=int(bound[1]))
        print(f"mission server: system {args.sysid} component 1 as {args.autopilot}, "
              f"listening on {endpoint.url} (Ctrl-C stops)", flush=True)

    try:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(serve(args.listen, settings, on_ready=ready))
    except LinkError as exc:  # e.g. the port is in use: an argument we cannot honour
        print(f"mission-io: {exc}", file=sys.stderr)
        return 2
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.command == "validate":
        lists = read_lists(args.file)
        summaries = []
        for mission in lists.values():
            for warning in mission.warnings:
                _warn(warning)
            summaries.append(summarize(mission).format())
        print("\n\n".join(summaries))
        return 0
    if args.command == "convert":
        print(_convert(args))
        return 0
    if args.command in ("upload", "download"):
        runner = _upload if args.command == "upload" else _download
        print(asyncio.run(runner(args)))
        return 0
    if args.command == "serve":
        return _serve(args)
    if args.command == "survey":
        return run_survey(args)
    raise AssertionError(args.command)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(
        attach_negative_values(sys.argv[1:] if argv is None else argv, _NUMERIC_OPTIONS))
    try:
        return _run(args)
    except MissionFileError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except (LinkError, ProtocolError) as exc:  # the vehicle cannot be reached or refused
        print(f"mission-io: {exc}", file=sys.stderr)
        return 1
    except MissionIoError as exc:
        print(f"mission-io: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unreadable file, ...
        print(f"mission-io: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
