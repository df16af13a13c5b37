"""`metrics.json`: a run's phases, each with its measured metrics, the bound each is judged
against (pass/fail), and the pictures that show it.

The shape (schema ``companion.metrics/1``)::

    {"schema": "companion.metrics/1",
     "title": "Cooperative vineyard mission",
     "phases": [
       {"name": "survey", "title": "Terrain-following survey",
        "summary": "free text, optional",
        "metrics": [
          {"name": "cross_track_rms_m", "label": "cross-track error, RMS",
           "value": 0.8, "unit": "m",
           "bound": {"op": "<=", "limit": 2.0, "source": "paper, Table 3"},
           "pass": true},
          {"name": "solve_time_p99_ms", "value": 4.1, "unit": "ms"}     # no bound: information
        ],
        "images": [{"file": "survey/track.png", "caption": "the track over the DEM"}]}
     ],
     "pass": true}

``pass`` of a metric is ``value op limit`` (ops ``<=``, ``<``, ``>=``, ``>``, ``==``), null
without a bound; a phase passes when none of its metrics fails; the run when every phase
passes. Files are read back with the pass flags recomputed: a file whose stated flag disagrees
with its value and bound is refused (it was edited by hand, or written by a buggy writer).
Image paths are relative to the metrics file's folder. Unknown keys are errors.
"""

from __future__ import annotations

import json
import math
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.report.errors import MetricsError
from mission_io.atomic import write_text_atomic

__all__ = ["SCHEMA", "Bound", "Image", "Metric", "Metrics", "Phase", "load_metrics",
           "metrics_from_json", "write_metrics"]

SCHEMA = "companion.metrics/1"
_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le, "<": operator.lt, ">=": operator.ge, ">": operator.gt,
    "==": operator.eq,
}


@dataclass(frozen=True, slots=True)
class Bound:
    """`value op limit` must hold; `source` says where the limit comes from."""

    op: str
    limit: float
    source: str = ""

    def __post_init__(self) -> None:
        if self.op not in _OPS:
            raise MetricsError(None, f"bound op {self.op!r}: expected one of "
                                     f"{', '.join(_OPS)}")
        if not math.isfinite(self.limit):
            raise MetricsError(None, f"bound limit must be finite, got {self.limit!r}")

    def holds(self, value: float) -> bool:
        return math.isfinite(value) and _OPS[self.op](value, self.limit)


@dataclass(frozen=True, slots=True)
class Metric:
    """One measured number of a phase (NaN allowed: not measured, which fails a bound)."""

    name: str
    value: float
    unit: str = ""
    label: str = ""
    bound: Bound | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise MetricsError(None, "a metric needs a name")

    @property
    def passed(self) -> bool | None:
        return None if self.bound is None else self.bound.holds(self.value)


@dataclass(frozen=True, slots=True)
class Image:
    """A PNG picture of a phase, relative to the metrics file's folder."""

    file: str
    caption: str = ""


@dataclass(frozen=True)
class Phase:
    name: str
    title: str = ""
    summary: str = ""
    metrics: tuple[Metric, ...] = ()
    images: tuple[Image, ...] = ()

    def __post_init__(self) -> None:
        if not self.name:
            raise MetricsError(None, "a phase needs a name")
        names = [m.name for m in self.metrics]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise MetricsError(None, f"phase {self.name}: metric {sorted(dup)[0]!r} twice")

    @property
    def passed(self) -> bool:
        return all(m.passed is not False for m in self.metrics)


@dataclass(frozen=True)
class Metrics:
    title: str
    phases: tuple[Phase, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        names = [p.name for p in self.phases]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise MetricsError(None, f"phase {sorted(dup)[0]!r} twice")

    @property
    def passed(self) -> bool:
        return all(p.passed for p in self.phases)

    def to_json(self) -> dict[str, Any]:
        def metric(m: Metric) -> dict[str, Any]:
            out: dict[str, Any] = {"name": m.name, "label": m.label,
                                   "value": m.value if math.isfinite(m.value) else None,
                                   "unit": m.unit}
            if m.bound is not None:
                out["bound"] = {"op": m.bound.op, "limit": m.bound.limit,
                                "source": m.bound.source}
            out["pass"] = m.passed
            return out

        return {
            "schema": SCHEMA, "title": self.title,
            "phases": [{"name": p.name, "title": p.title, "summary": p.summary,
                        "metrics": [metric(m) for m in p.metrics],
                        "images": [{"file": i.file, "caption": i.caption} for i in p.images],
                        "pass": p.passed} for p in self.phases],
            "pass": self.passed,
        }


def _keys(where: str, data: Any, required: set[str], optional: set[str]) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise MetricsError(None, f"{where}: expected an object, got {type(data).__name__}")
    unknown = set(data) - required - optional
    if unknown:
        raise MetricsError(None, f"{where}: unknown key {sorted(unknown)[0]!r}")
    missing = required - set(data)
    if missing:
        raise MetricsError(None, f"{where}: missing key {sorted(missing)[0]!r}")
    return data


def _text(where: str, value: Any) -> str:
    if not isinstance(value, str):
        raise MetricsError(None, f"{where}: expected text, got {value!r}")
    return value


def _number(where: str, value: Any, nullable: bool = False) -> float:
    if value is None and nullable:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MetricsError(None, f"{where}: expected a number, got {value!r}")
    return float(value)


def metrics_from_json(data: Any) -> Metrics:
    """Metrics from the parsed JSON (module docstring); MetricsError naming the first bad
    place (``phases[1].metrics[0].bound.op``)."""
    top = _keys("metrics", data, {"schema", "phases"}, {"title", "pass"})
    if top["schema"] != SCHEMA:
        raise MetricsError(None, f"schema {top['schema']!r}: expected {SCHEMA!r}")
    phases_data = top["phases"]
    if not isinstance(phases_data, list):
        raise MetricsError(None, "phases: expected a list")
    phases = []
    for i, pd in enumerate(phases_data):
        at = f"phases[{i}]"
        p = _keys(at, pd, {"name"}, {"title", "summary", "metrics", "images", "pass"})
        metrics = []
        for j, md in enumerate(p.get("metrics", [])):
            mat = f"{at}.metrics[{j}]"
            m = _keys(mat, md, {"name", "value"}, {"unit", "label", "bound", "pass"})
            bound = None
            if m.get("bound") is not None:
                b = _keys(f"{mat}.bound", m["bound"], {"op", "limit"}, {"source"})
                try:
                    bound = Bound(_text(f"{mat}.bound.op", b["op"]),
                                  _number(f"{mat}.bound.limit", b["limit"]),
                                  _text(f"{mat}.bound.source", b.get("source", "")))
                except MetricsError as exc:
                    raise MetricsError(None, f"{mat}.bound: {exc.message}") from None
            metric = Metric(_text(f"{mat}.name", m["name"]),
                            _number(f"{mat}.value", m["value"], nullable=True),
                            _text(f"{mat}.unit", m.get("unit", "")),
                            _text(f"{mat}.label", m.get("label", "")), bound)
            if "pass" in m and m["pass"] != metric.passed:
                raise MetricsError(None, f"{mat}: says pass={json.dumps(m['pass'])} but "
                                         f"value {m['value']} against the bound gives "
                                         f"{json.dumps(metric.passed)}")
            metrics.append(metric)
        images = []
        for j, idata in enumerate(p.get("images", [])):
            iat = f"{at}.images[{j}]"
            im = _keys(iat, idata, {"file"}, {"caption"})
            images.append(Image(_text(f"{iat}.file", im["file"]),
                                _text(f"{iat}.caption", im.get("caption", ""))))
        phase = Phase(_text(f"{at}.name", p["name"]), _text(f"{at}.title", p.get("title", "")),
                      _text(f"{at}.summary", p.get("summary", "")), tuple(metrics),
                      tuple(images))
        if "pass" in p and p["pass"] != phase.passed:
            raise MetricsError(None, f"{at}: says pass={json.dumps(p['pass'])} but its metrics "
                                     f"give {json.dumps(phase.passed)}")
        phases.append(phase)
    result = Metrics(_text("title", top.get("title", "")), tuple(phases))
    if "pass" in top and top["pass"] != result.passed:
        raise MetricsError(None, f"says pass={json.dumps(top['pass'])} but its phases give "
                                 f"{json.dumps(result.passed)}")
    return result


def load_metrics(path: str | Path) -> Metrics:
    """Read and validate a metrics.json; MetricsError ``path: where: what``."""
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise MetricsError(name, f"cannot read: {exc.strerror or exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MetricsError(f"{name}:{exc.lineno}", f"not JSON: {exc.msg}") from None
    try:
        return metrics_from_json(data)
    except MetricsError as exc:
        raise MetricsError(name, exc.message) from None


def write_metrics(path: str | Path, metrics: Metrics) -> Path:
    """Write `metrics` as JSON (atomically); NaN values are written as null."""
    write_text_atomic(path, json.dumps(metrics.to_json(), indent=2, allow_nan=False) + "\n")
    return Path(path)
