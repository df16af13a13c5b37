"""`companion demo --phases survey,map` end to end, as a user runs it (one subprocess, which
starts the clock group, the plane's SITL and its companion, then the map tools), judged on
what a user looks at: the SITL's own recording of the survey (tests/plane_support.py: every
lane flown within the paper's ±10 % of h, V, ψ, cross-track RMS < 5 m, the photos where
planned), metrics.json (its phases, bounds and pass flags, as `companion report` reads it),
report.html (there, and nothing in it from the network), the map folder (the 16 rows of
Parcel F), every vehicle's .tlog and the mission; no process left behind.

CI cost: the survey is the real one (the paper's 150 m, 2 lanes); the synthetic cloud is at
150 points/m² (`--cloud-density`) instead of the paper's 1500: the same 16 rows, coarser
meshes, so the map phase fails exactly one bound, the paper's mesh reduction (asserted, so
the test notices if that changes).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from browser_support import CHROMIUM, file_url, png_size_and_spread, visit
from plane_support import JobRun, judge_lanes, photos_off_lanes, read_recording
from pyproj import Transformer
from shapely.geometry import Point, shape

from companion.demo.settings import COPTER, ROVER
from companion.report.metrics import Metrics, load_metrics
from mission_io.waypoints import read_waypoints

ROOT = Path(__file__).resolve().parent.parent
HEIGHT_M = 150.0
TRIGGER_M = 15.0


@dataclass(frozen=True)
class DemoRun:
    status: int
    stdout: str
    stderr: str
    out: Path


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> DemoRun:
    out = tmp_path_factory.mktemp("demo") / "demo-out"
    done = subprocess.run([sys.executable, "-m", "companion", "demo", "--phases",
                           "survey,map", "--out", str(out), "--cloud-density", "150"],
                          cwd=ROOT, capture_output=True, text=True, timeout=3000, check=False)
    return DemoRun(done.returncode, done.stdout, done.stderr, out)


def _metrics(run: DemoRun) -> Metrics:
    return load_metrics(run.out / "metrics.json")  # validates: flags agree with the bounds


def _value(metrics: Metrics, phase: str, name: str) -> tuple[float, bool | None]:
    p = next(p for p in metrics.phases if p.name == phase)
    m = next(m for m in p.metrics if m.name == name)
    return m.value, m.passed


def test_the_run_ends_as_its_metrics_say(demo: DemoRun) -> None:
    assert "Traceback" not in demo.stderr
    # everything ran; only the low-density cloud's mesh reduction fails (module docstring)
    assert demo.status == 1, demo.stderr
    assert "companion demo: survey: PASS" in demo.stdout
    assert "companion demo: map: FAIL (reduction_percent)" in demo.stdout
    # a progress line per phase (stderr is no terminal here: plain lines)
    assert re.search(r"^survey +\[#+\] 100% wall .* sim .*done$", demo.stderr, re.M)
    assert re.search(r"^map +\[#+\] 100% wall .*done$", demo.stderr, re.M)


def test_the_survey_held_its_bounds_on_the_sitls_own_recording(demo: DemoRun) -> None:
    run = JobRun(0, "", "", demo.out / "survey", demo.out / "tlogs" / "plane.tlog",
                 read_waypoints(demo.out / "survey.waypoints"))
    rec = read_recording(run)
    assert not any(t.startswith("CRASH") for t in rec.texts), rec.texts
    lanes = judge_lanes(run, rec, HEIGHT_M)
    assert len(lanes) == 2
    for lane in lanes:
        print(lane.describe())
        assert lane.covered_m >= lane.length_m - 3.0
        assert lane.rms_cross_track_m < 5.0
        assert lane.height_ratio <= 0.1
        assert lane.airspeed_ratio <= 0.1
        assert lane.heading_ratio <= 0.1
    assert len(rec.photos) == sum(math.floor(lane.length_m / TRIGGER_M) + 1 for lane in lanes)
    assert photos_off_lanes(run, rec) == 0


def test_metrics_json_has_each_phase_judged(demo: DemoRun) -> None:
    metrics = _metrics(demo)
    assert [p.name for p in metrics.phases] == ["survey", "map"]
    survey, built = metrics.phases
    assert survey.passed and not built.passed and not metrics.passed
    for name in ("height_error_max_m", "airspeed_error_max_m_s", "heading_error_max_rad",
                 "cross_track_rms_m", "input_bound_steps", "job_done", "completed"):
        assert _value(metrics, "survey", name)[1] is True, name
    # the same numbers as the plane job's own metrics.json
    job = json.loads((demo.out / "survey" / "metrics.json").read_text())
    rms = job["survey"]["all_lanes"]["tracking"]["cross_track_m"]["rms"]
    assert _value(metrics, "survey", "cross_track_rms_m")[0] == pytest.approx(rms)
    # the group's simulated time against the wall, and the CPU of each process
    sim_s, _ = _value(metrics, "survey", "sim_s")
    assert 150.0 < sim_s < 600.0  # take-off, 2 lanes, landing
    assert _value(metrics, "survey", "sim_to_wall")[0] > 0.0
    for process in ("sitl-plane", "companion-plane", "clock-group"):
        assert _value(metrics, "survey", f"cpu_s.{process}")[0] > 0.0, process
    for process in ("map-synth", "map-from-survey"):
        assert _value(metrics, "map", f"cpu_s.{process}")[0] > 0.0, process
    assert _value(metrics, "map", "rows_detected") == (16.0, True)
    assert _value(metrics, "map", "photos_used")[0] >= 18
    reduction, passed = _value(metrics, "map", "reduction_percent")
    assert passed is False and 80.0 < reduction < 98.6
    for phase in metrics.phases:  # every picture named is there
        assert phase.images
        for image in phase.images:
            assert (demo.out / image.file).stat().st_size > 0, image.file


def test_report_html_opens_offline(demo: DemoRun) -> None:
    html = (demo.out / "report.html").read_text()
    assert "Phase 1: terrain-following survey" in html and "Phase 2: the map" in html
    assert not re.search(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/", html, re.I)
    for ref in re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)""", html, re.I):
        assert ref.startswith(("data:image/png;base64,", "#")), ref[:40]  # or in-page
    assert html.count("data:image/png;base64,") >= 7  # 4 survey + 3 map pictures


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install "
                    "chromium; .ci/run installs it where it can)")
def test_chromium_opens_the_report_offline(demo: DemoRun) -> None:
    page = visit(file_url(demo.out / "report.html"))
    assert page.loaded
    assert page.console_errors == []
    schemes = {url.split(":", 1)[0] for url in page.requests}
    assert page.requests and schemes <= {"file", "data"}, page.requests
    _, _, spread = png_size_and_spread(page.screenshot_png)
    assert spread > 0.05  # tables and pictures, not a blank page
    (demo.out / "report_screenshot.png").write_bytes(page.screenshot_png)


def test_one_folder_holds_the_mission_the_tlogs_and_the_map(demo: DemoRun) -> None:
    out = demo.out
    mission = read_waypoints(out / "survey.waypoints")
    assert any(item.command == 206 for item in mission.items)  # DO_SET_CAM_TRIGG_DIST
    assert (out / "survey.png").stat().st_size > 0
    assert (out / "tlogs" / "plane.tlog").stat().st_size > 100_000
    assert (out / "survey" / "run.tlog").stat().st_size > 100_000  # the companion's
    rows = json.loads((out / "map" / "seen" / "map" / "rows.geojson").read_text())
    kinds = [f["properties"].get("kind") for f in rows["features"]]
    assert kinds.count("row") == 16 and kinds.count("headland") == 2
    for name in ("dem.tif", "occupancy.png", "report.json", "corridors.geojson"):
        assert (out / "map" / "seen" / "map" / name).stat().st_size > 0, name
    # no process of the run is left
    record: dict[str, Any] = json.loads((out / "demo.json").read_text())
    for process in record["processes"]:
        assert process["status"] is not None, process["name"]
        assert not Path(f"/proc/{process['pid']}").exists() or \
            Path(f"/proc/{process['pid']}/cmdline").read_bytes().find(b"sitl") < 0


def test_the_field_vehicles_stand_in_their_headlands(demo: DemoRun) -> None:
    """The rover's and the quadrotor's homes (companion.demo.settings) on the demo's map:
    each in a headland, at opposite edges of the parcel, off the rows."""
    folder = demo.out / "map" / "seen" / "map"
    rows = json.loads((folder / "rows.geojson").read_text())
    crs = json.loads((folder / "report.json").read_text())["crs"]  # the GeoJSON is lon/lat
    to_map = Transformer.from_crs("EPSG:4326", crs, always_xy=True)

    def metres(feature: dict[str, Any]) -> Any:
        return shapely.transform(shape(feature["geometry"]),
                                 lambda xy: np.column_stack(to_map.transform(xy[:, 0],
                                                                             xy[:, 1])))

    headlands = [metres(f) for f in rows["features"]
                 if f["properties"].get("kind") == "headland"]
    vines = shapely.union_all([metres(f) for f in rows["features"]
                               if f["properties"].get("kind") == "row"])
    where = {}
    for spec in (ROVER, COPTER):
        assert spec.home is not None
        lat, lon = (float(v) for v in spec.home.split(",")[:2])
        x, y = to_map.transform(lon, lat)
        p = Point(x, y)
        inside = [k for k, h in enumerate(headlands) if h.buffer(3.5).contains(p)]
        assert inside, f"{spec.name} home {spec.home} is in no headland"
        assert vines.distance(p) > 1.0, spec.name
        where[spec.name] = (inside[0], np.array([x, y]))
    assert where["rover"][0] != where["copter"][0]  # one in each headland
    assert float(np.linalg.norm(where["rover"][1] - where["copter"][1])) > 50.0
    assert os.path.isdir(folder / "meshes")
