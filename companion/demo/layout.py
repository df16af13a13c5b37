"""Where everything goes in the demo's one output folder (`--out`, default demo-out/)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class OutLayout:
    root: Path

    @property
    def mission(self) -> Path:
        """The survey mission (mission_io.survey), uploaded by the plane's job."""
        return self.root / "survey.waypoints"

    @property
    def mission_png(self) -> Path:
        return self.root / "survey.png"

    def tlog(self, vehicle: str) -> Path:
        """A SITL's own recording (`sitl --record`), stamped with the group's time."""
        return self.root / "tlogs" / f"{vehicle}.tlog"

    @property
    def survey(self) -> Path:
        """The plane companion's --out: run.tlog, telemetry.csv, metrics.json, pictures."""
        return self.root / "survey"

    @property
    def cloud(self) -> Path:
        """The synthetic Parcel F cloud (`companion map synth`)."""
        return self.root / "map" / "parcel_f.laz"

    @property
    def seen(self) -> Path:
        """`companion map from-survey --build`'s folder: cloud, coverage, map/."""
        return self.root / "map" / "seen"

    @property
    def map(self) -> Path:
        """The map the field phase works in (`companion map build` of what was seen)."""
        return self.seen / "map"

    @property
    def field(self) -> Path:
        """`companion field --out`: work orders, the companions' outputs, field.json."""
        return self.root / "field"

    @property
    def logs(self) -> Path:
        return self.root / "logs"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.json"

    @property
    def report(self) -> Path:
        return self.root / "report.html"

    @property
    def record(self) -> Path:
        """demo.json: the run's own record (processes, exit statuses, CPU, phase times)."""
        return self.root / "demo.json"


__all__ = ["OutLayout"]
