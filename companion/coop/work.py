"""A vehicle's work order: its lanes of the cooperative split, in working order, each with the
side it is entered from (`companion run ... --work FILE`). JSON, schema `companion.work/1`:

    {"schema": "companion.work/1", "vehicle": "rover" | "copter",
     "lanes": [{"parcel": 0, "lane": 3, "entry": "start"}, ...]}

Parcels and lanes are numbered as in the map folder's corridors.geojson; sides as in its
rows.geojson headlands ("start", "end").
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.errors import CompanionError
from companion.planning.cooperative import SIDES, VEHICLES, CooperativePlan, LaneKey

SCHEMA = "companion.work/1"


class WorkOrderError(CompanionError, ValueError):
    """A work order file that cannot be read (one line: the file and what is wrong)."""


@dataclass(frozen=True)
class WorkOrder:
    vehicle: str
    lanes: tuple[LaneKey, ...]
    entry_sides: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.vehicle not in VEHICLES:
            raise WorkOrderError(f"work order: vehicle must be one of {VEHICLES}, "
                                 f"not {self.vehicle!r}")
        if not self.lanes or len(self.lanes) != len(self.entry_sides):
            raise WorkOrderError("work order: needs one or more lanes, each with an entry side")
        if len(set(self.lanes)) != len(self.lanes):
            raise WorkOrderError("work order: a lane is listed twice")
        bad = [s for s in self.entry_sides if s not in SIDES]
        if bad:
            raise WorkOrderError(f"work order: entry side must be one of {SIDES}, not {bad[0]!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"schema": SCHEMA, "vehicle": self.vehicle,
                "lanes": [{"parcel": p, "lane": n, "entry": s}
                          for (p, n), s in zip(self.lanes, self.entry_sides, strict=True)]}


def work_orders(plan: CooperativePlan) -> dict[str, WorkOrder]:
    """Each vehicle's order of a cooperative plan (a vehicle given no lanes has none)."""
    return {v: WorkOrder(v, w.lanes, w.entry_sides) for v, w in plan.work.items() if w.lanes}


def write_work_order(order: WorkOrder, path: Path) -> None:
    """Written whole or not at all (a temporary file renamed over `path`)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(order.to_dict(), f, indent=1)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def read_work_order(path: Path) -> WorkOrder:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise WorkOrderError(f"{path}: cannot read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise WorkOrderError(f"{path}:{exc.lineno}: not JSON: {exc.msg}") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise WorkOrderError(f"{path}: not a work order (schema must be {SCHEMA!r})")
    lanes = data.get("lanes")
    if not isinstance(lanes, list):
        raise WorkOrderError(f"{path}: 'lanes' must be a list")
    keys: list[LaneKey] = []
    sides: list[str] = []
    for i, item in enumerate(lanes):
        if (not isinstance(item, dict) or set(item) != {"parcel", "lane", "entry"}
                or not all(isinstance(item[k], int) and not isinstance(item[k], bool)
                           for k in ("parcel", "lane"))):
            raise WorkOrderError(f"{path}: lanes[{i}] must be {{parcel: int, lane: int, "
                                 f"entry: side}}")
        keys.append((item["parcel"], item["lane"]))
        sides.append(item["entry"])
    try:
        return WorkOrder(str(data.get("vehicle")), tuple(keys), tuple(sides))
    except WorkOrderError as exc:
        raise WorkOrderError(f"{path}: {exc}") from None
