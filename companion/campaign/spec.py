"""A campaign spec (TOML) read into frozen, validated scenarios.

    [campaign]                  # optional: how each scenario is run (not part of its identity)
    name = "fig12"
    deadline_s = 1800           # wall-clock limit of one scenario (then its processes are killed)
    max_time_s = 3600           # vehicle-time limit of one job (`companion run --max-time-s`)

    [fixed]                     # one value each, for every scenario
    vehicle = "plane"
    controller = "trmpc"        # (vehicle, controller) -> a `companion run` job (campaign.jobs)
    parcel = "parcel_f.geojson" # files relative to this spec's folder, as the CLI takes them
    terrain = "parcel-f"        # (a rover's or quadrotor's job takes map = "DIR", route = "DIR")

    [grid]                      # a list each; the campaign is their product (file order)
    height_m = [150.0, 59.0]
    turbulence_m_s = [0.0, 1.0]

    [zip]                       # lists of one length, stepped together, crossed with the grid
    mass_scale = [0.9, 1.0, 1.1]
    aero_scale = [0.9, 1.0, 1.1]

    [[scenarios]]               # and/or listed scenarios: [fixed] plus these keys (not crossed)
    height_m = 100.0

    [bounds]                    # pass/fail thresholds (applied to the results, not run)
    cross_track_rms_m = 5.0

A key may appear in one of [fixed], [grid] and [zip]; a listed scenario overrides [fixed]. An
unknown table or key, a bad value or a scenario given twice is a `SpecError` naming the file
and line. The scenario keys and their defaults are `Scenario`'s fields.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from companion.campaign.errors import ScenarioValueError, SpecError

#: bump when what a result file holds, or how a scenario is run, changes meaning: every
#: scenario's identity (its hash) changes with it, so a resume reruns them all
RESULT_FORMAT = 2

VEHICLES = ("plane", "copter", "rover4ws")
AUTOPILOTS = ("ardupilot", "px4")
#: scenario keys that name files, and folders (`companion map build` / `companion plan` outputs):
#: resolved against the spec's folder; their contents, not their paths, go into a scenario's
#: identity
FILE_KEYS = ("parcel", "terrain", "mission")
DIR_KEYS = ("map", "route")
PATH_KEYS = FILE_KEYS + DIR_KEYS
BUILTIN_TERRAIN = "parcel-f"


def _number(key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioValueError(key, f"expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ScenarioValueError(key, f"expected a finite number, got {value!r}")
    return number


@dataclass(frozen=True)
class Scenario:
    """One closed loop: a vehicle and its controller against the SITL in given conditions.

    Files (`parcel`, `terrain`, `mission`) and folders (`map`, `route`) are absolute paths
    here (`terrain` may be ``"parcel-f"``, the built-in hillside). Angles in degrees as the CLI
    takes them.
    """

    vehicle: str
    controller: str
    autopilot: str = "ardupilot"
    #: the survey's height above the terrain (plane, with `parcel`), its airspeed and the
    #: camera's trigger rate (`mission-io survey --height-m --speed-m-s --trigger-hz`)
    height_m: float | None = None
    speed_m_s: float = 12.0
    trigger_hz: float = 1.0
    #: steady wind speed and the direction it blows from (also the turbulence's direction)
    wind_m_s: float = 0.0
    wind_dir_deg: float = 0.0
    #: Dryden turbulence intensity (sigma, each axis)
    turbulence_m_s: float = 0.0
    #: the SITL's seed (turbulence); also seeds the lossy relay
    seed: int = 0
    #: the plant the controller does not know: SIM_MASS_SCALE, SIM_AERO_SCALE
    mass_scale: float = 1.0
    aero_scale: float = 1.0
    #: the probability that a datagram is lost, each way, between companion and SITL
    loss: float = 0.0
    parcel: str | None = None
    terrain: str | None = None
    mission: str | None = None
    #: a `companion map build` folder and a `companion plan` route folder (the rover's and
    #: the quadrotor's jobs: `companion run --map DIR [--route DIR]`)
    map: str | None = None
    route: str | None = None

    def __post_init__(self) -> None:
        for key in ("vehicle", "controller", "autopilot"):
            value = getattr(self, key)
            if not isinstance(value, str) or not value:
                raise ScenarioValueError(key, f"expected a name, got {value!r}")
        if self.vehicle not in VEHICLES:
            raise ScenarioValueError("vehicle", f"{self.vehicle!r} is not one of "
                                     f"{', '.join(VEHICLES)}")
        if self.autopilot not in AUTOPILOTS:
            raise ScenarioValueError("autopilot", f"{self.autopilot!r} is not one of "
                                     f"{', '.join(AUTOPILOTS)}")
        if self.height_m is not None:
            height = _number("height_m", self.height_m)
            if height <= 0:
                raise ScenarioValueError("height_m", f"must be > 0, not {height:g}")
            object.__setattr__(self, "height_m", height)
        for key in ("speed_m_s", "trigger_hz"):
            value = _number(key, getattr(self, key))
            if value <= 0:
                raise ScenarioValueError(key, f"must be > 0, not {value:g}")
            object.__setattr__(self, key, value)
        for key in ("wind_m_s", "turbulence_m_s"):
            value = _number(key, getattr(self, key))
            if value < 0:
                raise ScenarioValueError(key, f"must be >= 0, not {value:g}")
            object.__setattr__(self, key, value)
        direction = _number("wind_dir_deg", self.wind_dir_deg)
        object.__setattr__(self, "wind_dir_deg", direction % 360.0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ScenarioValueError("seed", f"expected an integer >= 0, got {self.seed!r}")
        for key in ("mass_scale", "aero_scale"):
            value = _number(key, getattr(self, key))
            if value <= 0:
                raise ScenarioValueError(key, f"must be > 0, not {value:g}")
            object.__setattr__(self, key, value)
        loss = _number("loss", self.loss)
        if not 0.0 <= loss < 1.0:
            raise ScenarioValueError("loss", f"must be in [0, 1), not {loss:g}")
        object.__setattr__(self, "loss", loss)
        for key in PATH_KEYS:
            value = getattr(self, key)
            if value is not None and (not isinstance(value, str) or not value):
                kind = "folder" if key in DIR_KEYS else "file"
                raise ScenarioValueError(key, f"expected a {kind} name, got {value!r}")
        if self.parcel is not None and self.mission is not None:
            raise ScenarioValueError("mission", "give either parcel (and height_m: a survey) "
                                     "or mission (a file to fly), not both")

    @property
    def pair(self) -> tuple[str, str]:
        return (self.vehicle, self.controller)

    def inputs(self) -> dict[str, Any]:
        """The scenario's values by key (files as given here: absolute paths)."""
        return asdict(self)


SCENARIO_KEYS = tuple(f.name for f in fields(Scenario))


@dataclass(frozen=True)
class Bounds:
    """Pass/fail thresholds, each the largest value a metric may take on the judged legs (the
    survey's lanes; else every leg between two waypoints). Defaults from the paper (state
    deviations within 10 % of the guidance references, docs/control.md §2) and issue 8 §6."""

    #: |height above terrain - its reference| / the reference
    height_fraction: float = 0.10
    #: |airspeed - the mission's DO_CHANGE_SPEED| / that speed
    airspeed_fraction: float = 0.10
    #: |course over ground - the leg's bearing|, degrees: 10 % of a half turn
    course_deg: float = 18.0
    #: |roll|, degrees, on a straight leg: 10 % of a quarter turn
    roll_deg: float = 9.0
    #: the cross-track error's RMS on each leg
    cross_track_rms_m: float = 5.0
    #: |throttle - its median on the legs (the trim there)|, as a fraction of full travel
    throttle_deviation: float = 0.20
    #: the fraction of each leg's length left unflown (not passed within 5 m, along it)
    lane_gap_fraction: float = 0.02
    #: the fraction of the planned photos not taken
    photos_missing_fraction: float = 0.0
    #: the touchdown's distance from the NAV_LAND point
    touchdown_m: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = _number(f.name, getattr(self, f.name))
            if value < 0:
                raise ScenarioValueError(f.name, f"must be >= 0, not {value:g}")
            object.__setattr__(self, f.name, value)


BOUND_KEYS = tuple(f.name for f in fields(Bounds))


@dataclass(frozen=True)
class RunSettings:
    """How each scenario is run ([campaign]); not part of a scenario's identity."""

    name: str = "campaign"
    deadline_s: float = 1800.0
    max_time_s: float = 3600.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioValueError("name", f"expected a name, got {self.name!r}")
        for key in ("deadline_s", "max_time_s"):
            value = _number(key, getattr(self, key))
            if value <= 0:
                raise ScenarioValueError(key, f"must be > 0, not {value:g}")
            object.__setattr__(self, key, value)


RUN_KEYS = tuple(f.name for f in fields(RunSettings))
TABLES = ("campaign", "fixed", "grid", "zip", "scenarios", "bounds")


@dataclass(frozen=True)
class CampaignSpec:
    """A loaded spec: its scenarios in order (grid product, then the listed ones)."""

    path: str
    run: RunSettings
    scenarios: tuple[Scenario, ...]
    bounds: Bounds = field(default_factory=Bounds)
    #: the scenario keys whose value is not the same in every scenario, in key order
    varying: tuple[str, ...] = ()


class _Source:
    """The spec's text, to find the line of a key that tomllib (which gives none) parsed."""

    _HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_\-\"' .]+?)\s*\]\]?\s*(#.*)?$")

    def __init__(self, path: str, text: str) -> None:
        self.path = path
        self.lines = text.splitlines()

    def line_of(self, table: str | None, key: str | None = None, index: int = 0) -> int | None:
        """The 1-based line of `key` in `table` (the `index`-th `[[table]]` for an array of
        tables; None: the top level), or of the table's header when `key` is None."""
        current: str | None = None
        seen = -1
        key_re = (re.compile(rf"^\s*(?:{re.escape(key)}|\"{re.escape(key)}\"|"
                             rf"'{re.escape(key)}')\s*=") if key is not None else None)
        for number, line in enumerate(self.lines, start=1):
            header = self._HEADER.match(line)
            if header is not None:
                current = header[2].strip().strip("\"'")
                if current == table:
                    seen += 1
                    if key is None and seen == index:
                        return number
                continue
            if (key_re is not None and current == table and (seen == index or table is None)
                    and key_re.match(line)):
                return number
        return None

    def error(self, message: str, table: str | None = None, key: str | None = None,
              index: int = 0) -> SpecError:
        line = self.line_of(table, key, index) if (table or key) else None
        if line is None and table is not None and key is not None:
            line = self.line_of(table, None, index)
        return SpecError(self.path, line, message)


def _where(table: str, index: int | None = None) -> str:
    return f"[[{table}]] #{index + 1}" if index is not None else f"[{table}]"


def _check_keys(src: _Source, table: str, values: Mapping[str, Any], known: Sequence[str],
                index: int | None = None) -> None:
    for key in values:
        if key not in known:
            raise src.error(f"unknown key {key!r} in {_where(table, index)} (known: "
                            f"{', '.join(known)})", table, key, index or 0)


def _resolve_files(src: _Source, base: Path, table: str, values: dict[str, Any],
                   index: int | None = None) -> dict[str, Any]:
    """File and folder keys made absolute against the spec's folder; a missing one is an
    error here."""
    out = dict(values)
    for key in PATH_KEYS:
        if key not in out:
            continue
        options = out[key] if table in ("grid", "zip") else [out[key]]
        if not isinstance(options, list):
            continue  # reported as "expected a list" later
        resolved = []
        for value in options:
            if not isinstance(value, str) or not value:
                raise src.error(f"{_where(table, index)} {key}: expected a file name, got "
                                f"{value!r}", table, key, index or 0)
            if key == "terrain" and value == BUILTIN_TERRAIN:
                resolved.append(value)
                continue
            path = (base / value).resolve()
            folder = key in DIR_KEYS
            if not (path.is_dir() if folder else path.is_file()):
                raise src.error(f"{_where(table, index)} {key}: no such "
                                f"{'folder' if folder else 'file'} {value!r} (looked for "
                                f"{path})", table, key, index or 0)
            resolved.append(os.fspath(path))
        out[key] = resolved if table in ("grid", "zip") else resolved[0]
    return out


def _lists(src: _Source, table: str, values: Mapping[str, Any]) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for key, value in values.items():
        if not isinstance(value, list) or not value:
            raise src.error(f"[{table}] {key}: expected a non-empty list of values, got "
                            f"{value!r}", table, key)
        for a, b in itertools.combinations(range(len(value)), 2):
            if value[a] == value[b] and type(value[a]) is type(value[b]):
                raise src.error(f"[{table}] {key}: {value[a]!r} is listed twice", table, key)
        out[key] = value
    return out


def _table(src: _Source, data: Mapping[str, Any], name: str) -> dict[str, Any]:
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise src.error(f"{name!r} must be a table ([{name}])", None, name)
    return dict(value)


def _build(src: _Source, cls: type[Any], values: Mapping[str, Any], table: str,
           index: int | None = None, lines_from: Mapping[str, tuple[str, int]] | None = None
           ) -> Any:
    """`cls(**values)`, its ScenarioValueError turned into a SpecError at the key's line
    (`lines_from` says which table each key came from)."""
    try:
        return cls(**values)
    except ScenarioValueError as exc:
        where_table, where_index = (lines_from or {}).get(exc.key, (table, index or 0))
        raise src.error(f"{exc.key}: {exc.message}", where_table, exc.key,
                        where_index) from None
    except TypeError as exc:  # a required key missing
        missing = [f.name for f in fields(cls) if f.name not in values
                   and f.default is MISSING and f.default_factory is MISSING]
        text = (f"missing {', '.join(repr(m) for m in missing)}" if missing else str(exc))
        raise src.error(f"{_where(table, index)}: {text} (give it in [fixed] or per "
                        "scenario)", table, None, index or 0) from None


def load_spec(path: str | os.PathLike[str]) -> CampaignSpec:
    """Read and validate a campaign spec; `SpecError` (path:line: what) for the first
    problem. File keys are resolved against the spec's folder and must exist."""
    name = os.fspath(path)
    try:
        raw = Path(name).read_bytes()
    except OSError as exc:
        raise SpecError(name, None, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError as exc:
        raise SpecError(name, None, f"not UTF-8 text ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        match = re.search(r"\(at (?:line (\d+), column \d+|end of document)\)$", message)
        line = (int(match[1]) if match[1] else max(1, len(text.splitlines()))) if match \
            else None
        what = message[:match.start()].strip() if match else message
        raise SpecError(name, line, f"not valid TOML: {what}") from None
    src = _Source(name, text)
    base = Path(name).resolve().parent
    for key, value in data.items():
        if key not in TABLES:
            kind = "table" if isinstance(value, dict | list) else "key"
            line = src.line_of(key) if kind == "table" else src.line_of(None, key)
            raise SpecError(name, line, f"unknown {kind} {key!r} (known tables: "
                            f"{', '.join('[' + t + ']' for t in TABLES)})")

    campaign = _table(src, data, "campaign")
    _check_keys(src, "campaign", campaign, RUN_KEYS)
    run = _build(src, RunSettings, campaign, "campaign")
    bounds_values = _table(src, data, "bounds")
    _check_keys(src, "bounds", bounds_values, BOUND_KEYS)
    bounds = _build(src, Bounds, bounds_values, "bounds")

    fixed = _table(src, data, "fixed")
    grid = _table(src, data, "grid")
    zipped = _table(src, data, "zip")
    for table, values in (("fixed", fixed), ("grid", grid), ("zip", zipped)):
        _check_keys(src, table, values, SCENARIO_KEYS)
    for key, value in fixed.items():
        if isinstance(value, list):
            raise src.error(f"[fixed] {key}: one value, not a list (lists go in [grid])",
                            "fixed", key)
    for table, other in (("grid", fixed), ("zip", fixed), ("zip", grid)):
        values = grid if table == "grid" else zipped
        for key in values:
            if key in other:
                first = "fixed" if other is fixed else "grid"
                raise src.error(f"{key!r} is in both [{first}] and [{table}]: give it in one",
                                table, key)
    fixed = _resolve_files(src, base, "fixed", fixed)
    grid = _lists(src, "grid", _resolve_files(src, base, "grid", grid))
    zipped = _lists(src, "zip", _resolve_files(src, base, "zip", zipped))
    lengths = {len(v) for v in zipped.values()}
    if len(lengths) > 1:
        sizes = ", ".join(f"{k} {len(v)}" for k, v in zipped.items())
        raise src.error(f"[zip]: every list must have one length ({sizes})", "zip")

    listed = data.get("scenarios", [])
    if not isinstance(listed, list) or not all(isinstance(s, dict) for s in listed):
        raise src.error("'scenarios' must be an array of tables ([[scenarios]])", None,
                        "scenarios")

    origin: dict[str, tuple[str, int]] = {k: ("fixed", 0) for k in fixed}
    origin.update({k: ("grid", 0) for k in grid})
    origin.update({k: ("zip", 0) for k in zipped})
    scenarios: list[Scenario] = []
    where: list[str] = []
    if grid or zipped or not listed:
        zip_rows = ([dict(zip(zipped, row, strict=True)) for row in zip(*zipped.values(),
                                                                         strict=True)]
                    if zipped else [{}])
        for combo in itertools.product(*grid.values()):
            for zip_row in zip_rows:
                values = {**fixed, **dict(zip(grid, combo, strict=True)), **zip_row}
                scenarios.append(_build(src, Scenario, values, "fixed", None, origin))
                where.append("the grid")
    for index, entry in enumerate(listed):
        _check_keys(src, "scenarios", entry, SCENARIO_KEYS, index)
        for key, value in entry.items():
            if isinstance(value, list):
                raise src.error(f"[[scenarios]] #{index + 1} {key}: one value, not a list",
                                "scenarios", key, index)
        entry = _resolve_files(src, base, "scenarios", entry, index)
        values = {**fixed, **entry}
        entry_origin = {**origin, **{k: ("scenarios", index) for k in entry}}
        scenarios.append(_build(src, Scenario, values, "scenarios", index, entry_origin))
        where.append(f"[[scenarios]] #{index + 1}")

    seen: dict[Scenario, int] = {}
    first_listed = len(scenarios) - len(listed)
    for i, scenario in enumerate(scenarios):
        if scenario in seen:
            j = seen[scenario]
            line = (src.line_of("scenarios", None, i - first_listed) if i >= first_listed
                    else src.line_of("grid") or src.line_of("zip"))
            raise SpecError(name, line, f"scenario {i + 1} ({where[i]}) is scenario {j + 1} "
                            f"({where[j]}) again")
        seen[scenario] = i
    varying = tuple(k for k in SCENARIO_KEYS
                    if len({getattr(s, k) for s in scenarios}) > 1)
    return CampaignSpec(name, run, tuple(scenarios), bounds, varying)


def file_digest(path: str) -> str:
    """sha256 of a file's bytes, hex; of a folder, of its files' relative paths and bytes (in
    sorted order, hidden files and folders left out)."""
    digest = hashlib.sha256()
    if os.path.isdir(path):
        root = Path(path)
        for item in sorted(root.rglob("*")):
            rel = item.relative_to(root)
            if item.is_file() and not any(part.startswith(".") for part in rel.parts):
                digest.update(f"{rel.as_posix()}\0{file_digest(os.fspath(item))}\0".encode())
        return digest.hexdigest()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def scenario_key(scenario: Scenario, digests: Mapping[str, str] | None = None) -> str:
    """A stable identity of the scenario's inputs (16 hex digits of a sha256): the same on
    every machine and run, whatever folder the spec or its files are in. Files count by their
    contents (`digests` caches them by path); RESULT_FORMAT is part of it."""
    cache = digests if digests is not None else {}
    values: dict[str, Any] = scenario.inputs()
    for key in PATH_KEYS:
        value = values[key]
        if value is None or value == BUILTIN_TERRAIN:
            continue
        digest = cache.get(value)
        if digest is None:
            digest = file_digest(value)
            if isinstance(cache, dict):
                cache[value] = digest
        values[key] = {"sha256": digest}
    canonical = json.dumps({"format": RESULT_FORMAT, **values}, sort_keys=True,
                           separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def label(scenario: Scenario, keys: Sequence[str]) -> str:
    """A short text of the scenario by the given keys (e.g. the varying ones)."""
    parts = []
    for key in keys:
        value = getattr(scenario, key)
        if key in PATH_KEYS and isinstance(value, str) and value != BUILTIN_TERRAIN:
            value = os.path.basename(value)
        parts.append(f"{key}={value:g}" if isinstance(value, float) else f"{key}={value}")
    return " ".join(parts)


def iter_keys(scenarios: Sequence[Scenario]) -> Iterator[tuple[str, Scenario]]:
    """(key, scenario) for each, with one file-digest cache."""
    digests: dict[str, str] = {}
    for scenario in scenarios:
        yield scenario_key(scenario, digests), scenario


__all__ = ["BOUND_KEYS", "DIR_KEYS", "FILE_KEYS", "PATH_KEYS", "RESULT_FORMAT", "SCENARIO_KEYS",
           "Bounds", "CampaignSpec", "RunSettings", "Scenario", "file_digest", "iter_keys", "label",
           "load_spec", "scenario_key"]
