"""The demo's processes and phases: the clock group and the SITLs, then survey, map, field.

Every process is the package's own command line, run as on real hardware (one process per
SITL, one per companion), started and stopped by `companion.demo.procs.Supervisor`; every
wait has a wall-clock deadline (`settings.Deadlines`); the demo itself only sleeps between
progress ticks. How the vehicles share one time: docs/demo.md.
"""

from __future__ import annotations

import asyncio
import sys
import time
import traceback
from collections.abc import Awaitable, Callable
from pathlib import Path

from companion.demo.errors import PhaseError, ProcessError
from companion.demo.layout import OutLayout
from companion.demo.metrics import PhaseResult
from companion.demo.procs import Child, Supervisor
from companion.demo.progress import PhaseProgress, tlog_sim_s
from companion.demo.settings import (
    COPTER,
    PLANE,
    ROVER,
    DemoSettings,
    VehicleSpec,
    parcel_f,
)
from mission_io.atomic import write_bytes_atomic, write_text_atomic

HOST = "127.0.0.1"
#: the clock group's quantum: one barrier per 50 Hz state (20 ms of simulated skew at most)
#: instead of one per 100 Hz plant step (benchmarks/bench_clock_group.py)
QUANTUM_MS = 20


#: the quadrotor's return over Parcel F's canopy: the paper's 3 m clears its tallest rows by
#: 0.70 m only, 3.29 m by the 1 m the job keeps (docs/control_copter.md §9)
COPTER_RETURN_AGL_M = 3.4


def _py(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


class Demo:
    """One run of the demo: its processes, and the results of the phases run so far."""

    def __init__(self, settings: DemoSettings, supervisor: Supervisor,
                 log: Callable[[str], None]) -> None:
        self.settings = settings
        self.layout = OutLayout(settings.out)
        self.sup = supervisor
        self.log = log
        self.sitls: dict[str, Child] = {}
        self.ports: dict[str, int] = {}
        self.standbys: dict[str, Child] = {}
        self.results: list[PhaseResult] = []
        self.tick_s = 0.5 if sys.stderr.isatty() else 1.0

    # ------------------------------------------------------------------ vehicles
    def vehicles(self) -> list[VehicleSpec]:
        """The SITLs this run needs: the plane for the survey, the rover and the quadrotor
        for the field work; all of them from the start, so that they share one time."""
        out = []
        if self.settings.runs("survey"):
            out.append(PLANE)
        if self.settings.runs("field"):
            out += [ROVER, COPTER]
        return out

    async def start_vehicles(self) -> None:
        specs = self.vehicles()
        if not specs:
            return
        d = self.settings.deadlines
        group = await self.sup.start("clock-group", _py(
            "sitl", "clock-group", "--members", str(len(specs)), "--listen", f"{HOST}:0",
            "--join-timeout-s", str(d.start_s), "--quantum-ms", str(QUANTUM_MS)))
        _, _, group_port = await group.listening(d.start_s)
        self.layout.tlog("x").parent.mkdir(parents=True, exist_ok=True)
        pacing = [] if self.settings.realtime else ["--lockstep"]
        for spec in specs:
            self.sitls[spec.name] = await self.sup.start(f"sitl-{spec.name}", _py(
                "sitl", *spec.sitl_args(), "--connect", f"udpin:{HOST}:0", *pacing,
                "--clock-group", f"{HOST}:{group_port}", "--seed", str(self.settings.seed),
                "--record", str(self.layout.tlog(spec.name))))
        for spec in specs:
            _, _, self.ports[spec.name] = await self.sitls[spec.name].listening(d.start_s)
        if self.settings.realtime:
            for spec in specs:
                self.log(f"{spec.name} (system {spec.sysid}, {spec.autopilot}): Mission Planner"
                         f" / QGroundControl: UDP client to {HOST}:{self.ports[spec.name]}")
        if not self.settings.realtime and PLANE in specs and len(specs) > 1:
            # the rover and the quadrotor wait for their work in lockstep (standby.py)
            for spec in specs:
                if spec is not PLANE:
                    self.standbys[spec.name] = await self.sup.start(
                        f"standby-{spec.name}", _py("companion.demo.standby", self.url(spec),
                                                    "--timeout", str(d.start_s)))
            for child in self.standbys.values():
                await child.line("answering system", d.start_s)

    def url(self, spec: VehicleSpec) -> str:
        return f"udpout:{HOST}:{self.ports[spec.name]}"

    async def stop_standbys(self) -> None:
        for child in self.standbys.values():
            await child.stop(self.settings.deadlines.stop_s)
        self.standbys.clear()

    # ------------------------------------------------------------------ phase framing
    def _group_tlog(self) -> Path | None:
        for name in ("rover", "copter", "plane"):
            if name in self.sitls and self.sitls[name].running:
                return self.layout.tlog(name)
        return None

    async def _phase(self, name: str, body: Callable[[PhaseResult, PhaseProgress],
                                                     Awaitable[None]]) -> PhaseResult:
        result = PhaseResult(name)
        self.results.append(result)
        bar = PhaseProgress(name)
        tlog = self._group_tlog()
        sim0 = tlog_sim_s(tlog) if tlog is not None else None
        cpu0 = {c.name: c.cpu_now_s() for c in self.sup.children}
        running0 = {c.name for c in self.sup.children if c.running}
        start = time.monotonic()
        try:
            await body(result, bar)
            result.completed = True
        except (ProcessError, PhaseError) as exc:
            result.error = str(exc)
        except Exception as exc:  # a bug: say so, and still stop everything and report
            traceback.print_exc()
            result.error = f"internal error: {type(exc).__name__}: {exc}"
        except asyncio.CancelledError:
            result.error = "interrupted"
            raise
        finally:
            result.wall_s = time.monotonic() - start
            if tlog is not None:
                sim1 = tlog_sim_s(tlog)
                if sim1 is not None:
                    result.sim_s = sim1 - (sim0 or 0.0)
            for child in self.sup.children:  # those that ran during the phase
                if child.name in running0 or child.name not in cpu0:
                    result.cpu_s[child.name] = child.cpu_now_s() - cpu0.get(child.name, 0.0)
            bar.finish(result.completed, result.error.splitlines()[0] if result.error else "")
        return result

    async def _watch(self, child: Child, bar: PhaseProgress, deadline_s: float,
                     tlog: Path | None = None, expected_sim_s: float | None = None,
                     base: float = 0.0, share: float = 1.0) -> int:
        """Wait for `child` to exit (its status), ticking the bar; ProcessError past the
        deadline."""
        end = time.monotonic() + deadline_s
        sim0 = tlog_sim_s(tlog) if tlog is not None else None
        exit_wait = asyncio.ensure_future(child.wait())
        try:
            while not exit_wait.done():
                if time.monotonic() >= end:
                    raise ProcessError(f"{child.name} still running after {deadline_s:g} s")
                await asyncio.wait({exit_wait}, timeout=self.tick_s)
                sim = tlog_sim_s(tlog) if tlog is not None else None
                fraction = None
                if sim is not None and expected_sim_s:
                    fraction = base + share * min((sim - (sim0 or 0.0)) / expected_sim_s, 0.99)
                bar.update(fraction, sim - (sim0 or 0.0) if sim is not None else None)
            return exit_wait.result()
        finally:
            exit_wait.cancel()

    # ------------------------------------------------------------------ phase 1: survey
    async def survey(self) -> PhaseResult:
        return await self._phase("survey", self._survey)

    async def _survey(self, result: PhaseResult, bar: PhaseProgress) -> None:
        from mission_io.camera import camera_named
        from mission_io.survey import SurveySettings, plan_survey
        from mission_io.survey_plot import render_png
        from mission_io.terrain import open_terrain
        from mission_io.waypoints import format_waypoints

        s = self.settings.survey
        bar.update(0.0, note="planning the survey")
        plan = plan_survey(parcel_f(), SurveySettings(
            camera=camera_named(s.camera), height_m=s.height_m, front_overlap=s.front_overlap,
            side_overlap=s.side_overlap, trigger_hz=s.trigger_hz, speed_m_s=s.speed_m_s),
            open_terrain("parcel-f"))
        write_text_atomic(self.layout.mission, format_waypoints(plan.mission))
        write_bytes_atomic(self.layout.mission_png, render_png(plan))
        summary = plan.summary()
        result.notes.append(f"{summary['lanes']} lanes, {summary['length_m'] / 1e3:.2f} km, "
                            f"{len(plan.mission.items)} items")
        d = self.settings.deadlines
        (self.layout.survey / "metrics.json").unlink(missing_ok=True)  # an earlier run's
        job = await self.sup.start("companion-plane", _py(
            "companion", "run", "--vehicle", "plane", "--connect", self.url(PLANE),
            "--mission", str(self.layout.mission), "--terrain", "parcel-f",
            "--controller", s.controller, "--out", str(self.layout.survey),
            "--timeout", str(d.start_s)))
        bar.update(note="flying")
        status = await self._watch(job, bar, d.survey_s, self.layout.tlog(PLANE.name),
                                   float(summary["length_m"]) / s.speed_m_s)
        # its phase is over: the plane's SITL leaves the clock group (LEAVE on exit)
        await self.sitls[PLANE.name].stop(d.stop_s)
        await self.stop_standbys()
        if status != 0:
            raise PhaseError(f"the plane's job failed: {job.describe_exit()}")

    # ------------------------------------------------------------------ phase 2: map
    async def map(self) -> PhaseResult:
        return await self._phase("map", self._map)

    async def _map(self, result: PhaseResult, bar: PhaseProgress) -> None:
        tlog = self.layout.tlog(PLANE.name)
        if not tlog.is_file():
            raise PhaseError(f"the map needs the survey's recording {tlog} (run the survey "
                             "phase first: --phases survey,map)")
        d = self.settings.deadlines
        end = time.monotonic() + d.map_s
        bar.update(0.0, note="synthetic Parcel F cloud")
        self.layout.cloud.parent.mkdir(parents=True, exist_ok=True)
        synth = await self.sup.start("map-synth", _py(
            "companion", "map", "synth", "--out", str(self.layout.cloud),
            "--density", f"{self.settings.cloud_density:g}", "--seed", str(self.settings.seed)))
        if await self._watch(synth, bar, end - time.monotonic()) != 0:
            raise PhaseError(f"map synth failed: {synth.describe_exit()}")
        bar.update(0.35, note="kept where the photos saw, then built")
        seen = await self.sup.start("map-from-survey", _py(
            "companion", "map", "from-survey", "--tlog", str(tlog), "--cloud",
            str(self.layout.cloud), "--terrain", "parcel-f", "--out", str(self.layout.seen),
            "--min-views", str(self.settings.min_views), "--sysid", str(PLANE.sysid),
            "--build"))
        if await self._watch(seen, bar, end - time.monotonic()) != 0:
            raise PhaseError(f"map from-survey failed: {seen.describe_exit()}")
        if not (self.layout.map / "rows.geojson").is_file():
            raise PhaseError(f"map from-survey wrote no map in {self.layout.map}")
        result.notes.extend(line for line in seen.stdout_lines[-2:] if line.strip())

    # ------------------------------------------------------------------ phase 3: field
    async def field(self) -> PhaseResult:
        return await self._phase("field", self._field)

    async def _field(self, result: PhaseResult, bar: PhaseProgress) -> None:
        if not (self.layout.map / "rows.geojson").is_file():
            raise PhaseError(f"the field phase needs the map {self.layout.map} (run the map "
                             "phase first)")
        await self.stop_standbys()  # the field's companions answer the states from now on
        (self.layout.field / "field.json").unlink(missing_ok=True)  # an earlier run's
        d = self.settings.deadlines
        bar.update(note="the rover and the quadrotor in the rows")
        job = await self.sup.start("companion-field", _py(
            "companion", "field", "--map", str(self.layout.map), "--rover", self.url(ROVER),
            "--copter", self.url(COPTER), "--out", str(self.layout.field),
            "--seed", str(self.settings.seed), "--rover-start", ROVER.lat_lon(),
            "--copter-start", COPTER.lat_lon(), "--copter-return-agl-m",
            f"{COPTER_RETURN_AGL_M!r}", "--rover-tlog", str(self.layout.tlog(ROVER.name)),
            "--copter-tlog", str(self.layout.tlog(COPTER.name))))
        status = await self._watch(job, bar, d.field_s, self.layout.tlog(ROVER.name))
        if status != 0:
            raise PhaseError(f"companion field failed: {job.describe_exit()}")


__all__ = ["Demo"]
