"""One scenario, end to end: the body of one Dask task.

It starts its own companion (`companion run ... --connect udpin:127.0.0.1:0 --out DIR`, the
port read back from its `listening on` line) and its own SITL (`sitl --lockstep --seed N
--record run.tlog --connect udpout:127.0.0.1:PORT`), each a process in its own session
(process group), with `mission_io.relay` between them when the scenario loses packets. The
closed loop runs in lockstep to the job's end; then the SITL is stopped (SIGTERM, which closes
its recording) and the metrics are computed from the SITL's .tlog (`companion.campaign.track`).
A scenario past its wall-clock deadline has both process groups killed (SIGKILL) and is
recorded as a timeout; one whose process crashed, was killed or refused its arguments is
recorded as such. Whatever happened, the result is written atomically to ``result.json`` in
the scenario's folder — the record a resumed campaign skips — and returned.

Why the companion listens and the SITL connects, not the other way round: a listening SITL
has nobody to publish its first states to, so its first lockstep wait times out and its clock
runs at real time until the companion's first datagram arrives — the mission then starts at a
simulated time that depends on how fast the companion started (measured: 0.51 s and 0.79 s in
two runs of one scenario, and a different turbulence realisation over the flight). Connecting
out to a companion that is already listening, the SITL's very first state reaches a peer that
answers it, and the run is lockstepped from its first step (as tests/test_companion_run.py
runs it): the same scenario gives the same flight.

Outcomes: ``done`` (the job ran to its end), ``aborted`` (the companion gave the job up, its
reason said), ``crashed`` (the SITL reported a crash), ``timeout``, ``error`` (a process
failed or was killed: not a verdict on the controller; a resume runs it again).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import re
import shutil
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from companion.campaign.spec import PATH_KEYS, Scenario
from companion.campaign.track import flight_metrics
from mission_io.atomic import write_text_atomic
from mission_io.relay import FaultSettings, run_relay

OUTCOMES = ("done", "aborted", "crashed", "timeout", "error")
#: outcomes a resume runs again (the harness failed, not the scenario)
RETRIED = frozenset({"error"})
RESULT_NAME = "result.json"
LISTENING = re.compile(rb"listening on [a-z]+:(?:\[[^\]]*\]|[^\s:]+):(?P<port>\d+)")
#: wall-clock limits inside the deadline: a process to print its port, and to stop
STARTUP_S = 120.0
STOP_S = 20.0
#: a companion still running this long after its SITL ended is stopped
COMPANION_GRACE_S = 10.0
#: the relay's stream of the scenario's seed (independent of the SITL's turbulence)
RELAY_STREAM = 0x5E1A7
HEARTBEAT_TIMEOUT_S = 60.0

# process groups started here and still alive, so that a worker that is shut down can end them
_LIVE: set[int] = set()
_LIVE_LOCK = threading.Lock()


def kill_live_groups() -> int:
    """SIGKILL every process group a scenario of this process started and has not ended yet
    (a worker shutting down mid-scenario); returns how many."""
    with _LIVE_LOCK:
        groups = list(_LIVE)
        _LIVE.clear()
    for pgid in groups:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pgid, signal.SIGKILL)
    return len(groups)


@dataclass(frozen=True)
class Task:
    """Everything one scenario's task needs (picklable, paths absolute)."""

    key: str
    scenario: Scenario
    campaign_dir: str
    mission: str | None
    home: tuple[float, float, float] | None
    companion_args: tuple[str, ...]
    planned_photos: int | None
    deadline_s: float
    max_time_s: float
    #: the interpreter of `sitl` and `companion run`; None: the worker's own (a remote
    #: worker's Python need not be where the client's is)
    python: str | None = None

    @property
    def interpreter(self) -> str:
        return self.python if self.python is not None else sys.executable

    @property
    def folder(self) -> Path:
        return Path(self.campaign_dir) / "scenarios" / self.key


def sitl_command(task: Task, tlog: Path, port: int) -> list[str]:
    s = task.scenario
    cmd = [task.interpreter, "-m", "sitl", "--vehicle", s.vehicle, "--autopilot", s.autopilot,
           "--connect", f"udpout:127.0.0.1:{port}", "--lockstep", "--seed", str(s.seed),
           "--record", os.fspath(tlog)]
    if s.wind_m_s > 0 or s.turbulence_m_s > 0:  # the direction also orients the turbulence
        cmd += ["--wind", f"{s.wind_m_s!r},{s.wind_dir_deg!r}"]
    if s.turbulence_m_s > 0:
        cmd += ["--turbulence", repr(s.turbulence_m_s)]
    if s.terrain is not None:
        cmd += ["--terrain", s.terrain]
    if task.home is not None:
        lat, lon, alt = task.home
        cmd += ["--home", f"{lat!r},{lon!r}" + ("" if s.terrain is not None else f",{alt!r}")]
    # only a plant that differs from nominal sets them (a SITL without these parameters
    # still runs the nominal scenarios)
    if s.mass_scale != 1.0:
        cmd += ["--param", f"SIM_MASS_SCALE={s.mass_scale!r}"]
    if s.aero_scale != 1.0:
        cmd += ["--param", f"SIM_AERO_SCALE={s.aero_scale!r}"]
    return cmd


def companion_command(task: Task, out: Path) -> list[str]:
    return [task.interpreter, "-m", "companion", "run", "--vehicle", task.scenario.vehicle,
            "--connect", "udpin:127.0.0.1:0", "--out", os.fspath(out),
            "--timeout", repr(HEARTBEAT_TIMEOUT_S), "--max-time-s", repr(task.max_time_s),
            *task.companion_args]


def _status_text(returncode: int | None) -> str:
    if returncode is None:
        return "still running"
    if returncode < 0:
        try:
            return f"ended by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"ended by signal {-returncode}"
    return f"exited with status {returncode}"


def _last_line(path: Path) -> str:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1].strip() if lines else ""


class _Group:
    """A process started in its own session, registered for the worker's shutdown."""

    def __init__(self, name: str, proc: asyncio.subprocess.Process) -> None:
        self.name = name
        self.proc = proc
        with _LIVE_LOCK:
            _LIVE.add(proc.pid)

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def signal(self, sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)

    async def stop(self, grace_s: float) -> None:
        """SIGTERM the group, SIGKILL after `grace_s`; the leader reaped either way."""
        if self.proc.returncode is None:
            self.signal(signal.SIGTERM)
            try:
                async with asyncio.timeout(grace_s):
                    await self.proc.wait()
            except TimeoutError:
                pass
        await self.kill()

    async def kill(self) -> None:
        self.signal(signal.SIGKILL)  # the whole group, leader gone or not
        await self.proc.wait()
        with _LIVE_LOCK:
            _LIVE.discard(self.proc.pid)


async def _start(name: str, cmd: list[str], log: IO[bytes], cwd: Path, *,
                 pipe_stdout: bool = False) -> _Group:
    # in the scenario's folder: `python -m` looks in its working directory first, and the
    # worker's may hold anything
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE if pipe_stdout else log, stderr=log, cwd=cwd,
        start_new_session=True)
    return _Group(name, proc)


async def _copy_until_port(group: _Group, log: IO[bytes], port: asyncio.Future[int]) -> None:
    """Copy the process's stdout into its log; resolve `port` from its `listening on` line."""
    stream = group.proc.stdout
    assert stream is not None
    while line := await stream.readline():
        log.write(line)
        log.flush()
        if not port.done() and (match := LISTENING.search(line)) is not None:
            port.set_result(int(match["port"]))
    if not port.done():
        port.set_exception(EOFError())


@dataclass
class _Run:
    """What happened, filled in as the run goes."""

    sitl_rc: int | None = None
    sitl_ended_itself: bool = False
    companion_rc: int | None = None
    timed_out: bool = False
    error: str | None = None
    relay: dict[str, Any] | None = None


async def _closed_loop(task: Task, folder: Path, run: _Run, sitl_log: IO[bytes],
                       companion_log: IO[bytes]) -> None:
    """The companion up and its port read, the SITL connected to it (through the relay when
    the scenario loses packets), the job run to its end, the SITL stopped; `run` says how
    each ended."""
    groups: list[_Group] = []
    try:
        companion = await _start("companion", companion_command(task, folder / "companion"),
                                 companion_log, folder, pipe_stdout=True)
        groups.append(companion)
        port: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(_copy_until_port(companion, companion_log, port))
            try:
                async with asyncio.timeout(STARTUP_S):
                    companion_port = await asyncio.shield(port)
            except (EOFError, TimeoutError):
                with contextlib.suppress(TimeoutError):  # its exit status, if it ended
                    async with asyncio.timeout(5.0):
                        await companion.proc.wait()
                run.error = (f"companion run printed no 'listening on' line "
                             f"({_status_text(companion.returncode)}: "
                             f"{_last_line(folder / 'companion.log')})")
                await companion.kill()
                return
            await _run_sitl(task, folder, companion, companion_port, sitl_log, groups, run)
    finally:
        for group in groups:  # a timeout or an error on the way: nothing left running
            if group.returncode is None or group.proc.pid in _LIVE:
                await group.kill()


async def _run_sitl(task: Task, folder: Path, companion: _Group, companion_port: int,
                    log: IO[bytes], groups: list[_Group], run: _Run) -> None:
    loss = task.scenario.loss
    async with contextlib.AsyncExitStack() as stack:
        port = companion_port
        relay = None
        if loss > 0:
            faults = FaultSettings(drop_probability=loss)
            relay = await stack.enter_async_context(run_relay(
                ("127.0.0.1", 0), ("127.0.0.1", companion_port), faults, faults,
                rng=np.random.default_rng([task.scenario.seed, RELAY_STREAM])))
            port = relay.listen_address[1]
        sitl = await _start("sitl", sitl_command(task, folder / "run.tlog", port), log, folder)
        groups.append(sitl)
        ended = [asyncio.ensure_future(companion.proc.wait()),
                 asyncio.ensure_future(sitl.proc.wait())]
        try:
            await asyncio.wait(ended, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for waiter in ended:
                waiter.cancel()
        if companion.returncode is None:
            # the SITL ended first (it failed, or was killed): the companion notices a quiet
            # link within seconds; one still waiting for a heartbeat is stopped
            run.sitl_ended_itself = True
            await companion.stop(COMPANION_GRACE_S)
        run.companion_rc = companion.returncode
        await companion.kill()  # anything it left in its group
        run.sitl_ended_itself = run.sitl_ended_itself or sitl.returncode is not None
        await sitl.stop(STOP_S)
        run.sitl_rc = sitl.returncode
        if relay is not None:
            run.relay = {"sitl_to_companion": asdict(relay.stats.ab),
                         "companion_to_sitl": asdict(relay.stats.ba)}


def _finite(value: Any) -> Any:
    """JSON-safe: non-finite floats as None, numpy scalars as Python's, recursively."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _verdict(task: Task, folder: Path, run: _Run, metrics: dict[str, Any] | None,
             companion: dict[str, Any] | None) -> tuple[str, str]:
    if run.timed_out:
        return "timeout", (f"past the deadline of {task.deadline_s:g} s of wall time: both "
                           "process groups killed")
    if run.error is not None:
        return "error", run.error
    sitl_rc, companion_rc = run.sitl_rc, run.companion_rc
    crashed = bool(metrics and metrics.get("crashed")) or (sitl_rc == 1)
    if run.sitl_ended_itself and sitl_rc not in (0, 1):
        return "error", (f"sitl {_status_text(sitl_rc)} during the run: "
                         f"{_last_line(folder / 'sitl.log')}")
    if companion_rc is None or companion_rc < 0 or companion_rc > 1:
        return "error", (f"companion run {_status_text(companion_rc)}: "
                         f"{_last_line(folder / 'companion.log')}")
    if crashed:
        text = (metrics or {}).get("crash") or "the SITL reported a crash"
        return "crashed", str(text)
    reason = str((companion or {}).get("reason") or _last_line(folder / "companion.log"))
    if sitl_rc not in (0, 1):
        return "error", f"sitl {_status_text(sitl_rc)} when stopped: {reason}"
    return ("done" if companion_rc == 0 else "aborted"), reason


def run_scenario(task: Task) -> dict[str, Any]:
    """Run one scenario (module docstring) and return its result record, also written to
    ``result.json`` in its folder. Never raises for what a scenario does; a bug here does
    raise (and the campaign records the scenario as an error)."""
    folder = task.folder
    if folder.exists():
        shutil.rmtree(folder)  # a previous attempt's leftovers
    folder.mkdir(parents=True)
    start = time.monotonic()
    cpu0 = os.times()
    run = _Run()

    async def body(sitl_log: IO[bytes], companion_log: IO[bytes]) -> None:
        try:
            async with asyncio.timeout(task.deadline_s):
                await _closed_loop(task, folder, run, sitl_log, companion_log)
        except TimeoutError:
            run.timed_out = True

    with open(folder / "sitl.log", "ab") as sitl_log, \
            open(folder / "companion.log", "ab") as companion_log:
        asyncio.run(body(sitl_log, companion_log))
    wall_s = time.monotonic() - start
    tlog = folder / "run.tlog"
    companion = _read_json(folder / "companion" / "metrics.json")
    ended_s = ((companion or {}).get("mission") or {}).get("ended_s")
    metrics: dict[str, Any] | None = None
    metrics_error = None
    if tlog.is_file() and tlog.stat().st_size > 0:
        try:
            metrics = flight_metrics(tlog, terrain=task.scenario.terrain,
                                     fixed_wing=task.scenario.vehicle == "plane",
                                     planned_photos=task.planned_photos,
                                     until_s=float(ended_s) if isinstance(ended_s, int | float)
                                     and not isinstance(ended_s, bool) else None)
        except Exception as exc:  # a truncated recording, or a bug: said, not hidden
            metrics_error = f"{type(exc).__name__}: {exc}"
    outcome, reason = _verdict(task, folder, run, metrics, companion)
    cpu1 = os.times()
    root = Path(task.campaign_dir)
    result = _finite({
        "key": task.key,
        "inputs": _relative_inputs(task.scenario, root),
        "outcome": outcome,
        "reason": reason,
        "exit": {"sitl": run.sitl_rc, "companion": run.companion_rc},
        "metrics": metrics,
        "metrics_error": metrics_error,
        "companion": companion,
        "relay": run.relay,
        "wall_s": wall_s,
        "children_cpu_s": (cpu1.children_user + cpu1.children_system
                           - cpu0.children_user - cpu0.children_system),
        "paths": {name: _relative(path, root) for name, path in (
            ("folder", folder), ("sitl_tlog", tlog), ("companion_out", folder / "companion"),
            ("sitl_log", folder / "sitl.log"), ("companion_log", folder / "companion.log"))}
            | ({"mission": _relative(Path(task.mission), root)} if task.mission else {}),
    })
    write_text_atomic(folder / RESULT_NAME, json.dumps(result, indent=1) + "\n")
    return dict(result)


def _relative(path: Path, root: Path) -> str:
    """Inside the campaign's folder, relative to it; a file outside (a spec's mission) by
    its name, so the table does not depend on where the folder is."""
    rel = os.path.relpath(path, root)
    return path.name if rel.startswith("..") else rel


def _relative_inputs(scenario: Scenario, root: Path) -> dict[str, Any]:
    inputs = scenario.inputs()
    for key in PATH_KEYS:
        value = inputs[key]
        if isinstance(value, str) and os.path.isabs(value):
            inputs[key] = os.path.basename(value)
    return inputs


def error_result(task: Task, reason: str) -> dict[str, Any]:
    """The record of a scenario whose task itself failed (a worker died, a bug), written
    like any other so the campaign reports it."""
    result = {"key": task.key, "inputs": _relative_inputs(task.scenario,
                                                          Path(task.campaign_dir)),
              "outcome": "error", "reason": reason, "exit": {"sitl": None, "companion": None},
              "metrics": None, "metrics_error": None, "companion": None, "relay": None,
              "wall_s": None, "children_cpu_s": None,
              "paths": {"folder": os.path.relpath(task.folder, task.campaign_dir)}}
    task.folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(task.folder / RESULT_NAME, json.dumps(result, indent=1) + "\n")
    return result


__all__ = ["OUTCOMES", "RESULT_NAME", "RETRIED", "Task", "companion_command", "error_result",
           "kill_live_groups", "run_scenario", "sitl_command"]
