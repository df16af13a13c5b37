"""What one simulated state costs: CPU and Python calls per state, SITL and companion side by
side, for the plane, the rover and the copter in lockstep.

    python -m benchmarks.bench_step_cost [--vehicles plane,rover4ws,copter] [--states N]
                                         [--baseline DIR] [--out FILE]

Each vehicle is one lockstep pair of processes, as a closed loop runs them:

- the SITL (`sitl --lockstep --record`, its CLI settings), run by `run_autopilot` with a
  window on its gated states (ODOMETRY at 50 Hz) while its own autopilot flies (the plane's
  and the copter's take-off and loiter or hover at 30 m; the rover holds): the physics steps,
  the onboard autopilot, the telemetry streams, the link and the tlog;
- the companion: `open_vehicle` with a tlog, the `OffboardRunner` answering every state with a
  telemetry row per state (`companion.run`'s writer of telemetry.csv), first stamp-only
  (the SITL's autopilot in charge), then a job commanding through PX4 OFFBOARD with a fixed
  SET_ACTUATOR_CONTROL_TARGET (the message the plane's, rover's and copter's controllers
  send): the controllers themselves are benchmarked elsewhere (bench_trmpc,
  bench_rover_control, bench_copter_mpc), this is everything around them. The vehicle is
  armed (forced) for the commanding phase, so the plant moves (the rover drives).

Measured in windows of `states` states after a warm-up, each side on its own: CPU (user +
system, `getrusage`) per state, and, in a second run under cProfile, the Python
function calls per state, a count that does not depend on the machine's load. `--baseline
DIR` measures another checkout (e.g. `git archive main | tar -x -C DIR`) the same way in the
same run, for a before/after. Lockstep makes the two take turns, so `1 / (SITL + companion CPU
per state) / 50` is the real-time factor the pair could reach with a core to itself
(`cpu_bound_real_time_factor`); the pace it had in the window (`real_time_factor_under_load`,
simulated over wall seconds) depends on everything else the machine was doing.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import json
import os
import pstats
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
VEHICLES = ("plane", "rover4ws", "copter")
STATE_RATE_HZ = 50.0
#: the fixed command per vehicle (SET_ACTUATOR_CONTROL_TARGET group 0, PX4's mixer inputs):
#: the plane at some throttle, the rover's four wheels and two axles (mission_io.rover4ws: a
#: gentle forward drive), the copter near hover thrust
CONTROLS = {"plane": [0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0, 0.0],
            "rover4ws": [0.05, 0.05, 0.2, 0.2, 0.2, 0.2, 0.0, 0.0],
            "copter": [0.0, 0.0, 0.0, 0.55, 0.0, 0.0, 0.0, 0.0]}
_PORT = re.compile(r"listening on udpin:[^\s:]+:(\d+)")


def _cpu() -> tuple[float, float]:
    """This process's user and system CPU seconds so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime, usage.ru_stime


# ---------------------------------------------------------------------------- the SITL side


def _sitl_side(vehicle: str, port: int, warm: int, states: int, profile: bool,
               tlog: str) -> None:
    from sitl.autopilot.core import Autopilot
    from sitl.autopilot.endpoint import run_autopilot
    from sitl.cli import parse_args, settings_from_args

    url = f"udpout:127.0.0.1:{port}"
    args = parse_args(["--vehicle", vehicle, "--autopilot", "px4", "--connect", url,
                       "--lockstep", "--seed", "1"])
    ap = Autopilot(settings_from_args(args))
    prof = cProfile.Profile() if profile else None
    seen = 0
    marks: dict[str, tuple[tuple[float, float], int]] = {}

    def window(ap: Autopilot) -> bool:  # called before every step
        nonlocal seen
        if ap.published_stamp_us is not None:
            seen += 1
            if seen == warm:
                marks["start"] = (_cpu(), ap.clock.steps)
                if prof is not None:
                    prof.enable()
            elif seen == warm + states:
                if prof is not None:
                    prof.disable()
                c1, s1 = _cpu(), ap.clock.steps
                c0, s0 = marks["start"]
                out: dict[str, Any] = {"states": states, "steps": s1 - s0,
                                       "cpu_s": c1[0] + c1[1] - c0[0] - c0[1],
                                       "system_cpu_s": c1[1] - c0[1]}
                if prof is not None:
                    out["calls"] = pstats.Stats(prof).total_calls  # type: ignore[attr-defined]
                    out["top"] = _top(prof)
                    _dump(prof, f"sitl-{vehicle}")
                # the report now; the SITL runs on (answering its companion) until stopped
                print(json.dumps(out), flush=True)
        return False

    asyncio.run(run_autopilot(ap, url, tlog_path=tlog, until=window))


# ---------------------------------------------------------------------------- the companion side


def _companion_side(vehicle: str, warm: int, states: int, profile: bool,
                    out_dir: str) -> dict[str, Any]:
    return asyncio.run(_companion(vehicle, warm, states, profile, Path(out_dir)))


async def _companion(vehicle: str, warm: int, states: int, profile: bool,
                     out_dir: Path) -> dict[str, Any]:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from companion.run import _Outputs
    from companion.services.offboard import OffboardRunner, RunnerSettings, px4_offboard
    from companion.vehicle import VehicleSettings, open_vehicle

    outputs = _Outputs(out_dir)  # run.tlog and telemetry.csv as `companion run` writes them
    assert outputs.tlog_part is not None
    settings = VehicleSettings(tlog_path=os.fspath(outputs.tlog_part), connect_timeout_s=60)
    prof = cProfile.Profile() if profile else None
    results: dict[str, Any] = {}
    loop = asyncio.get_running_loop()
    controls = CONTROLS[vehicle]

    class Window:
        """Counts the states a phase answers and measures the `states` after `skip`."""

        def __init__(self, name: str, skip: int) -> None:
            self.name = name
            self.skip = skip
            self.seen = 0
            self.start = (0.0, 0.0)
            self.wall = 0.0
            self.done = loop.create_future()

        def tick(self) -> None:
            self.seen += 1
            if self.seen == self.skip:
                self.start = _cpu()
                self.wall = time.perf_counter()
                if prof is not None:
                    prof.enable()
            elif self.seen == self.skip + states:
                if prof is not None:
                    prof.disable()
                now = _cpu()
                entry: dict[str, Any] = {
                    "states": states, "cpu_s": now[0] + now[1] - self.start[0] - self.start[1],
                    "system_cpu_s": now[1] - self.start[1],
                    "wall_s": time.perf_counter() - self.wall}
                if prof is not None:
                    stats = pstats.Stats(prof)
                    entry["calls"] = stats.total_calls  # type: ignore[attr-defined]
                    entry["top"] = _top(prof)
                    _dump(prof, f"companion-{vehicle}-{self.name}")
                    prof.clear()
                results[self.name] = entry
                self.done.set_result(None)

    phase = Window("stamp_only", 2 * warm)
    counting = False  # from the take-off on

    class Fixed:
        """The job's controller: one fixed command per state until its window is measured."""

        def step(self, state: Any) -> list[Any]:
            phase.tick()
            return [mavlink.MAVLink_set_actuator_control_target_message(0, 0, 0, 0, controls)]

        @property
        def done(self) -> bool:
            return phase.done.done()

    def on_state(msg: Any) -> None:
        outputs.on_state(msg)
        if counting and phase.name == "stamp_only":
            phase.tick()

    def on_open(link: Any) -> None:
        print(f"listening on udpin:127.0.0.1:{link.local_address[1]}", flush=True)

    async with open_vehicle("udpin:127.0.0.1:0", settings, on_open=on_open) as v:
        outputs.vehicle = v
        async with OffboardRunner(v, RunnerSettings(), on_state=on_state) as runner:
            async with asyncio.timeout(600):
                # the SITL's own autopilot flies first (a take-off, then its loiter or hover;
                # the rover holds), answered stamp-only: the SITL's window is in there
                await v.arm(force=True)
                if v.kind.is_aircraft:
                    await v.takeoff(30.0)
                counting = True
                await phase.done
                phase = Window("commanding", warm)
                await runner.run(Fixed(), px4_offboard())
    outputs.finish({"note": "bench_step_cost"})
    return results


def _dump(prof: cProfile.Profile, name: str) -> None:
    """With BENCH_STEP_COST_PROFILES=DIR in the environment, keep the window's profile there."""
    folder = os.environ.get("BENCH_STEP_COST_PROFILES")
    if folder:
        prof.dump_stats(Path(folder) / f"{name}.prof")


def _top(prof: cProfile.Profile, count: int = 12) -> list[str]:
    """The functions with the most own time in the window (for reading, not comparing)."""
    stats = pstats.Stats(prof)
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])  # type: ignore[attr-defined]
    out = []
    for (path, line, name), (_, calls, own_s, _, _) in rows[:count]:
        where = f"{Path(path).name}:{line}({name})" if path != "~" else name
        out.append(f"{calls} calls {own_s * 1e3:.0f} ms {where}")
    return out


# ---------------------------------------------------------------------------- one pair


def _pair(root: Path, vehicle: str, warm: int, states: int, profile: bool) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    me = [sys.executable, str(Path(__file__).resolve())]
    flags = ["--warm", str(warm), "--states", str(states)] + (["--profile"] if profile else [])
    with tempfile.TemporaryDirectory(prefix="bench-step-cost-") as tmp:
        companion = subprocess.Popen(
            [*me, "--side", "companion", "--vehicle", vehicle, "--dir", tmp, *flags],
            cwd=root, env=env, stdout=subprocess.PIPE, text=True)
        sitl = None
        try:
            assert companion.stdout is not None
            line = companion.stdout.readline()
            match = _PORT.search(line)
            if match is None:
                raise RuntimeError(f"the companion side printed no port: {line!r}")
            sitl = subprocess.Popen(
                [*me, "--side", "sitl", "--vehicle", vehicle, "--port", match.group(1),
                 "--dir", tmp, *flags],
                cwd=root, env=env, stdout=subprocess.PIPE, text=True)
            c_out, _ = companion.communicate(timeout=900)
            sitl.terminate()  # it measured its window by now, or never will
            s_out, _ = sitl.communicate(timeout=120)
        finally:
            for proc in (companion, sitl):
                if proc is not None and proc.poll() is None:
                    proc.kill()
                    proc.wait()
    c_lines = [x for x in c_out.splitlines() if x.startswith("{")]
    s_lines = [x for x in s_out.splitlines() if x.startswith("{")]
    if not c_lines or not s_lines:
        raise RuntimeError(f"{vehicle}: a side reported nothing "
                           f"(companion {companion.returncode}, SITL {sitl.returncode})")
    return {"companion": json.loads(c_lines[-1]), "sitl": json.loads(s_lines[-1])}


def _summary(cpu: dict[str, Any], calls: dict[str, Any] | None) -> dict[str, Any]:
    sitl, comp = cpu["sitl"], cpu["companion"]
    sitl_ms = 1e3 * sitl["cpu_s"] / sitl["states"]
    out: dict[str, Any] = {
        "sitl": {"cpu_ms_per_state": round(sitl_ms, 3),
                 "system_cpu_ms_per_state": round(1e3 * sitl["system_cpu_s"] / sitl["states"],
                                                  3),
                 "physics_steps_per_state": sitl["steps"] / sitl["states"]},
        "companion": {phase: {"cpu_ms_per_state": round(1e3 * w["cpu_s"] / w["states"], 3),
                              "system_cpu_ms_per_state": round(
                                  1e3 * w["system_cpu_s"] / w["states"], 3)}
                      for phase, w in comp.items()},
    }
    for phase, w in comp.items():
        total_ms = sitl_ms + 1e3 * w["cpu_s"] / w["states"]
        out.setdefault("cpu_bound_real_time_factor", {})[phase] = round(
            1e3 / total_ms / STATE_RATE_HZ, 2)
        if "wall_s" in w:  # the pair's pace as it was, on a machine shared with others
            out.setdefault("real_time_factor_under_load", {})[phase] = round(
                w["states"] / STATE_RATE_HZ / w["wall_s"], 2)
    if calls is not None:
        s, c = calls["sitl"], calls["companion"]
        out["sitl"]["python_calls_per_state"] = round(s["calls"] / s["states"], 1)
        out["sitl"]["top_under_cprofile"] = s["top"]
        for phase, w in c.items():
            out["companion"][phase]["python_calls_per_state"] = round(w["calls"] / w["states"],
                                                                      1)
            out["companion"][phase]["top_under_cprofile"] = w["top"]
    return out


def run(vehicles: tuple[str, ...] = VEHICLES, states: int = 500, warm: int = 100,
        baseline: str | None = None, calls: bool = True) -> dict[str, Any]:
    roots = {"this": ROOT} if baseline is None else {"baseline": Path(baseline), "this": ROOT}
    out: dict[str, Any] = {"states_per_window": states, "warm_up_states": warm,
                           "state_rate_hz": STATE_RATE_HZ, "cpus": os.cpu_count(),
                           "load_average_1min": os.getloadavg()[0],
                           "note": "CPU measured under whatever load the machine has; the "
                                   "call counts do not depend on it"}
    for name, root in roots.items():
        out[name] = {"root": str(root)}
        for vehicle in vehicles:
            cpu = _pair(root, vehicle, warm, states, profile=False)
            counted = _pair(root, vehicle, warm, states, profile=True) if calls else None
            out[name][vehicle] = _summary(cpu, counted)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", choices=("sitl", "companion"), help=argparse.SUPPRESS)
    parser.add_argument("--vehicle", choices=VEHICLES, help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--dir", help=argparse.SUPPRESS)
    parser.add_argument("--profile", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--vehicles", default=",".join(VEHICLES))
    parser.add_argument("--states", type=int, default=500, help="states per measured window")
    parser.add_argument("--warm", type=int, default=100, help="states before each window")
    parser.add_argument("--baseline", metavar="DIR", help="another checkout, measured too")
    parser.add_argument("--no-calls", action="store_true", help="skip the cProfile runs")
    parser.add_argument("--out", help="also write the JSON here")
    args = parser.parse_args()
    if args.side == "sitl":
        # in the companion's stamp-only phase, which starts counting (2 * warm) a few
        # states after the SITL's first state (its connection, arming and take-off)
        _sitl_side(args.vehicle, args.port, 2 * args.warm, args.states, args.profile,
                   str(Path(args.dir) / "sitl.tlog"))
        return 0
    if args.side == "companion":
        print(json.dumps(_companion_side(args.vehicle, args.warm, args.states, args.profile,
                                         args.dir)))
        return 0
    result = run(tuple(args.vehicles.split(",")), args.states, args.warm, args.baseline,
                 not args.no_calls)
    text = json.dumps(result, indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
