"""`sitl`: a simulated plane, copter or 4WS rover behind a MAVLink autopilot endpoint.

    sitl --vehicle plane|copter|rover4ws --autopilot ardupilot|px4 --connect URL [--sysid N]
         [--home LAT,LON,ALT[,HEADING]] [--wind SPEED,DIR --turbulence SIGMA]
         [--terrain FILE|parcel-f]
         [--speedup K | --lockstep [--spin-ms MS]] [--clock-group HOST:PORT]
         [--seed N] [--record run.tlog] [--param NAME=VALUE ...] [--signing-key FILE]
    sitl clock-group --members N [--listen HOST:PORT] ...   (see sitl.clockgroup.cli)

With --signing-key (a file of 32 bytes, or 64 hex digits) it speaks MAVLink 2 signed, as an
ArduPilot with signing set up: everything it sends is signed, and a frame that is not signed
with that key (an unsigned command, a wrong key, a replay) is refused — it has no effect — and
logged on stderr (the first of each kind and sender; the stop line gives the count).

With --clock-group the vehicle steps one simulated time together with the other members of the
group that `sitl clock-group` coordinates (docs/architecture.md, "One time for several
vehicles"), and its --record tlog is stamped with simulated time.

It prints one line saying what it is and where it talks, runs until Ctrl-C (SIGINT) or SIGTERM,
then prints how long it ran. Exit status: 0 after a clean stop, 1 if the vehicle crashed
(STATUSTEXT "CRASH: ..." was sent), 2 for bad arguments or a port in use (one line on stderr),
3 for an internal error (a bug: one line `sitl: internal error: ...`, then the traceback).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

from mission_io.cliargs import attach_negative_values
from mission_io.errors import LinkError, SigningKeyError
from mission_io.link import Endpoint, describe_frame, parse_url, read_signing_key
from sitl.autopilot.core import Autopilot, AutopilotSettings
from sitl.autopilot.endpoint import RunResult, run_autopilot
from sitl.autopilot.modes import Flavour, VehicleKind
from sitl.clock import ClockSettings
from sitl.clockgroup.member import parse_group_address
from sitl.environment import GeoTiffTerrain, Terrain, WindParams, parcel_f_hillside
from sitl.errors import ClockGroupError, SitlError, UsageError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def _floats(text: str, what: str, counts: tuple[int, ...]) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{what}: {text!r} is not a comma-separated list of numbers") from None
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{what}: expected {' or '.join(map(str, counts))} finite numbers, "
                         f"got {text!r}")
    return values


#: options whose value is a number or a comma-separated list of numbers
_NUMERIC_OPTIONS = frozenset({"--home", "--wind", "--turbulence", "--speedup", "--spin-ms",
                              "--seed", "--sysid"})
def _home(text: str) -> dict[str, float | None]:
    """--home LAT,LON[,ALT[,HEADING]]: ALT may be left empty (`LAT,LON,,HEADING`), as it is
    with a DEM, where the ground gives it."""
    parts = text.split(",")
    if len(parts) not in (2, 3, 4):
        raise UsageError(f"--home: expected LAT,LON[,ALT[,HEADING_DEG]], got {text!r}")
    values: list[float | None] = []
    for index, part in enumerate(parts):
        if index == 2 and part.strip() == "" and len(parts) == 4:
            values.append(None)
            continue
        try:
            value = float(part)
        except ValueError:
            raise UsageError(f"--home: {part!r} in {text!r} is not a number") from None
        if not math.isfinite(value):
            raise UsageError(f"--home: {part!r} in {text!r} is not a finite number")
        values.append(value)
    lat, lon = values[0], values[1]
    assert lat is not None and lon is not None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise UsageError(f"--home: {text!r} is not a latitude,longitude")
    heading = values[3] if len(values) == 4 else None
    return {"home_lat_deg": lat, "home_lon_deg": lon,
            "home_alt_m": values[2] if len(values) >= 3 else None,
            "home_heading_deg": None if heading is None else heading % 360.0}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sitl", description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", required=True, choices=[k.value for k in VehicleKind])
    parser.add_argument("--autopilot", required=True, choices=[f.value for f in Flavour])
    parser.add_argument("--connect", required=True, metavar="URL",
                        help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:, tcpin:, udp:// ...")
    parser.add_argument("--sysid", type=int, default=1, metavar="N")
    parser.add_argument("--home", metavar="LAT,LON,ALT[,HEADING]",
                        help="degrees, degrees, metres AMSL (ALT only without --terrain; "
                             "may be empty), the heading the vehicle stands on (degrees from "
                             "north; a plane is launched on it)")
    parser.add_argument("--wind", metavar="SPEED,DIR",
                        help="m/s, degrees it blows from (a negative SPEED blows from DIR+180)")
    parser.add_argument("--turbulence", metavar="SIGMA[,SIGMA_V,SIGMA_W]",
                        help="Dryden turbulence intensity, m/s: one for all three axes, or "
                             "along-wind, cross-wind, vertical (e.g. 1,0,0: gusts along "
                             "--wind's direction only)")
    parser.add_argument("--terrain", metavar="FILE",
                        help="GeoTIFF DEM (m AMSL), or 'parcel-f' for the built-in hillside")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--speedup", type=float, metavar="K")
    pace.add_argument("--lockstep", action="store_true")
    parser.add_argument("--spin-ms", type=float, default=0.0, metavar="MS",
                        help="lockstep: poll for the answer this long before blocking "
                             "(default 0: never; a poll keeps a core busy)")
    parser.add_argument("--clock-group", metavar="HOST:PORT",
                        help="step together with the other vehicles of the clock group "
                             "whose coordinator (`sitl clock-group`) listens there")
    parser.add_argument("--seed", type=int, default=0, metavar="N")
    parser.add_argument("--record", metavar="FILE.tlog")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="initial parameter value (repeatable)")
    parser.add_argument("--signing-key", metavar="FILE",
                        help="MAVLink 2 signing: refuse what is not signed with this key "
                             "(a file of 32 bytes, or 64 hex digits)")
    return parser


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The command line parsed (`UsageError` for bad input); negative numbers are values."""
    return build_parser().parse_args(attach_negative_values(argv, _NUMERIC_OPTIONS))


def settings_from_args(args: argparse.Namespace) -> AutopilotSettings:
    try:
        parse_url(args.connect)
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    if not 1 <= args.sysid <= 255:
        raise UsageError(f"--sysid must be 1..255, not {args.sysid}")
    home: dict[str, float | None] = {}
    if args.home is not None:
        home = _home(args.home)
    wind = None
    if args.wind is not None or args.turbulence is not None:
        speed, direction = (_floats(args.wind, "--wind", (2,)) if args.wind is not None
                            else (0.0, 0.0))
        if speed < 0:  # a negative speed blows the other way: from DIR + 180
            speed, direction = -speed, direction + 180.0
        direction %= 360.0
        sigmas = (_floats(args.turbulence, "--turbulence", (1, 3))
                  if args.turbulence is not None else [0.0])
        if min(sigmas) < 0:
            raise UsageError(f"--turbulence must be >= 0, not {args.turbulence}")
        sigma = (sigmas[0],) * 3 if len(sigmas) == 1 else (sigmas[0], sigmas[1], sigmas[2])
        wind = WindParams(speed_m_s=speed, from_deg=direction,
                          sigma_m_s=sigma, turbulence_from_deg=direction)
    if args.speedup is not None and not (math.isfinite(args.speedup) and args.speedup > 0):
        raise UsageError(f"--speedup must be > 0, not {args.speedup}")
    if args.spin_ms != 0 and not args.lockstep:
        raise UsageError("--spin-ms needs --lockstep")
    if not (math.isfinite(args.spin_ms) and 0 <= args.spin_ms < 1000):
        raise UsageError(f"--spin-ms must be in 0..1000, not {args.spin_ms:g}")
    clock = (ClockSettings(mode="lockstep", spin_s=args.spin_ms / 1000) if args.lockstep
             else ClockSettings(mode="speedup", speedup=args.speedup) if args.speedup
             else ClockSettings())
    terrain: Terrain | None = None
    if args.terrain is not None:
        terrain = (parcel_f_hillside() if args.terrain == "parcel-f"
                   else GeoTiffTerrain.open(args.terrain))
    params = []
    for text in args.param:
        name, sep, value = text.partition("=")
        try:
            params.append((name.strip(), float(value)))
        except ValueError:
            raise UsageError(f"--param: {text!r} is not NAME=NUMBER") from None
        if not sep:
            raise UsageError(f"--param: {text!r} is not NAME=NUMBER")
    try:
        return AutopilotSettings(
            vehicle=VehicleKind(args.vehicle), flavour=Flavour(args.autopilot),
            system_id=args.sysid, terrain=terrain, wind=wind, seed=args.seed, clock=clock,
            params=tuple(params), **home)  # type: ignore[arg-type]
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def describe(settings: AutopilotSettings, url: str,
             bound: tuple[str, int] | None = None, signed: bool = False) -> str:
    """The line `sitl` prints once its endpoint is open. A listener says `listening on
    KIND:HOST:PORT` with the address it is bound to (`bound`; port 0 on the command line
    becomes the port the OS chose)."""
    endpoint = parse_url(url)
    if endpoint.kind in ("udpin", "tcpin"):
        if bound is not None:
            endpoint = Endpoint(endpoint.kind, bound[0], bound[1])
        where = f"listening on {endpoint.url}"
    else:
        where = f"connecting {url}"
    clock = settings.clock
    pace = "lockstep" if clock.mode == "lockstep" else f"speed-up {clock.rate:g}"
    return (f"sitl: {settings.vehicle.value} as {settings.flavour.value}, system "
            f"{settings.system_id}, {where} ({pace}{', signed' if signed else ''})")


def signing_key_from_args(args: argparse.Namespace) -> bytes | None:
    if args.signing_key is None:
        return None
    try:
        return read_signing_key(args.signing_key)
    except SigningKeyError as exc:
        raise UsageError(f"--signing-key: {exc}") from None


class Refusals:
    """Frames refused for their signature: the first of each kind and sender logged on stderr
    (at most `MAX_LOGGED` kinds, so a chatty unsigned peer cannot flood it), all counted."""

    MAX_LOGGED = 20

    def __init__(self) -> None:
        self.count = 0
        self._seen: set[str] = set()

    def __call__(self, frame: bytes) -> None:
        self.count += 1
        what = describe_frame(frame)
        if what in self._seen or len(self._seen) > self.MAX_LOGGED:
            return
        self._seen.add(what)
        tail = ("" if len(self._seen) <= self.MAX_LOGGED
                else "; further kinds are counted, not logged")
        print(f"sitl: refused {what}: signing is on{tail}", file=sys.stderr, flush=True)


def clock_group_from_args(args: argparse.Namespace) -> tuple[str, int] | None:
    if args.clock_group is None:
        return None
    try:
        return parse_group_address(args.clock_group)
    except ClockGroupError as exc:
        raise UsageError(str(exc)) from None


async def _run(ap: Autopilot, url: str, record: str | None,
               group: tuple[str, int] | None = None, signing_key: bytes | None = None,
               refusals: Refusals | None = None) -> RunResult | None:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    stopping = False

    def stop() -> None:
        nonlocal stopping
        stopping = True
        task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop)
    result: RunResult | None = None
    try:
        result = await run_autopilot(
            ap, url, tlog_path=record, clock_group=group, signing_key=signing_key,
            on_signing_reject=refusals,
            on_ready=lambda link: print(describe(ap.settings, url, link.local_address,
                                                 signing_key is not None), flush=True))
    except asyncio.CancelledError:
        if not stopping:
            raise
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "clock-group":
        from sitl.clockgroup.cli import main as clock_group_main
        return clock_group_main(argv[1:])
    try:
        args = parse_args(argv)
        settings = settings_from_args(args)
        group = clock_group_from_args(args)
        signing_key = signing_key_from_args(args)
        ap = Autopilot(settings)
    except (UsageError, SitlError, ValueError, OSError) as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    refusals = Refusals()
    try:
        asyncio.run(_run(ap, args.connect, args.record, group, signing_key, refusals))
    except (LinkError, ClockGroupError) as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C during shutdown
        pass
    except Exception as exc:  # a bug in the simulator: say so, with the traceback
        print(f"sitl: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        traceback.print_exception(exc, file=sys.stderr)
        return 3
    with contextlib.suppress(Exception):
        sim = ap.clock.time_s
        print(f"sitl: stopped after {sim:.1f} s simulated"
              + (", vehicle crashed" if ap.crashed else "")
              + (f", {refusals.count} frame(s) refused for their signature"
                 if signing_key is not None else ""), flush=True)
    return 1 if ap.crashed else 0


if __name__ == "__main__":
    sys.exit(main())
