"""`companion run`: connect to one vehicle, run its job, leave it in the autopilot's hands.

    companion run --vehicle plane|copter|rover4ws --connect URL [--mission FILE|autopilot]
                  [--map DIR] [--terrain FILE|parcel-f] [--controller NAME] [--out DIR]
                  [--timeout S] [--max-time-s S] [--flavour ardupilot|px4]
                  [--signing-key FILE | --no-signing] [--status-hz HZ] [--heartbeat-hz HZ]
    companion run --config FILE.toml [any flag above, which wins over the file]

As a vehicle's daemon (docs/daemon.md): the settings may come from a TOML file whose keys are
the options' dests (`companion.config`); MAVLink 2 signing is on for every link that is not
loopback unless --no-signing (`signing_secret`); once connected it logs key=value events and a
status line on stderr (`companion.runlog`); `--mission autopilot` flies the mission on board,
and a mission job that finds its mission under way follows it on from MISSION_CURRENT.

Exit status: 0 when the job is done and the vehicle is back in the autopilot's hands; 1 when
it was aborted (the reason in one line on stderr); 2 for bad input (one line, no traceback).

Jobs built so far:

- ``--vehicle copter --mission FILE`` uploads the mission, arms, flies it in the autopilot's
  mission mode (AUTO / AUTO.MISSION) and waits for its end (the last item reached; landed and
  disarmed when it ends in a landing).
- ``--vehicle plane [--mission FILE] [--terrain FILE|parcel-f] [--controller trmpc|mpc]``:
  the terrain-following survey (`companion.jobs.plane_survey`): uploads the mission (without
  one, flies the mission on board), arms, lets the autopilot take off in AUTO, takes over at
  the survey's first waypoint with guidance and the tube MPC (`trmpc`, the default) or the
  plain MPC (`mpc`) at the ODOMETRY rate (PX4: OFFBOARD + SET_ACTUATOR_CONTROL_TARGET;
  ArduPilot: MANUAL + RC_CHANNELS_OVERRIDE), hands back to AUTO at DO_LAND_START for the
  landing, and is done once landed and disarmed. `--terrain` is the ground the metrics give
  heights above (and what terrain-relative mission items are relative to).

- ``--vehicle copter --map DIR [--route DIR]`` (without --mission) flies the quadrotor's
  in-row flight under the companion's MPC and lands at home: `companion.jobs.copter_run`;
  ``--work FILE`` flies a work order's lanes, holding short of each headland until the gate
  grants it (``--headlands HOST:PORT``; alone in the field without).
- ``--vehicle rover4ws --map DIR [--route DIR]`` plans the rover's route through the map from
  wherever the rover stands (or drives the `companion plan` folder `--route`, which must start
  there), uploads its route.waypoints mission, drives it offboard — per-axle steering and
  per-wheel speeds in SET_ACTUATOR_CONTROL_TARGET, the paper's steering law and wheel-speed
  QP — and hands it back to HOLD (`companion.jobs.rover`); done (exit 0) when every lane of the
  route was driven. ``--lanes N`` drives only the route's first N lanes; ``--controller
  equal-wheels`` drives every wheel at the CoG speed instead of the QP's (the baseline it is
  compared with); ``--seed`` is the planner's. ``--work FILE`` (a work order,
  `companion.coop.work`) drives exactly its lanes in its order from their entry sides, on a
  route planned from where the rover stands, and parks in the last lane short of its
  headland; ``--headlands HOST:PORT`` passes every headland through that gate
  (`companion.jobs.rover_gate`: asked for ahead, stopped short of it in the lane until
  granted, released once inside the next lane); without it every headland is open.

Throughout, the offboard runner answers every state (stamp-only while the autopilot flies), so
a lockstep SITL stays in lockstep from take-off to landing.

`--out DIR` gets `run.tlog` (every message sent and received, as MAVExplorer and Mission
Planner read it), `telemetry.csv` (the state stream: one row per ODOMETRY; the plane's adds
the controller's columns on the states it commanded) and `metrics.json` (outcome, durations,
states answered and missed, mode changes; the plane's survey: per lane the tracking errors,
cross-track error, constraint violations, solve times and fallbacks; the rover's cross-track
errors, clearances, slip, steering, solve times), and the pictures: the plane's track_3d.png,
references.png and inputs.png, the rover's track.png, states.png, steering.png, wheels.png
and, when it planned, the route folder route/ (the rover's telemetry.csv is one row per
control step, `companion.jobs.rover_outputs`); each is written beside its name and
renamed into place when the run ends, so no half-written file is left behind.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import dataclasses
import json
import math
import os
import secrets
import signal
import sys
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from companion.config import ConfigError, defer_defaults, given_by, resolve_args
from companion.coop.client import GateLostError, headland_gate
from companion.coop.wire import GateWireError, parse_address
from companion.coop.work import WorkOrder, WorkOrderError, read_work_order
from companion.errors import CompanionError, VehicleError
from companion.jobs.mission import MissionJobError, MissionReport, fly_mission
from companion.jobs.plane_survey import (
    SurveyJobError,
    SurveyJobSettings,
    SurveyReport,
    check_survey_mission,
    fly_survey,
)
from companion.jobs.rover import (
    RoverJobError,
    RoverJobSettings,
    RoverReport,
    RoverRouteMismatch,
    drive_route,
)
from companion.jobs.rover_metrics import map_track, rover_metrics
from companion.jobs.rover_outputs import telemetry_csv
from companion.jobs.rover_plots import pictures
from companion.jobs.rover_route import RouteFileError, RoverRoute
from companion.jobs.survey_control import StepRecord
from companion.jobs.survey_outputs import (
    CONTROL_COLUMNS,
    control_row,
    survey_section,
    write_pictures,
)
from companion.planning.errors import PlanningError
from companion.planning.mapdata import VineyardMap, load_map
from companion.runlog import RunLog
from companion.services.offboard import JobOutcome, OffboardRunner, RunnerSettings
from companion.vehicle import Vehicle, VehicleSettings, open_vehicle
from mission_io.atomic import write_bytes_atomic, write_text_atomic
from mission_io.errors import LinkError, MissionIoError, ProtocolError, SigningKeyError
from mission_io.files import read_mission
from mission_io.link import Link, parse_url, read_signing_key
from mission_io.mission import Mission
from mission_io.modes import Flavour, VehicleKind
from mission_io.terrain import Terrain, open_terrain

Message = Any
PLANE_CONTROLLERS = ("trmpc", "mpc")
#: --controller for the rover: its wheel speeds (companion.jobs.rover_link.WHEEL_MODES)
ROVER_CONTROLLERS = {"wheel-qp": "qp", "equal-wheels": "equal"}
_CSV_COLUMNS = ("time_s", "north_m", "east_m", "down_m", "qw", "qx", "qy", "qz", "vx_m_s",
                "vy_m_s", "vz_m_s", "rollspeed_rad_s", "pitchspeed_rad_s", "yawspeed_rad_s",
                "mode", "armed")


class RunInputError(CompanionError, ValueError):
    """Bad input to `companion run`: exit status 2, the message in one line."""


def add_run_command(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "run", help="run a vehicle's job over MAVLink, then hand it back to its autopilot",
        description=__doc__.splitlines()[0])
    parser.add_argument("--config", metavar="FILE.toml", help="settings in a TOML file "
                        "(docs/daemon.md); flags given here override it")
    parser.add_argument("--vehicle", required=True, choices=[k.value for k in VehicleKind])
    parser.add_argument("--connect", required=True, metavar="URL",
                        help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:, serial, udp:// ...")
    parser.add_argument("--flavour", choices=[f.value for f in Flavour],
                        help="the autopilot expected (default: whichever answers); another is "
                             "refused")
    parser.add_argument("--signing", action=argparse.BooleanOptionalAction,
                        help="MAVLink 2 signing (default: on for a link that is not loopback; "
                             "on with --signing-key)")
    parser.add_argument("--signing-key", metavar="FILE", help="the signing key: a file of 32 "
                        "bytes, or of 64 hex digits")
    parser.add_argument("--mission", metavar="FILE", help=".waypoints or .plan, or 'autopilot': "
                        "fly the mission already on the autopilot (downloaded)")
    parser.add_argument("--map", metavar="DIR", help="a `companion map build` directory")
    parser.add_argument("--route", metavar="DIR", help="rover, copter: a `companion plan` "
                        "folder to follow (default: plan from the map)")
    parser.add_argument("--lanes", type=int, metavar="N",
                        help="rover, copter: only the route's first N lanes")
    parser.add_argument("--work", metavar="FILE",
                        help="rover, copter: a work order (companion.work/1): the lanes to "
                        "work, in order")
    parser.add_argument("--headlands", metavar="HOST:PORT",
                        help="rover, copter: the headland gate's address (companion field "
                        "serves it)")
    parser.add_argument("--seed", type=int, default=1, metavar="N",
                        help="rover: the planner's random seed (default 1)")
    parser.add_argument("--return-agl-m", type=float, default=3.0, metavar="M",
                        help="copter: the return home's height above the terrain (default 3)")
    parser.add_argument("--terrain", metavar="FILE", help="GeoTIFF DEM, or 'parcel-f'")
    parser.add_argument("--controller", metavar="NAME", help="the offboard controller (plane: "
                        "trmpc, the default, or mpc; rover: wheel-qp, the default, or "
                        "equal-wheels)")
    parser.add_argument("--out", metavar="DIR", help="where run.tlog, telemetry.csv and "
                        "metrics.json go")
    parser.add_argument("--timeout", type=float, default=10.0, dest="timeout_s", metavar="S",
                        help="seconds to wait for the autopilot's heartbeat (default 10)")
    parser.add_argument("--max-time-s", type=float, default=3600.0, metavar="S",
                        help="give the job up after this much vehicle time (default 3600)")
    parser.add_argument("--status-hz", type=float, default=1.0, metavar="HZ",
                        help="the status line's rate on stderr (default 1; 0: none)")
    parser.add_argument("--heartbeat-hz", type=float, default=1.0, metavar="HZ",
                        help="our own HEARTBEAT's rate (default 1)")
    parser.set_defaults(handler=run_command)
    return defer_defaults(parser)  # last: every option above is a --config key


#: --mission's value for the mission already on the autopilot
ON_BOARD = "autopilot"


@dataclass(frozen=True)
class LinkInputs:
    """How `companion run` talks to its autopilot, from the (resolved) arguments."""

    url: str
    timeout_s: float
    signing_key: bytes | None
    heartbeat_hz: float
    status_hz: float
    flavour: Flavour | None

    def vehicle_settings(self, tlog_part: Path | None) -> VehicleSettings:
        return VehicleSettings(connect_timeout_s=self.timeout_s,
                               heartbeat_rate_hz=self.heartbeat_hz,
                               signing_key=self.signing_key,
                               tlog_path=os.fspath(tlog_part) if tlog_part is not None else None)

    def check(self, vehicle: Vehicle, kind: VehicleKind) -> None:
        """The autopilot heard is the one asked for: `RunInputError` otherwise."""
        if vehicle.kind is not kind:
            raise RunInputError(f"--vehicle {kind.value}: the autopilot at {self.url} is a "
                                f"{vehicle.kind.value}")
        if self.flavour is not None and vehicle.flavour is not self.flavour:
            raise RunInputError(f"--flavour {self.flavour.value}: the autopilot at {self.url} "
                                f"is {vehicle.flavour.value}")


def signing_secret(args: argparse.Namespace) -> bytes | None:
    """The signing policy: the key to sign with, or None for an unsigned link. On with a key
    (--signing-key), or asked for (--signing), and by default on every link that is not
    loopback, where it then needs a key; off only when disabled (--no-signing)."""
    endpoint = parse_url(args.connect)
    if args.signing is False:
        if args.signing_key is not None:
            raise RunInputError(f"{given_by(args, 'signing_key')} with "
                                f"{given_by(args, 'signing')} off: give one or the other")
        return None
    if args.signing_key is not None:
        try:
            return read_signing_key(args.signing_key)
        except SigningKeyError as exc:
            raise RunInputError(f"{given_by(args, 'signing_key')}: {exc}") from None
    why = ("signing is on (--signing)" if args.signing else
           f"{endpoint} is not a loopback link, so MAVLink 2 signing is on")
    if args.signing or not endpoint.is_loopback:
        raise RunInputError(f"--connect: {why}: give --signing-key FILE (32 bytes, or 64 hex "
                            "digits) or, to fly unsigned, --no-signing")
    return None


def resolve(args: argparse.Namespace) -> LinkInputs:
    """The --config file and the defaults put in place (`companion.config.resolve_args`), the
    link's settings checked, the signing key read; `ConfigError`/`RunInputError` otherwise.
    Every job calls it first (again is free)."""
    resolve_args(args)
    cached: LinkInputs | None = getattr(args, "_link_inputs", None)
    if cached is not None:
        return cached
    try:
        parse_url(args.connect)
    except LinkError as exc:
        raise RunInputError(f"{given_by(args, 'connect')}: {exc}") from None
    for dest in ("timeout_s", "max_time_s", "heartbeat_hz"):
        value = getattr(args, dest)
        if not (math.isfinite(value) and value > 0):
            raise RunInputError(f"{given_by(args, dest)} must be a number > 0, not {value!r}")
    if not (math.isfinite(args.status_hz) and args.status_hz >= 0):
        raise RunInputError(f"{given_by(args, 'status_hz')} must be a number >= 0, not "
                            f"{args.status_hz!r}")
    inputs = LinkInputs(args.connect, args.timeout_s, signing_secret(args), args.heartbeat_hz,
                        args.status_hz, Flavour(args.flavour) if args.flavour else None)
    args._link_inputs = inputs
    return inputs


@dataclass(frozen=True)
class _Inputs:
    vehicle: VehicleKind
    url: str
    mission_path: str | None
    mission: Mission | None
    out: Path | None
    timeout_s: float
    max_time_s: float
    warnings: tuple[str, ...]
    controller: str | None = None
    terrain: Terrain | None = None
    rover: _RoverInputs | None = None
    link: LinkInputs | None = None


@dataclass(frozen=True, eq=False)
class _RoverInputs:
    map: VineyardMap
    route: RoverRoute | None
    settings: RoverJobSettings
    work: WorkOrder | None = None
    work_path: str | None = None
    headlands: str | None = None  # the gate's HOST:PORT


def _out_dir(args: argparse.Namespace) -> Path | None:
    out = None
    if args.out is not None:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise RunInputError(f"--out {args.out}: exists and is not a directory")
    return out


def _check_link_and_times(args: argparse.Namespace) -> None:
    try:
        parse_url(args.connect)
    except LinkError as exc:
        raise RunInputError(f"--connect: {exc}") from None
    for name, value in (("--timeout", args.timeout_s), ("--max-time-s", args.max_time_s)):
        if not (math.isfinite(value) and value > 0):
            raise RunInputError(f"{name} must be a number > 0, not {value!r}")


def _rover_inputs(args: argparse.Namespace) -> _Inputs:
    """The rover's job: --map (and --route) read and checked before connecting."""
    _check_link_and_times(args)
    if args.mission is not None:
        raise RunInputError("--mission: the rover's job drives a route through --map (planned "
                            "from where it stands, or --route DIR), not a mission file")
    if args.map is None:
        raise RunInputError("--vehicle rover4ws needs --map DIR (a `companion map build` "
                            "folder)")
    controller = args.controller or "wheel-qp"
    if controller not in ROVER_CONTROLLERS:
        raise RunInputError(f"--controller {controller}: the rover's are "
                            f"{', '.join(ROVER_CONTROLLERS)}")
    if args.lanes is not None and args.lanes < 1:
        raise RunInputError(f"--lanes must be >= 1, not {args.lanes}")
    warnings = []
    if args.terrain is not None:
        warnings.append("--terrain is not used by the rover's job (the map is its ground)")
    out = _out_dir(args)
    vmap = load_map(args.map)  # MapFolderError: path: what
    if vmap.crs is None:
        raise RunInputError(f"--map {args.map}: the map has no CRS (local metres): the "
                            "rover's position cannot be put on it")
    route = RoverRoute.load(args.route) if args.route is not None else None
    if route is not None and route.crs != vmap.crs:
        raise RunInputError(f"--route {args.route}: its CRS {route.crs.to_string()} is not "
                            f"the map's ({vmap.crs.to_string()})")
    if route is not None and args.lanes is not None and args.lanes > len(route.lanes):
        raise RunInputError(f"--lanes {args.lanes}: the route has {len(route.lanes)} lanes")
    mission = None
    if route is not None:  # its mission goes to the autopilot too (MissionIoError: file:line)
        folder = Path(args.route)
        mission = read_mission(folder / "route.waypoints" if folder.is_dir()
                               else folder.with_name("route.waypoints"))
    work = _work_order(args, vmap)
    settings = RoverJobSettings(wheels=ROVER_CONTROLLERS[controller], seed=args.seed,
                                lanes=args.lanes)
    return _Inputs(VehicleKind.ROVER4WS, args.connect, None, mission, out, args.timeout_s,
                   args.max_time_s, tuple(warnings),
                   rover=_RoverInputs(vmap, route, settings, work, args.work, args.headlands))


def _work_order(args: argparse.Namespace, vmap: VineyardMap) -> WorkOrder | None:
    """--work (and --headlands) for the rover: the order read and its lanes checked against
    the map; RunInputError (or the file's own WorkOrderError) for the first problem."""
    if args.work is None:
        if args.headlands is not None:
            raise RunInputError("--headlands gates a work order's lanes: give --work FILE")
        return None
    for name, value in (("--route", args.route), ("--lanes", args.lanes)):
        if value is not None:
            raise RunInputError(f"{name}: with --work the rover drives the work order's lanes "
                                "on a route planned from where it stands")
    if args.headlands is not None:
        try:
            parse_address(args.headlands)
        except GateWireError as exc:
            raise RunInputError(str(exc)) from None
    work = read_work_order(Path(args.work))
    if work.vehicle != "rover":
        raise RunInputError(f"--work {args.work}: a work order for the {work.vehicle}, not "
                            "the rover")
    known = {(ln.parcel, ln.lane) for ln in vmap.lanes}
    for parcel, lane in work.lanes:
        if (parcel, lane) not in known:
            raise RunInputError(f"--work {args.work}: lane {lane} of parcel {parcel} is not a "
                                f"lane of --map {args.map}")
    return work


def _inputs(args: argparse.Namespace) -> _Inputs:
    """Everything checked before connecting; `RunInputError`, `ConfigError` (or a mission
    file's own error, which names the line) for the first problem."""
    link = resolve(args)
    if args.vehicle == VehicleKind.ROVER4WS.value:
        return dataclasses.replace(_rover_inputs(args), link=link)
    return dataclasses.replace(_job_inputs(args), link=link)


def _job_inputs(args: argparse.Namespace) -> _Inputs:
    _check_link_and_times(args)
    plane = args.vehicle == VehicleKind.PLANE.value
    for name, value in (("--work", args.work), ("--headlands", args.headlands)):
        if value is not None:
            raise RunInputError(f"{name} is for the field work through --map (the rover's "
                                "job, or the copter's without --mission)")
    for name, value in (("--route", args.route), ("--lanes", args.lanes)):
        if value is not None:
            raise RunInputError(f"{name} is for a route through --map (the rover's job, or the "
                                "copter's without --mission)")
    if args.controller is not None and not plane:
        raise RunInputError(f"--controller {args.controller}: the copter's job flies the "
                            "autopilot's own mission; no offboard controller is built for "
                            "the copter yet")
    if plane and args.controller is not None and args.controller not in PLANE_CONTROLLERS:
        raise RunInputError(f"--controller {args.controller}: the plane's job flies 'trmpc' "
                            "(the tube MPC) or 'mpc' (the plain MPC baseline)")
    if args.mission is None and not plane:
        raise RunInputError("--vehicle copter needs --mission FILE (its job flies that "
                            "mission in the autopilot's mission mode), or --mission autopilot "
                            "(the one on board)")
    warnings = []
    job = "the plane's survey job" if plane else "the copter's mission job"
    if args.map is not None:
        if not os.path.isdir(args.map):
            raise RunInputError(f"--map {args.map}: not a directory")
        warnings.append(f"--map is not used by {job}")
    terrain = None
    if args.terrain is not None:
        if args.terrain != "parcel-f" and not os.path.isfile(args.terrain):
            raise RunInputError(f"--terrain {args.terrain}: no such file (or 'parcel-f')")
        if plane:
            terrain = open_terrain(args.terrain)  # MissionFileError: the DEM cannot be read
        else:
            warnings.append(f"--terrain is not used by {job}")
    mission = None
    if args.mission is not None and args.mission != ON_BOARD:
        mission = read_mission(args.mission)  # MissionFileError: path:line: what
        if not mission.body:
            raise RunInputError(f"{args.mission}: the mission has no items to fly")
        if plane:
            try:
                check_survey_mission(mission)
            except SurveyJobError as exc:
                raise RunInputError(f"{args.mission}: {exc}") from None
    out = _out_dir(args)
    mission_path = None if args.mission == ON_BOARD else args.mission
    return _Inputs(VehicleKind(args.vehicle), args.connect, mission_path, mission, out,
                   args.timeout_s, args.max_time_s, tuple(warnings),
                   (args.controller or PLANE_CONTROLLERS[0]) if plane else None, terrain)


class _Outputs:
    """run.tlog, telemetry.csv and metrics.json in `out` (or nothing, without --out); each
    written under a temporary name and renamed into place by `finish`. The ODOMETRY stream is
    written as it comes (`stream_csv`); a job that records its own steps (the rover's) puts its
    telemetry.csv and other files in `files` instead, and a planned route in `route_plan`."""

    def __init__(self, out: Path | None, control_columns: tuple[str, ...] = (),
                 stream_csv: bool = True) -> None:
        self.out = out
        self.control_columns = control_columns
        # with control columns the rows are kept until the end, where each commanded state's
        # row gets its controller's columns (the command is made after its row is seen)
        self.rows: list[tuple[Any, ...]] = []
        self.control: dict[int, tuple[Any, ...]] = {}
        self._token = secrets.token_hex(4)
        self.tlog_part: Path | None = None
        self._csv_part: Path | None = None
        self._csv_file: IO[str] | None = None
        self._csv: Any = None
        self.vehicle: Vehicle | None = None
        self.files: dict[str, bytes] = {}
        self.route_plan: Any = None
        if out is None:
            return
        try:
            out.mkdir(parents=True, exist_ok=True)
            self.tlog_part = out / f".run.tlog.{self._token}.part"
            if stream_csv:
                self._csv_part = out / f".telemetry.csv.{self._token}.part"
                self._csv_file = open(self._csv_part, "w", newline="",  # noqa: SIM115 - closed in finish
                                      buffering=1 << 16)
        except OSError as exc:
            raise RunInputError(f"--out {out}: {exc.strerror or exc}") from None
        if self._csv_file is not None:
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(_CSV_COLUMNS + control_columns)

    def on_state(self, msg: Message) -> None:
        vehicle = self.vehicle
        mode, armed = (vehicle.mode, int(vehicle.armed)) if vehicle is not None else ("", 0)
        q = msg.q
        row = (msg.time_usec / 1e6, msg.x, msg.y, msg.z, q[0], q[1], q[2], q[3], msg.vx,
               msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed, mode, armed)
        if self.control_columns:
            self.rows.append((int(msg.time_usec), *row))
        elif self._csv is not None:
            self._csv.writerow(row)

    def on_step(self, record: StepRecord) -> None:
        self.control[round(record.time_s * 1e6)] = control_row(record)

    def finish(self, metrics: dict[str, Any]) -> None:
        if self.out is None:
            return
        if self._csv is not None and self.control_columns:
            blank = ("",) * len(self.control_columns)
            for stamp, *row in self.rows:
                self._csv.writerow((*row, *self.control.get(stamp, blank)))
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = self._csv = None
        for part, name in ((self._csv_part, "telemetry.csv"), (self.tlog_part, "run.tlog")):
            if part is not None and part.exists():
                os.replace(part, self.out / name)
        for name, data in self.files.items():
            write_bytes_atomic(self.out / name, data)
        if self.route_plan is not None:
            from companion.planning.outputs import write_outputs

            write_outputs(self.route_plan, self.out / "route")
        write_text_atomic(self.out / "metrics.json", json.dumps(metrics, indent=2) + "\n")


class _ModeLog:
    """Mode and arming changes from the heartbeat, at the vehicle time of the latest state."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.changes: list[dict[str, Any]] = []
        self._last: tuple[int, bool] | None = None
        self.time_s: float | None = None
        self.on_heartbeat(None)

    def on_state(self, msg: Message) -> None:
        self.time_s = msg.time_usec / 1e6

    def on_heartbeat(self, msg: Message | None) -> None:
        heartbeat = self.vehicle.heartbeat
        now = (heartbeat.custom_mode, heartbeat.armed)
        if now != self._last:
            self._last = now
            self.changes.append({"time_s": self.time_s, "mode": self.vehicle.mode,
                                 "armed": heartbeat.armed})


JobResult = MissionReport | SurveyReport | RoverReport


async def _job(inputs: _Inputs, vehicle: Vehicle, runner: OffboardRunner,
               outputs: _Outputs, log: RunLog) -> JobResult:
    if inputs.vehicle is VehicleKind.PLANE:
        job = SurveyJobSettings(tube=inputs.controller == "trmpc",
                                max_duration_s=inputs.max_time_s)
        return await fly_survey(vehicle, runner, inputs.mission, inputs.terrain, job,
                                on_step=outputs.on_step)
    if inputs.rover is None:
        return await fly_mission(vehicle, runner, inputs.mission,
                                 max_duration_s=inputs.max_time_s, on_phase=log.set_phase)
    rover = inputs.rover

    def on_planned(data: dict[str, Any], plan: Any) -> None:
        outputs.route_plan = plan  # its files are written with the others, at the end

    if rover.headlands is None:
        return await drive_route(vehicle, runner, rover.map, rover.route, rover.settings,
                                 on_planned=on_planned, mission=inputs.mission,
                                 work=rover.work)
    async with headland_gate(rover.headlands, "rover", inputs.timeout_s) as gate:
        return await drive_route(vehicle, runner, rover.map, rover.route, rover.settings,
                                 on_planned=on_planned, mission=inputs.mission,
                                 work=rover.work, gate=gate)


def _what(inputs: _Inputs) -> str:
    if inputs.rover is not None:
        route = inputs.rover.route
        lanes = inputs.rover.settings.lanes
        work = inputs.rover.work
        if work is not None:
            gate = inputs.rover.headlands
            return (f"working the {len(work.lanes)} lane(s) of {inputs.rover.work_path} "
                    + (f"through the headland gate at {gate}" if gate is not None
                       else "with no headland gate"))
        what = (f"driving {route.source}" if route is not None
                else f"planning a route through {inputs.rover.map.source} from where it stands")
        return what + (f" (its first {lanes} lane(s))" if lanes is not None else "")
    what = inputs.mission_path or "the mission on board"
    if inputs.vehicle is VehicleKind.PLANE:
        what = f"the survey of {what} with the {inputs.controller}"
    return f"flying {what}"


async def _session(inputs: _Inputs, outputs: _Outputs, metrics: dict[str, Any],
                   on_open: Callable[[Link], None]) -> JobResult:
    link = inputs.link
    assert link is not None
    async with open_vehicle(inputs.url, link.vehicle_settings(outputs.tlog_part),
                            on_open=on_open) as vehicle:
        metrics.update(flavour=vehicle.flavour.value, system_id=vehicle.target[0],
                       signed=link.signing_key is not None)
        link.check(vehicle, inputs.vehicle)
        print(f"companion run: {vehicle.kind.value} ({vehicle.flavour.value}, system "
              f"{vehicle.target[0]}, {vehicle.mode}) on {inputs.url}: {_what(inputs)}",
              flush=True)
        outputs.vehicle = vehicle
        modes = _ModeLog(vehicle)

        def on_state(msg: Message) -> None:
            modes.on_state(msg)
            outputs.on_state(msg)

        runner_settings = RunnerSettings(max_job_s=inputs.max_time_s)
        with vehicle.link.listen(["HEARTBEAT"], modes.on_heartbeat, source=vehicle.target), \
                RunLog(vehicle, link.status_hz).running() as log:
            log.event("connected", vehicle=vehicle.kind.value, flavour=vehicle.flavour.value,
                      system=vehicle.target[0], mode=vehicle.mode, armed=vehicle.armed,
                      url=inputs.url, signed=link.signing_key is not None, job=metrics["job"])
            log.set_phase("running")  # the mission job names its own steps
            try:
                async with OffboardRunner(vehicle, runner_settings, on_state=on_state) as runner:
                    try:
                        report = await _job(inputs, vehicle, runner, outputs, log)
                    finally:
                        record_runner(metrics, runner)
                log.event("end", outcome=report.outcome.value, reason=report.reason,
                          **log.status_fields())
            finally:
                metrics["mode_changes"] = modes.changes
                record_link(metrics, vehicle.link)
    return report


def record_link(metrics: dict[str, Any], link: Link) -> None:
    """The link's counters, into a run's metrics."""
    stats = link.stats
    metrics["link"] = {"messages_in": stats.messages_in, "messages_out": stats.messages_out,
                       "send_drops": stats.send_drops, "parse_errors": stats.parse_errors,
                       "signing_rejects": stats.signing_rejects}


def print_listening(link: Link) -> None:
    """The `listening on` line (with the real port) of a companion that waits to be called."""
    if link.endpoint.kind in ("udpin", "tcpin") and link.local_address is not None:
        host, port = link.local_address
        print(f"companion run: listening on {link.endpoint.kind}:{host}:{port}", flush=True)


def record_runner(metrics: dict[str, Any], runner: OffboardRunner) -> None:
    """What the loop runner answered and missed, into a run's metrics."""
    stats = runner.stats
    metrics["states"] = {"received": stats.states, "answered": stats.answered,
                         "stamp_only": stats.stamp_only, "commanded": stats.commanded,
                         "held": stats.held}
    metrics["misses"] = {"superseded": stats.superseded, "gaps": stats.gaps}
    metrics["durations"]["vehicle_s"] = stats.vehicle_time_s


Session = Callable[[], Coroutine[Any, Any, tuple[int, str]]]


async def _until_signalled(session: Session) -> tuple[int, str]:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    stopped_by: list[str] = []

    def stop(name: str) -> None:  # Ctrl-C, or `docker stop`: end cleanly, outputs in place
        stopped_by.append(name)
        task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop, sig.name)
    try:
        return await session()
    except asyncio.CancelledError:
        if not stopped_by:
            raise
        return 1, f"stopped by {stopped_by[0]}"
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def execute(session: Session, outputs: _Outputs, metrics: dict[str, Any],
            before_finish: Callable[[], None] | None = None) -> int:
    """Run a job's session to its end (SIGINT/SIGTERM end it cleanly), then write its outputs
    (after `before_finish`, which may add to them) and say in one line how it ended; the exit
    status (module docstring)."""
    start = time.monotonic()
    status, reason = 1, "interrupted"
    try:
        status, reason = asyncio.run(_until_signalled(session))
    except KeyboardInterrupt:
        status, reason = 1, "interrupted"
    except RunInputError as exc:
        status, reason = 2, str(exc)
    except LinkError as exc:  # the endpoint cannot be opened (port in use, no device)
        status, reason = 2, f"--connect: {exc}"
    finally:
        metrics["durations"]["wall_s"] = time.monotonic() - start
        metrics["outcome"] = "done" if status == 0 else "aborted"
        metrics["reason"] = reason
        try:
            if before_finish is not None:
                before_finish()
            outputs.finish(metrics)
        except (OSError, MissionIoError) as exc:
            print(f"companion run: --out: {exc}", file=sys.stderr)
            status = status or 1
    if status == 0:
        print(f"companion run: done: {reason}", flush=True)
    elif status == 1:
        print(f"companion run: aborted: {reason}", file=sys.stderr)
    else:
        print(f"companion run: {reason}", file=sys.stderr)
    return status


async def _run_session(inputs: _Inputs, outputs: _Outputs, metrics: dict[str, Any],
                       result: list[JobResult]) -> tuple[int, str]:
    try:
        report = await _session(inputs, outputs, metrics, print_listening)
    except VehicleError as exc:  # no heartbeat, not ArduPilot/PX4, a mode never shown
        return 1, str(exc)
    except ProtocolError as exc:  # the vehicle refused or did not answer a command
        return 1, f"the vehicle did not do as asked: {exc}"
    except (SurveyJobError, MissionJobError) as exc:  # the mission on board cannot be flown
        raise RunInputError(f"the mission: {exc}") from None
    except RoverRouteMismatch as exc:  # --route does not start where the rover is
        raise RunInputError(str(exc)) from None
    except RoverJobError as exc:  # no state, no route from where the rover stands
        return 1, str(exc)
    except GateLostError as exc:  # the headland gate cannot be reached or refused us
        return 1, str(exc)
    result.append(report)
    if isinstance(report, SurveyReport):
        metrics["mission"].update(started_s=report.started_s, ended_s=report.ended_s,
                                  reached=report.reached)
        metrics["survey"] = survey_section(report)
        if outputs.out is not None:
            metrics["pictures"] = write_pictures(outputs.out, report,
                                                 _track(outputs.rows, report),
                                                 inputs.terrain)
    elif isinstance(report, MissionReport):
        metrics["mission"].update(items_sent=report.items_sent, last_seq=report.last_seq,
                                  reached=list(report.reached), mode=report.mission_mode,
                                  started_s=report.started_s, ended_s=report.ended_s,
                                  resumed_at=report.resumed_at)
    if report.outcome is JobOutcome.DONE:
        return 0, report.reason
    return 1, report.reason


def _track(rows: list[tuple[Any, ...]], report: SurveyReport) -> Any:
    """(n, 4) time, north, east, altitude AMSL of every state (for the 3D picture)."""
    import numpy as np

    home_amsl = report.home.alt_m if report.home is not None else 0.0
    if not rows:
        return np.zeros((0, 4))
    data = np.array([(r[1], r[2], r[3], r[4]) for r in rows], dtype=float)
    data[:, 3] = home_amsl + report.home_ned_m[2] - data[:, 3]
    return data


def _rover_outputs(inputs: _Inputs, outputs: _Outputs, metrics: dict[str, Any],
                   report: RoverReport) -> None:
    """The rover's metrics, telemetry.csv and pictures, after the drive (off the loop)."""
    assert inputs.rover is not None
    rover = inputs.rover
    geometry = rover.settings.controller.geometry
    eps = rover.settings.controller.wheels.slip_tolerance
    track = map_track(report)
    metrics["rover"] = rover_metrics(report, rover.map, geometry, eps, track=track)
    if rover.work is not None:
        metrics["rover"]["work"] = {"file": rover.work_path, "headlands": rover.headlands,
                                    "lanes": [{"parcel": p, "lane": n, "entry": e} for (p, n), e
                                              in zip(rover.work.lanes, rover.work.entry_sides,
                                                     strict=True)]}
        metrics["rover"]["gate"] = report.gate
    metrics["durations"]["planning_s"] = report.planning_s
    if outputs.out is None:
        return
    outputs.files["telemetry.csv"] = telemetry_csv(report, track).encode()
    outputs.files.update(pictures(report, rover.map, track, geometry))


def _copter_map_job(args: argparse.Namespace) -> bool:
    return args.vehicle == VehicleKind.COPTER.value and args.map is not None \
        and args.mission is None


def check_args(args: argparse.Namespace) -> None:
    """What `companion run` checks before connecting, for any job (a campaign asks it whether
    this build runs a command line): RunInputError, or a file's own error, naming the first
    problem."""
    resolve(args)
    if _copter_map_job(args):
        from companion.jobs.copter_run import copter_settings  # imports this module

        copter_settings(args)
    else:
        _inputs(args)


def run_command(args: argparse.Namespace) -> int:
    """`companion run`; returns the exit status (see the module docstring)."""
    try:
        resolve(args)  # the --config file, the defaults, the link's settings and signing key
    except (RunInputError, ConfigError) as exc:
        print(f"companion run: {exc}", file=sys.stderr)
        return 2
    if _copter_map_job(args):
        from companion.jobs.copter_run import run_copter_map  # imports this module

        return run_copter_map(args)
    try:
        inputs = _inputs(args)
        outputs = _Outputs(inputs.out, CONTROL_COLUMNS if inputs.vehicle is VehicleKind.PLANE
                           else (), stream_csv=inputs.rover is None)
    except (RunInputError, ConfigError, MissionIoError, MissionJobError, PlanningError,
            RouteFileError, WorkOrderError) as exc:
        print(f"companion run: {exc}", file=sys.stderr)
        return 2
    for warning in inputs.warnings:
        print(f"companion run: warning: {warning}", file=sys.stderr)
    metrics: dict[str, Any] = {
        "command": "companion run", "vehicle": inputs.vehicle.value, "flavour": None,
        "system_id": None,
        "job": ("plane-survey" if inputs.vehicle is VehicleKind.PLANE
                else "rover-route" if inputs.rover is not None else "mission"),
        "outcome": "aborted", "reason": "",
        "durations": {"wall_s": 0.0, "vehicle_s": 0.0}, "mode_changes": [],
    }
    if inputs.rover is None:
        metrics["mission"] = {"file": inputs.mission_path,
                              "source": "file" if inputs.mission_path else ON_BOARD}
    result: list[JobResult] = []

    def rover_outputs() -> None:
        if result and isinstance(result[0], RoverReport):
            _rover_outputs(inputs, outputs, metrics, result[0])

    return execute(lambda: _run_session(inputs, outputs, metrics, result), outputs, metrics,
                   rover_outputs)


__all__ = ["ON_BOARD", "PLANE_CONTROLLERS", "ROVER_CONTROLLERS", "LinkInputs", "RunInputError",
           "add_run_command", "check_args", "execute", "print_listening", "record_link",
           "record_runner", "resolve", "run_command", "signing_secret"]
