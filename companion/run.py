"""`companion run`: connect to one vehicle, run its job, leave it in the autopilot's hands.

    companion run --vehicle plane|copter|rover4ws --connect URL [--mission FILE] [--map DIR]
                  [--terrain FILE|parcel-f] [--controller NAME] [--out DIR]
                  [--timeout S] [--max-time-s S]

Exit status: 0 when the job is done and the vehicle is back in the autopilot's hands; 1 when
it was aborted (the reason in one line on stderr); 2 for bad input (one line, no traceback).

Jobs built so far: ``--vehicle copter --mission FILE`` uploads the mission, arms, flies it in
the autopilot's mission mode (AUTO / AUTO.MISSION) and waits for its end (the last item
reached; landed and disarmed when it ends in a landing). Throughout, the offboard runner
answers every state stamp-only, so a lockstep SITL stays in lockstep from take-off to landing.
The plane's job (terrain-following survey with the tube MPC) and the rover's are not built
yet: asked for, `companion run` says so and exits 2.

``--vehicle copter --map DIR`` (without --mission) flies the quadrotor's in-row flight under
the companion's MPC and lands at home: `companion.jobs.copter_run`.

`--out DIR` gets `run.tlog` (every message sent and received, as MAVExplorer and Mission
Planner read it), `telemetry.csv` (the state stream: one row per ODOMETRY) and `metrics.json`
(outcome, durations, states answered and missed, mode changes); each is written beside its
name and renamed into place when the run ends, so no half-written file is left behind.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import math
import os
import secrets
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from companion.errors import CompanionError, VehicleError
from companion.jobs.mission import MissionJobError, MissionReport, fly_mission
from companion.services.offboard import JobOutcome, OffboardRunner
from companion.vehicle import Vehicle, VehicleSettings, open_vehicle
from mission_io.atomic import write_text_atomic
from mission_io.errors import LinkError, MissionIoError, ProtocolError
from mission_io.files import read_mission
from mission_io.link import Link, parse_url
from mission_io.mission import Mission
from mission_io.modes import VehicleKind

Message = Any
_NOT_BUILT = {
    "plane": "the plane's job (the terrain-following survey with the tube MPC, issue 8 §4) "
             "is not built yet",
    "rover4ws": "the rover's job (row following, its own issue) is not built yet",
}
_CSV_COLUMNS = ("time_s", "north_m", "east_m", "down_m", "qw", "qx", "qy", "qz", "vx_m_s",
                "vy_m_s", "vz_m_s", "rollspeed_rad_s", "pitchspeed_rad_s", "yawspeed_rad_s",
                "mode", "armed")


class RunInputError(CompanionError, ValueError):
    """Bad input to `companion run`: exit status 2, the message in one line."""


def add_run_command(subparsers: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "run", help="run a vehicle's job over MAVLink, then hand it back to its autopilot",
        description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", required=True, choices=[k.value for k in VehicleKind])
    parser.add_argument("--connect", required=True, metavar="URL",
                        help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:, serial, udp:// ...")
    parser.add_argument("--mission", metavar="FILE", help=".waypoints or .plan")
    parser.add_argument("--map", metavar="DIR", help="a `companion map build` directory")
    parser.add_argument("--route", metavar="DIR", help="a `companion plan` folder to fly")
    parser.add_argument("--lanes", type=int, metavar="N",
                        help="fly only the route's first N lanes")
    parser.add_argument("--return-agl-m", type=float, default=3.0, metavar="M",
                        help="copter: the return home's height above the terrain (default 3)")
    parser.add_argument("--terrain", metavar="FILE", help="GeoTIFF DEM, or 'parcel-f'")
    parser.add_argument("--controller", metavar="NAME", help="the offboard controller")
    parser.add_argument("--out", metavar="DIR", help="where run.tlog, telemetry.csv and "
                        "metrics.json go")
    parser.add_argument("--timeout", type=float, default=10.0, dest="timeout_s", metavar="S",
                        help="seconds to wait for the autopilot's heartbeat (default 10)")
    parser.add_argument("--max-time-s", type=float, default=3600.0, metavar="S",
                        help="give the job up after this much vehicle time (default 3600)")
    parser.set_defaults(handler=run_command)
    return parser


@dataclass(frozen=True)
class _Inputs:
    vehicle: VehicleKind
    url: str
    mission_path: str
    mission: Mission
    out: Path | None
    timeout_s: float
    max_time_s: float
    warnings: tuple[str, ...]


def _inputs(args: argparse.Namespace) -> _Inputs:
    """Everything checked before connecting; `RunInputError` (or a mission file's own error,
    which names the line) for the first problem."""
    if args.vehicle in _NOT_BUILT:
        raise RunInputError(f"--vehicle {args.vehicle}: {_NOT_BUILT[args.vehicle]}")
    try:
        parse_url(args.connect)
    except LinkError as exc:
        raise RunInputError(f"--connect: {exc}") from None
    if args.controller is not None:
        raise RunInputError(f"--controller {args.controller}: the copter's job flies the "
                            "autopilot's own mission; no offboard controller is built for "
                            "the copter yet")
    if args.mission is None:
        raise RunInputError("--vehicle copter needs --mission FILE (its job flies that "
                            "mission in the autopilot's mission mode)")
    for name, value in (("--timeout", args.timeout_s), ("--max-time-s", args.max_time_s)):
        if not (math.isfinite(value) and value > 0):
            raise RunInputError(f"{name} must be a number > 0, not {value!r}")
    warnings = []
    if args.map is not None:
        if not os.path.isdir(args.map):
            raise RunInputError(f"--map {args.map}: not a directory")
        warnings.append("--map is not used by the copter's mission job")
    if args.terrain is not None:
        if args.terrain != "parcel-f" and not os.path.isfile(args.terrain):
            raise RunInputError(f"--terrain {args.terrain}: no such file (or 'parcel-f')")
        warnings.append("--terrain is not used by the copter's mission job")
    mission = read_mission(args.mission)  # MissionFileError: path:line: what
    if not mission.body:
        raise RunInputError(f"{args.mission}: the mission has no items to fly")
    out = None
    if args.out is not None:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise RunInputError(f"--out {args.out}: exists and is not a directory")
    return _Inputs(VehicleKind(args.vehicle), args.connect, args.mission, mission, out,
                   args.timeout_s, args.max_time_s, tuple(warnings))


class _Outputs:
    """run.tlog, telemetry.csv and metrics.json in `out` (or nothing, without --out); each
    written under a temporary name and renamed into place by `finish`."""

    def __init__(self, out: Path | None) -> None:
        self.out = out
        self._token = secrets.token_hex(4)
        self.tlog_part: Path | None = None
        self._csv_part: Path | None = None
        self._csv_file: IO[str] | None = None
        self._csv: Any = None
        self.vehicle: Vehicle | None = None
        if out is None:
            return
        try:
            out.mkdir(parents=True, exist_ok=True)
            self.tlog_part = out / f".run.tlog.{self._token}.part"
            self._csv_part = out / f".telemetry.csv.{self._token}.part"
            self._csv_file = open(self._csv_part, "w", newline="",  # noqa: SIM115 - closed in finish
                                  buffering=1 << 16)
        except OSError as exc:
            raise RunInputError(f"--out {out}: {exc.strerror or exc}") from None
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(_CSV_COLUMNS)

    def on_state(self, msg: Message) -> None:
        if self._csv is None:
            return
        vehicle = self.vehicle
        mode, armed = (vehicle.mode, int(vehicle.armed)) if vehicle is not None else ("", 0)
        q = msg.q
        self._csv.writerow((msg.time_usec / 1e6, msg.x, msg.y, msg.z, q[0], q[1], q[2], q[3],
                            msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed,
                            msg.yawspeed, mode, armed))

    def finish(self, metrics: dict[str, Any]) -> None:
        if self.out is None:
            return
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = self._csv = None
        for part, name in ((self._csv_part, "telemetry.csv"), (self.tlog_part, "run.tlog")):
            if part is not None and part.exists():
                os.replace(part, self.out / name)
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


async def _session(inputs: _Inputs, outputs: _Outputs, metrics: dict[str, Any],
                   on_open: Callable[[Link], None]) -> MissionReport:
    settings = VehicleSettings(connect_timeout_s=inputs.timeout_s,
                               tlog_path=os.fspath(outputs.tlog_part)
                               if outputs.tlog_part is not None else None)
    async with open_vehicle(inputs.url, settings, on_open=on_open) as vehicle:
        metrics.update(flavour=vehicle.flavour.value, system_id=vehicle.target[0])
        if vehicle.kind is not inputs.vehicle:
            raise RunInputError(f"--vehicle {inputs.vehicle.value}: the autopilot at "
                                f"{inputs.url} is a {vehicle.kind.value}")
        print(f"companion run: {vehicle.kind.value} ({vehicle.flavour.value}, system "
              f"{vehicle.target[0]}, {vehicle.mode}) on {inputs.url}: flying "
              f"{inputs.mission_path}", flush=True)
        outputs.vehicle = vehicle
        modes = _ModeLog(vehicle)

        def on_state(msg: Message) -> None:
            modes.on_state(msg)
            outputs.on_state(msg)

        with vehicle.link.listen(["HEARTBEAT"], modes.on_heartbeat, source=vehicle.target):
            try:
                async with OffboardRunner(vehicle, on_state=on_state) as runner:
                    try:
                        report = await fly_mission(vehicle, runner, inputs.mission,
                                                   max_duration_s=inputs.max_time_s)
                    finally:
                        stats = runner.stats
                        metrics["states"] = {
                            "received": stats.states, "answered": stats.answered,
                            "stamp_only": stats.stamp_only, "commanded": stats.commanded,
                            "held": stats.held}
                        metrics["misses"] = {"superseded": stats.superseded,
                                             "gaps": stats.gaps}
                        metrics["durations"]["vehicle_s"] = stats.vehicle_time_s
            finally:
                metrics["mode_changes"] = modes.changes
                link_stats = vehicle.link.stats
                metrics["link"] = {"messages_in": link_stats.messages_in,
                                   "messages_out": link_stats.messages_out,
                                   "send_drops": link_stats.send_drops,
                                   "parse_errors": link_stats.parse_errors}
    return report


async def _run(inputs: _Inputs, outputs: _Outputs, metrics: dict[str, Any]) -> tuple[int, str]:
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
        return await _run_session(inputs, outputs, metrics)
    except asyncio.CancelledError:
        if not stopped_by:
            raise
        return 1, f"stopped by {stopped_by[0]}"
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


async def _run_session(inputs: _Inputs, outputs: _Outputs, metrics: dict[str, Any]
                       ) -> tuple[int, str]:
    def on_open(link: Link) -> None:
        if link.endpoint.kind in ("udpin", "tcpin") and link.local_address is not None:
            host, port = link.local_address
            print(f"companion run: listening on {link.endpoint.kind}:{host}:{port}",
                  flush=True)

    try:
        report = await _session(inputs, outputs, metrics, on_open)
    except VehicleError as exc:  # no heartbeat, not ArduPilot/PX4, a mode never shown
        return 1, str(exc)
    except ProtocolError as exc:  # the vehicle refused or did not answer a command
        return 1, f"the vehicle did not do as asked: {exc}"
    metrics["mission"].update(items_sent=report.items_sent, last_seq=report.last_seq,
                              reached=list(report.reached), mode=report.mission_mode,
                              started_s=report.started_s, ended_s=report.ended_s)
    if report.outcome is JobOutcome.DONE:
        return 0, report.reason
    return 1, report.reason


def run_command(args: argparse.Namespace) -> int:
    """`companion run`; returns the exit status (see the module docstring)."""
    if args.vehicle == VehicleKind.COPTER.value and args.map is not None \
            and args.mission is None:
        from companion.jobs.copter_run import run_copter_map  # imports this module

        return run_copter_map(args)
    try:
        inputs = _inputs(args)
        outputs = _Outputs(inputs.out)
    except (RunInputError, MissionIoError, MissionJobError) as exc:
        print(f"companion run: {exc}", file=sys.stderr)
        return 2
    for warning in inputs.warnings:
        print(f"companion run: warning: {warning}", file=sys.stderr)
    metrics: dict[str, Any] = {
        "command": "companion run", "vehicle": inputs.vehicle.value, "flavour": None,
        "system_id": None, "job": "mission", "outcome": "aborted", "reason": "",
        "durations": {"wall_s": 0.0, "vehicle_s": 0.0},
        "mission": {"file": inputs.mission_path}, "mode_changes": [],
    }
    start = time.monotonic()
    status, reason = 1, "interrupted"
    try:
        status, reason = asyncio.run(_run(inputs, outputs, metrics))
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


__all__ = ["RunInputError", "add_run_command", "run_command"]
