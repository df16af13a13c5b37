"""What `companion demo` runs: its options, the three vehicles and the survey's settings.

The survey is the paper's (Mammarella et al. 2022, §2-3, docs/paper.md): the MH900 with its
MicaSense RedEdge at 150 m above the Parcel F hillside, 12 m/s, 85 % front and 70 % side
overlap, one photo a second at most; `mission_io.survey` makes it 2 lanes, ~3 km and about
5 minutes of flight (docs/demo.md says why these settings keep the demo under 10 minutes).
The map is built from the synthetic cloud at the paper's ~1500 points/m² (`--cloud-density`
lowers it for quick runs: a lower density builds the same rows with coarser meshes, which
fails the paper's mesh-reduction bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from companion.demo.errors import DemoInputError
from mission_io.parcel import Parcel
from mission_io.terrain import PARCEL_F_LAT_DEG, PARCEL_F_LON_DEG

PHASES = ("survey", "map", "field")
#: what each phase needs from the ones before it (in this run or an earlier one in --out)
NEEDS = {"survey": (), "map": ("survey",), "field": ("map",)}


@dataclass(frozen=True)
class VehicleSpec:
    """One simulated vehicle: its `sitl` options and where it stands.

    Homes: the rover at the mouth of the first lane's far end (lane 0, "end" side, facing into
    it) and the quadrotor 3 m out of the last lane's near mouth (lane 14, "start" side): one at
    each edge of the parcel, as the cooperative split gives each vehicle one edge's lanes
    (`companion.planning.cooperative`). Measured once on the map `companion map build` makes
    of the synthetic Parcel F cloud (its rows are the ground truth's, so every density and seed
    gives these lanes); tests/test_demo.py checks them against the demo's own map.
    """

    name: str  # plane, rover, copter: file and process names
    vehicle: str  # sitl --vehicle
    autopilot: str
    sysid: int
    home: str | None  # sitl --home (None: the SITL's own default, the survey's home)

    def lat_lon(self) -> str:
        """LAT,LON of its home (`companion field --rover-start`, `--copter-start`)."""
        assert self.home is not None, f"the {self.name} has no fixed home"
        return ",".join(self.home.split(",")[:2])

    def sitl_args(self) -> list[str]:
        args = ["--vehicle", self.vehicle, "--autopilot", self.autopilot,
                "--sysid", str(self.sysid), "--terrain", "parcel-f"]
        if self.home is not None:
            args += ["--home", self.home]
        return args


PLANE = VehicleSpec("plane", "plane", "ardupilot", 1, None)
COPTER = VehicleSpec("copter", "copter", "px4", 2, "44.6150619,7.9260064,,284")
ROVER = VehicleSpec("rover", "rover4ws", "ardupilot", 3, "44.6156408,7.9245810,,104")
VEHICLES = (PLANE, ROVER, COPTER)


def parcel_f() -> Parcel:
    """The built-in vineyard's parcel: Parcel F's lat/lon box (docs/paper.md)."""
    (lat0, lat1), (lon0, lon1) = PARCEL_F_LAT_DEG, PARCEL_F_LON_DEG
    return Parcel("built-in Parcel F (Mammarella et al. 2022, §3)",
                  ((lat0, lon0), (lat0, lon1), (lat1, lon1), (lat1, lon0)))


@dataclass(frozen=True)
class SurveySpec:
    """The plane's survey (module docstring)."""

    camera: str = "rededge"
    height_m: float = 150.0
    speed_m_s: float = 12.0
    front_overlap: float = 0.85
    side_overlap: float = 0.7
    trigger_hz: float = 1.0
    controller: str = "trmpc"


@dataclass(frozen=True)
class Deadlines:
    """Wall-clock limits on every wait (seconds)."""

    start_s: float = 120.0  # a process's `listening on` line
    survey_s: float = 2400.0
    map_s: float = 1200.0
    field_s: float = 2400.0
    stop_s: float = 10.0  # SIGTERM to exit, before SIGKILL


@dataclass(frozen=True)
class DemoSettings:
    out: Path
    seed: int = 1
    realtime: bool = False
    phases: tuple[str, ...] = PHASES
    survey: SurveySpec = field(default_factory=SurveySpec)
    cloud_density: float = 1500.0
    min_views: int = 3
    deadlines: Deadlines = field(default_factory=Deadlines)

    def __post_init__(self) -> None:
        if not self.phases:
            raise DemoInputError("--phases: name at least one of " + ",".join(PHASES))
        for name in self.phases:
            if name not in PHASES:
                raise DemoInputError(f"--phases: unknown phase {name!r} (the phases are "
                                     f"{','.join(PHASES)})")
        if len(set(self.phases)) != len(self.phases):
            raise DemoInputError(f"--phases: {','.join(self.phases)} names a phase twice")
        if list(self.phases) != sorted(self.phases, key=PHASES.index):
            raise DemoInputError(f"--phases: {','.join(self.phases)}: the phases run in the "
                                 f"order {','.join(PHASES)}")
        if not (math.isfinite(self.cloud_density) and self.cloud_density > 0):
            raise DemoInputError(f"--cloud-density must be > 0, not {self.cloud_density!r}")
        if self.min_views < 1:
            raise DemoInputError(f"--min-views must be >= 1, not {self.min_views}")

    def runs(self, phase: str) -> bool:
        return phase in self.phases


def parse_phases(text: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in text.split(",") if p.strip())


__all__ = ["COPTER", "NEEDS", "PHASES", "PLANE", "ROVER", "VEHICLES", "Deadlines",
           "DemoSettings", "SurveySpec", "VehicleSpec", "parcel_f", "parse_phases"]
