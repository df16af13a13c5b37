"""Which `companion run` command line runs a (vehicle, controller) pair: one small table.

Each row is the job's contract, the arguments that follow ``companion run --vehicle V
--connect URL --out DIR``:

    plane/trmpc, plane/mpc   --controller trmpc|mpc --mission FILE [--terrain FILE|parcel-f]
    copter/autopilot         --mission FILE               (the autopilot's own AUTO)
    copter/mpc               --map DIR [--route DIR]      (the quadrotor's MPC job)
    rover4ws/cascade         --map DIR [--route DIR]      (the 4WS rover's row-following job)

Whether this build's `companion run` has a pair's job is not written down here: it is asked.
Before anything runs, each distinct command line of the campaign goes through `companion
run`'s own argument parser and input check (everything it checks before it connects), so a job
that is not in this build yet is a one-line spec error naming the pair and `companion run`'s
own reason, and the same spec runs as it is once the job is merged.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

from companion.campaign.spec import Scenario

#: what each job flies: a survey (parcel + height_m) or a mission file; a mission file; a map
FLIES = ("survey", "mission", "map")


@dataclass(frozen=True)
class Job:
    """A pair's `companion run` arguments (after --vehicle/--connect/--out): ``{name}`` is
    filled with the scenario's value; an argument pair whose value is None is left out (the
    optional ones: ``--terrain``, ``--route``). `flies` says what a scenario must give."""

    args: tuple[str, ...]
    flies: str
    what: str

    def __post_init__(self) -> None:
        if self.flies not in FLIES:
            raise ValueError(f"flies must be one of {FLIES}, not {self.flies!r}")


_SURVEY = ("--mission", "{mission}", "--terrain", "{terrain}")
_MAP = ("--map", "{map}", "--route", "{route}")

#: (vehicle, controller) -> its job
JOBS: dict[tuple[str, str], Job] = {
    ("plane", "trmpc"): Job(("--controller", "trmpc", *_SURVEY), "survey",
                            "the terrain-following survey with the tube MPC"),
    ("plane", "mpc"): Job(("--controller", "mpc", *_SURVEY), "survey",
                          "the terrain-following survey with the plain MPC"),
    ("copter", "autopilot"): Job(("--mission", "{mission}"), "mission",
                                 "the mission flown in the autopilot's own AUTO"),
    ("copter", "mpc"): Job(_MAP, "map", "the quadrotor's MPC along the map's rows"),
    ("rover4ws", "cascade"): Job(_MAP, "map",
                                 "the 4WS rover's steering law and wheel-speed QP along the "
                                 "map's rows"),
}


def controllers(vehicle: str) -> list[str]:
    return [c for v, c in JOBS if v == vehicle]


def _name(pair: tuple[str, str]) -> str:
    return f"{pair[0]}/{pair[1]}"


def unknown(scenarios: Iterable[Scenario]) -> str | None:
    """One line naming every pair the scenarios ask for that no job is listed for, or None."""
    missing = sorted({s.pair for s in scenarios if s.pair not in JOBS},
                     key=lambda p: (p[0], p[1]))
    if not missing:
        return None
    named = "; ".join(f"controller {c!r} is unknown for the {v} (known: "
                      f"{', '.join(controllers(v))})" for v, c in missing)
    return f"cannot run {', '.join(_name(p) for p in missing)}: {named}"


def requirement(scenario: Scenario) -> str | None:
    """What the scenario lacks (or has too much of) for its job, or None."""
    job = JOBS[scenario.pair]
    pair = _name(scenario.pair)
    survey_given = (scenario.parcel is not None or scenario.height_m is not None
                    or _survey_settings_given(scenario))
    if job.flies != "map" and (scenario.map is not None or scenario.route is not None):
        return f"{pair} flies a {'survey' if job.flies == 'survey' else 'mission file'}: " \
               "map and route do not apply"
    if job.flies == "survey":
        if scenario.mission is None and (scenario.parcel is None or scenario.height_m is None):
            return f"{pair} flies a survey (parcel and height_m) or a mission file (mission)"
        if scenario.mission is not None and scenario.height_m is not None:
            return f"{pair}: height_m is for a survey of parcel, not for a mission file"
        if scenario.mission is not None and _survey_settings_given(scenario):
            return f"{pair}: speed_m_s and trigger_hz are for a survey of parcel"
        return None
    if job.flies == "mission":
        if scenario.mission is None:
            return f"{pair} flies a mission file: give mission"
        if survey_given:
            return (f"{pair} flies its mission file as written: parcel, height_m, speed_m_s "
                    "and trigger_hz do not apply")
        return None
    if scenario.map is None:
        return f"{pair} drives a `companion map build` folder: give map (and route, optional)"
    if survey_given or scenario.mission is not None:
        return (f"{pair} follows the map's rows: parcel, height_m, speed_m_s, trigger_hz and "
                "mission do not apply")
    return None


def _survey_settings_given(scenario: Scenario) -> bool:
    return scenario.speed_m_s != 12.0 or scenario.trigger_hz != 1.0


def companion_args(scenario: Scenario, mission: str | None) -> list[str]:
    """The job's arguments for this scenario (`mission`: the file it flies, planned or given)."""
    job = JOBS[scenario.pair]
    fill: dict[str, str | None] = {"mission": mission, "terrain": scenario.terrain,
                                   "map": scenario.map, "route": scenario.route}
    out: list[str] = []
    args = list(job.args)
    i = 0
    while i < len(args):
        arg = args[i]
        value = args[i + 1] if i + 1 < len(args) else None
        if value is not None and value.startswith("{") and value.endswith("}"):
            filled = fill[value[1:-1]]
            if filled is not None:
                out += [arg, filled]
            i += 2
            continue
        out.append(arg)
        i += 1
    return out


class _Refused(Exception):
    """`companion run`'s parser refused a command line (its message)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _Refused(message)


def _run_module() -> Any:
    import companion.run  # deferred: the jobs' imports only when a campaign is checked

    return companion.run


def command_problem(vehicle: str, args: Sequence[str]) -> str | None:
    """Why this build's `companion run --vehicle VEHICLE --connect ... ARGS` would refuse the
    command line before connecting (its own one-line message), or None when it takes it."""
    run = _run_module()
    parser = _Parser(prog="companion")
    run.add_run_command(parser.add_subparsers(dest="command", parser_class=_Parser))
    argv = ["run", "--vehicle", vehicle, "--connect", "udpin:127.0.0.1:0", *args]
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            namespace = parser.parse_args(argv)
    except _Refused as exc:
        return str(exc)
    check = run.check_args  # what `companion run` checks before connecting
    from companion.errors import CompanionError
    from mission_io.errors import MissionIoError

    try:
        check(namespace)
    except (CompanionError, MissionIoError, OSError) as exc:
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return None


def refused_commands(commands: Iterable[tuple[tuple[str, str], tuple[str, ...]]]) -> str | None:
    """One line naming every pair one of whose command lines (pair, its `companion run`
    arguments) this build's `companion run` refuses, with its reason; None when it takes all.
    Each distinct command line is checked once."""
    refused: dict[tuple[str, str], str] = {}
    seen: set[tuple[tuple[str, str], tuple[str, ...]]] = set()
    for pair, args in commands:
        if pair in refused or (pair, args) in seen:
            continue
        seen.add((pair, args))
        problem = command_problem(pair[0], args)
        if problem is not None:
            job = JOBS[pair]
            shown = " ".join(os.path.basename(a) if os.path.isabs(a) else a for a in args)
            refused[pair] = (f"{_name(pair)} ({job.what}): this build's `companion run` refuses "
                             f"`--vehicle {pair[0]} {shown}`: {problem}")
    if not refused:
        return None
    return f"cannot run {', '.join(_name(p) for p in refused)}: " + "; ".join(refused.values())


__all__ = ["FLIES", "JOBS", "Job", "command_problem", "companion_args", "controllers",
           "refused_commands", "requirement", "unknown"]
