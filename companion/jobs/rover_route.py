"""A planned route as the rover's job reads it: a `companion plan` folder's route.json (schema
``companion.planning.route/1``, `companion.planning.outputs`), or a route planned in the job.

What the job uses of it: the reference columns (t_s; x_m, y_m in the map's CRS; theta_rad,
counter-clockwise from the CRS's x = east axis; speed_m_s, negative in reverse; curvature_1_m;
sideslip_rad) and the segments (lanes, headland turns, transits: their kind, lane and the
inclusive sample range i0..i1; consecutive segments share their end sample). Everything is
checked when read: a bad file is a `RouteFileError` naming the file and the field (or the
sample), never a traceback.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import CRS

from companion.errors import CompanionError
from companion.mapping.geo import parse_crs

FloatArray = NDArray[np.float64]
SCHEMA = "companion.planning.route/1"
_COLUMNS = ("t_s", "x_m", "y_m", "theta_rad", "speed_m_s", "curvature_1_m", "sideslip_rad")
KINDS = ("lane", "turn", "transit")


class RouteFileError(CompanionError, ValueError):
    """A route folder or route.json that cannot be driven: `path: what`."""

    def __init__(self, source: str, message: str) -> None:
        self.source = source
        self.message = message
        super().__init__(f"{source}: {message}")


@dataclass(frozen=True, slots=True)
class RouteSegment:
    """One piece of the route: a lane (`lane`, `parcel` set), a headland turn or a transit;
    reference samples i0..i1 (inclusive)."""

    index: int
    kind: str
    i0: int
    i1: int
    parcel: int | None = None
    lane: int | None = None
    from_lane: int | None = None
    to_lane: int | None = None
    side: str | None = None

    @property
    def label(self) -> str:
        if self.kind == "lane":
            return f"lane {self.lane}"
        if self.kind == "turn":
            return f"turn {self.from_lane}->{self.to_lane} ({self.side})"
        where = f" to lane {self.to_lane}" if self.to_lane is not None else ""
        return f"transit{where}"


@dataclass(frozen=True, eq=False)
class RoverRoute:
    """The reference (map CRS) and its segments (module docstring)."""

    source: str
    crs: CRS
    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    theta_rad: FloatArray
    speed_m_s: FloatArray
    curvature_1_m: FloatArray
    sideslip_rad: FloatArray
    segments: tuple[RouteSegment, ...]
    #: route.json without its reference and segments (length, planning time, order, ...)
    summary: dict[str, Any]

    @property
    def size(self) -> int:
        return int(self.t_s.size)

    @property
    def lanes(self) -> tuple[RouteSegment, ...]:
        return tuple(s for s in self.segments if s.kind == "lane")

    @property
    def length_m(self) -> float:
        return float(np.hypot(np.diff(self.x_m), np.diff(self.y_m)).sum())

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def arc_length_m(self) -> FloatArray:
        """Arc length at every sample, from the start."""
        return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(self.x_m),
                                                         np.diff(self.y_m)))])

    @classmethod
    def from_json(cls, data: Any, source: str) -> RoverRoute:
        """From route.json's content; `RouteFileError` naming `source` and the field."""
        if not isinstance(data, dict):
            raise RouteFileError(source, "not a JSON object")
        if data.get("schema") != SCHEMA:
            raise RouteFileError(source, f"schema {data.get('schema')!r}, not {SCHEMA!r} "
                                 "(write it with `companion plan`)")
        if data.get("vehicle") != "rover4ws":
            raise RouteFileError(source, f"a route for {data.get('vehicle')!r}, not rover4ws")
        try:
            crs = parse_crs(str(data.get("crs")))
        except ValueError as exc:
            raise RouteFileError(source, f"crs: {exc}") from None
        ref = data.get("reference")
        if not isinstance(ref, dict):
            raise RouteFileError(source, "no reference")
        cols: dict[str, FloatArray] = {}
        for name in _COLUMNS:
            values = ref.get(name)
            if not isinstance(values, list):
                raise RouteFileError(source, f"reference.{name}: missing or not a list")
            try:
                arr = np.asarray(values, float)
            except (TypeError, ValueError):
                raise RouteFileError(source, f"reference.{name}: not a list of numbers") from None
            if arr.ndim != 1:
                raise RouteFileError(source, f"reference.{name}: not a list of numbers")
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise RouteFileError(source, f"reference.{name}[{bad[0]}] is not finite")
            cols[name] = arr
        n = cols["t_s"].size
        if n < 2:
            raise RouteFileError(source, f"reference: {n} sample(s), needs 2 or more")
        for name, arr in cols.items():
            if arr.size != n:
                raise RouteFileError(source, f"reference.{name} has {arr.size} samples, "
                                     f"t_s has {n}")
        back = np.flatnonzero(np.diff(cols["t_s"]) < 0.0)
        if back.size:
            raise RouteFileError(source, f"reference.t_s[{back[0] + 1}] goes back in time")
        segments = _segments(data.get("segments"), n, source)
        summary = {k: v for k, v in data.items() if k not in ("reference", "segments")}
        return cls(source, crs, cols["t_s"], cols["x_m"], cols["y_m"], cols["theta_rad"],
                   cols["speed_m_s"], cols["curvature_1_m"], cols["sideslip_rad"], segments,
                   summary)

    @classmethod
    def load(cls, folder: str | Path) -> RoverRoute:
        """route.json of a `companion plan` output folder (or the file itself)."""
        path = Path(folder)
        if path.is_dir():
            path = path / "route.json"
        try:
            text = path.read_text()
        except OSError as exc:
            raise RouteFileError(str(path), f"cannot read: {exc.strerror or exc}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise RouteFileError(str(path), f"line {exc.lineno}: not JSON: {exc.msg}") from None
        return cls.from_json(data, str(path))

    def first_lanes(self, count: int, accel_m_s2: float = 0.5) -> RoverRoute:
        """The route up to the end of its `count`-th lane (what comes before it and the turns
        between), the speed ramped down to rest at that lane's end at `accel_m_s2`."""
        lanes = self.lanes
        if not 1 <= count <= len(lanes):
            raise RouteFileError(self.source, f"asked for the first {count} lane(s) of a route "
                                 f"with {len(lanes)}")
        if count == len(lanes):
            return self
        return self.cut(lanes[count - 1].i1, accel_m_s2, truncated_to_lanes=count)

    def cut(self, last: int, accel_m_s2: float = 0.5, **note: Any) -> RoverRoute:
        """The route up to sample `last` (inclusive; the segment it falls in ends there), the
        speed ramped down to rest there at `accel_m_s2`; `note` goes into the summary."""
        if not 1 <= last < self.size:
            raise RouteFileError(self.source, f"cannot cut a route of {self.size} samples at "
                                 f"sample {last}")
        end = last + 1
        s = self.arc_length_m()[:end]
        speed = self.speed_m_s[:end].copy()
        brake = np.sqrt(2.0 * accel_m_s2 * np.maximum(s[-1] - s, 0.0))
        speed = np.sign(speed) * np.minimum(np.abs(speed), brake)
        segments = tuple(seg if seg.i1 <= last else replace(seg, i1=last)
                         for seg in self.segments if seg.i0 < last or seg.i1 <= last)
        summary = dict(self.summary, **note)
        return replace(self, t_s=self.t_s[:end], x_m=self.x_m[:end], y_m=self.y_m[:end],
                       theta_rad=self.theta_rad[:end], speed_m_s=speed,
                       curvature_1_m=self.curvature_1_m[:end],
                       sideslip_rad=self.sideslip_rad[:end], segments=segments,
                       summary=summary)


def _int(value: Any, what: str, source: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
            value) or int(value) != value:
        raise RouteFileError(source, f"{what}: not an integer ({value!r})")
    return int(value)


def _segments(raw: Any, n: int, source: str) -> tuple[RouteSegment, ...]:
    if not isinstance(raw, list) or not raw:
        raise RouteFileError(source, "segments: missing or empty")
    out: list[RouteSegment] = []
    for k, seg in enumerate(raw):
        where = f"segments[{k}]"
        if not isinstance(seg, dict):
            raise RouteFileError(source, f"{where}: not an object")
        kind = seg.get("kind")
        if kind not in KINDS:
            raise RouteFileError(source, f"{where}.kind: {kind!r}, not one of {KINDS}")
        i0, i1 = _int(seg.get("i0"), f"{where}.i0", source), _int(seg.get("i1"),
                                                                   f"{where}.i1", source)
        if not 0 <= i0 <= i1 < n:
            raise RouteFileError(source, f"{where}: samples {i0}..{i1} outside 0..{n - 1}")
        if out and i0 != out[-1].i1:
            raise RouteFileError(source, f"{where}: starts at sample {i0}, the segment before "
                                 f"ends at {out[-1].i1}")
        ids = {name: None if seg.get(name) is None else
               _int(seg.get(name), f"{where}.{name}", source)
               for name in ("parcel", "lane", "from_lane", "to_lane")}
        if kind == "lane" and ids["lane"] is None:
            raise RouteFileError(source, f"{where}: a lane without its lane number")
        side = seg.get("side")
        out.append(RouteSegment(k, str(kind), i0, i1, ids["parcel"], ids["lane"],
                                ids["from_lane"], ids["to_lane"],
                                None if side is None else str(side)))
    if out[0].i0 != 0 or out[-1].i1 != n - 1:
        raise RouteFileError(source, f"segments cover samples {out[0].i0}..{out[-1].i1}, "
                             f"the reference 0..{n - 1}")
    if not any(s.kind == "lane" for s in out):
        raise RouteFileError(source, "segments: no lane to drive")
    return tuple(out)


__all__ = ["SCHEMA", "RouteFileError", "RouteSegment", "RoverRoute"]
