"""What each scenario flies: its mission file, planned once per distinct survey.

A plane scenario with `parcel` and `height_m` flies the snake survey that
``mission-io survey PARCEL --camera rededge --height-m H [--terrain T]`` writes (the same
library calls, in-process: one plan per distinct parcel, height and terrain, shared by every
scenario that flies it); a scenario with `mission` flies that file as it is; one whose job
follows a map (`map`, `route`) has no mission here.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from companion.campaign.errors import SpecError
from companion.campaign.jobs import JOBS
from companion.campaign.spec import Scenario, file_digest
from mission_io.atomic import write_bytes_atomic, write_text_atomic
from mission_io.errors import MissionIoError
from mission_io.files import read_mission

CAMERA = "rededge"  # the paper's MicaSense RedEdge


@dataclass(frozen=True)
class Flight:
    """A scenario's mission: the file (None: a job that follows a map, not a mission), its
    home (lat, lon, alt AMSL) and its planned photos (None: no camera plan)."""

    mission: str | None
    home: tuple[float, float, float] | None
    planned_photos: int | None
    command: str


def _home(path: str) -> tuple[float, float, float] | None:
    mission = read_mission(path)
    home = mission.home
    if home is None or (home.x == 0 and home.y == 0):
        return None  # no home in the file: the SITL keeps its own
    return (float(home.x), float(home.y), float(home.z))


def survey_flight(scenario: Scenario, folder: Path) -> Flight:
    """The survey of `scenario` (parcel, height_m, terrain), planned into `folder` unless a
    plan of the same inputs is there already. MissionIoError (SurveyError) if the planner
    refuses it."""
    # deferred: shapely, pyproj and matplotlib only when a survey is planned
    from mission_io.camera import camera_named
    from mission_io.parcel import read_parcel
    from mission_io.survey import SurveySettings, plan_survey
    from mission_io.survey_plot import render_png
    from mission_io.terrain import open_terrain
    from mission_io.waypoints import format_waypoints

    assert scenario.parcel is not None and scenario.height_m is not None
    terrain = scenario.terrain
    identity = json.dumps({
        "parcel": file_digest(scenario.parcel), "height_m": scenario.height_m,
        "speed_m_s": scenario.speed_m_s, "trigger_hz": scenario.trigger_hz,
        "terrain": (terrain if terrain in (None, "parcel-f") else file_digest(terrain)),
        "camera": CAMERA}, sort_keys=True)
    key = hashlib.sha256(identity.encode()).hexdigest()[:12]
    command = (f"mission-io survey {scenario.parcel} --camera {CAMERA} --height-m "
               f"{scenario.height_m:g} --speed-m-s {scenario.speed_m_s:g} --trigger-hz "
               f"{scenario.trigger_hz:g}" + (f" --terrain {terrain}" if terrain else ""))
    path = folder / f"survey-{scenario.height_m:g}m-{key}.waypoints"
    summary_path = path.with_suffix(".json")
    if path.is_file() and summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        return Flight(os.fspath(path), _home(os.fspath(path)), summary.get("photos"), command)
    settings = SurveySettings(camera=camera_named(CAMERA), height_m=scenario.height_m,
                              speed_m_s=scenario.speed_m_s, trigger_hz=scenario.trigger_hz)
    plan = plan_survey(read_parcel(scenario.parcel), settings,
                       open_terrain(terrain) if terrain is not None else None)
    folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, format_waypoints(plan.mission))
    write_bytes_atomic(path.with_suffix(".png"), render_png(plan))
    summary = {**plan.summary(), "command": command, "warnings": list(plan.warnings)}
    write_text_atomic(summary_path, json.dumps(summary, indent=2) + "\n")
    return Flight(os.fspath(path), _home(os.fspath(path)), summary.get("photos"), command)


def prepare_flights(spec_path: str, scenarios: list[Scenario], folder: Path,
                    labels: list[str]) -> list[Flight]:
    """The flight of each scenario (in order); a survey the planner refuses or a mission
    file that cannot be read is a SpecError naming the scenario (by its label)."""
    flights: list[Flight] = []
    cache: dict[tuple[object, ...], Flight] = {}
    for number, (scenario, text) in enumerate(zip(scenarios, labels, strict=True), start=1):
        key = (scenario.parcel, scenario.height_m, scenario.speed_m_s, scenario.trigger_hz,
               scenario.terrain, scenario.mission)
        if JOBS[scenario.pair].flies == "map":  # the job follows its map: nothing to plan
            flights.append(Flight(None, None, None, f"(the map {scenario.map})"))
            continue
        flight = cache.get(key)
        if flight is None:
            try:
                if scenario.mission is not None:
                    flight = Flight(scenario.mission, _home(scenario.mission), None,
                                    f"(the mission file {scenario.mission})")
                else:
                    flight = survey_flight(scenario, folder)
            except (MissionIoError, OSError) as exc:
                raise SpecError(spec_path, None, f"scenario {number} ({text}): {exc}") from None
            cache[key] = flight
        flights.append(flight)
    return flights


__all__ = ["CAMERA", "Flight", "prepare_flights", "survey_flight"]
