"""`companion map from-survey`: the synthetic Parcel F cloud kept where a survey flown by the SITL
plane (in-process, its CAMERA_TRIGGER, ATTITUDE and GLOBAL_POSITION_INT written to a .tlog) saw
the ground with enough photos. The whole survey sees every cell of the vineyard; the same
flight with every other photo, or one lane's photos, dropped from the log leaves a hole that
the kept cloud and the map built from it show (fewer points, fewer or shorter rows)."""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import shapely
from flight_support import Flight, fly
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from shapely import contains_xy
from shapely.geometry import shape
from survey_support import PARCEL_F

from companion.cli import main as companion_main
from companion.mapping import synth
from companion.mapping.cloud_io import PointCloud, read_cloud
from companion.mapping.coverage import (
    CoverageGrid,
    CoverageSettings,
    project_footprints,
)
from companion.mapping.geo import WGS84, transformer
from companion.mapping.pipeline import MapSettings, build_map
from companion.mapping.survey_map import SurveyFilter, filter_by_survey, map_phase
from companion.mapping.survey_photos import Photo, read_survey_photos
from companion.report.html import render_report
from companion.report.metrics import Metrics
from mission_io.camera import camera_named
from mission_io.cli import main as mission_io_main
from mission_io.terrain import ParcelFHillside
from sitl.environment import parcel_f_hillside

#: 60 m over the hillside, 80 % front and 30 % side overlap: every ground cell of the parcel is in
#: ~5 photos of one lane (more where lanes overlap), so halving the photos or losing a lane
#: leaves cells under the default 3 views
SURVEY_ARGS = ("--height-m", "60", "--front-overlap", "0.8", "--side-overlap", "0.3",
               "--trigger-hz", "2", "--terrain", "parcel-f")
DENSITY = 60.0
RED_EDGE = camera_named("rededge")


@dataclass(frozen=True)
class Survey:
    flight: Flight
    #: per CAMERA_TRIGGER seq, the lane it was taken on (0, 1, ... in flying order)
    lane_of: dict[int, int]


def write_tlog(flight: Flight, path: Path, keep_photo: set[int] | None = None) -> Path:
    """The flight's messages as a .tlog (big-endian µs stamp + the MAVLink 2 frame), without
    the CAMERA_TRIGGER/CAMERA_FEEDBACK of photos not in `keep_photo`."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with open(path, "wb") as handle:
        for i, msg in enumerate(flight.messages):
            kind = msg.get_type()
            if keep_photo is not None and (
                    (kind == "CAMERA_TRIGGER" and msg.seq not in keep_photo)
                    or (kind == "CAMERA_FEEDBACK" and msg.img_idx - 1 not in keep_photo)):
                continue
            handle.write(struct.pack(">Q", 1_700_000_000_000_000 + i))
            handle.write(msg.pack(mav))
    return path


@pytest.fixture(scope="module")
def survey(tmp_path_factory: pytest.TempPathFactory) -> Survey:
    path = tmp_path_factory.mktemp("survey") / "survey.waypoints"
    assert mission_io_main(["survey", str(PARCEL_F), "--camera", "rededge", *SURVEY_ARGS,
                            "--out", str(path)]) == 0
    flight = fly(path, terrain=parcel_f_hillside())
    assert not flight.ap.crashed
    triggers = flight.of_type("CAMERA_TRIGGER")
    times = np.array([m.time_usec / 1e6 for m in triggers])
    # a lane's photos come every 0.5 s; the turn between lanes takes tens of seconds
    lanes = np.concatenate([[0], np.cumsum(np.diff(times) > 5.0)])
    return Survey(flight, {int(m.seq): int(k) for m, k in zip(triggers, lanes, strict=True)})


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cloud") / "parcel_f.laz"
    synth.write_synthetic(path, synth.parcel_f_layout(),
                          synth.SynthSettings(density_per_m2=DENSITY), np.random.default_rng(1))
    return path


@pytest.fixture(scope="module")
def cloud(cloud_file: Path) -> PointCloud:
    return read_cloud(cloud_file)


def vineyard_cells(grid: CoverageGrid, cloud_file: Path) -> np.ndarray:
    """(ny, nx) cells whose centre is inside the vineyard (the rows and their headlands: the
    synthetic cloud's boundary file)."""
    collection = json.loads(synth.boundary_path(cloud_file).read_text())
    polygon = shape(collection["features"][0]["geometry"])
    to_grid = transformer(WGS84, grid.crs)
    local = shapely.transform(polygon, lambda xy: np.column_stack(
        to_grid.transform(xy[:, 0], xy[:, 1])))
    ny, nx = grid.views.shape
    cx = grid.x0 + (np.arange(nx) + 0.5) * grid.cell_m
    cy = grid.y0 + (np.arange(ny) + 0.5) * grid.cell_m
    px, py = np.meshgrid(cx, cy)
    inside: np.ndarray = contains_xy(local, px, py)
    return inside


def filtered(survey: Survey, cloud: PointCloud, tmp: Path, keep: set[int] | None
             ) -> SurveyFilter:
    tlog = write_tlog(survey.flight, tmp / "survey.tlog", keep)
    return filter_by_survey(read_survey_photos(tlog), cloud, RED_EDGE, ParcelFHillside())


@pytest.fixture(scope="module")
def full(survey: Survey, cloud: PointCloud, tmp_path_factory: pytest.TempPathFactory
         ) -> SurveyFilter:
    return filtered(survey, cloud, tmp_path_factory.mktemp("full"), None)


@pytest.fixture(scope="module")
def every_other(survey: Survey, cloud: PointCloud, tmp_path_factory: pytest.TempPathFactory
                ) -> SurveyFilter:
    keep = {seq for seq in survey.lane_of if seq % 2 == 0}
    return filtered(survey, cloud, tmp_path_factory.mktemp("half"), keep)


@pytest.fixture(scope="module")
def lane_lost(survey: Survey, cloud: PointCloud, tmp_path_factory: pytest.TempPathFactory
              ) -> SurveyFilter:
    keep = {seq for seq, lane in survey.lane_of.items() if lane != 1}  # the middle lane
    return filtered(survey, cloud, tmp_path_factory.mktemp("lane"), keep)


def test_every_photo_of_the_flight_is_read_with_its_pose(survey: Survey, full: SurveyFilter
                                                          ) -> None:
    feedback = survey.flight.of_type("CAMERA_FEEDBACK")
    photos = full.photos.photos
    assert len(photos) == len(feedback) == full.photos.triggers >= 20
    assert max(survey.lane_of.values()) >= 2  # at least three lanes
    for photo, fb in zip(photos, feedback, strict=True):
        # interpolated at the trigger time from 10 Hz telemetry: CAMERA_FEEDBACK is the
        # vehicle's own record of the same instant (12 m/s: within a sample's travel)
        north, east = survey.flight.ap.terrain.frame.from_geodetic(fb.lat / 1e7, fb.lng / 1e7)
        n, e = survey.flight.ap.terrain.frame.from_geodetic(photo.lat_deg, photo.lon_deg)
        assert math.hypot(n - north, e - east) < 1.5
        assert abs(photo.alt_amsl_m - fb.alt_msl) < 0.5
        assert abs(math.degrees(photo.roll_rad) - fb.roll) < 3.0
        assert abs(math.degrees(photo.pitch_rad) - fb.pitch) < 3.0


def test_the_whole_survey_sees_every_cell_of_the_vineyard(full: SurveyFilter,
                                                          cloud_file: Path) -> None:
    inside = vineyard_cells(full.grid, cloud_file)
    assert inside.sum() > 5000  # ~0.6 ha at 1 m cells
    views = full.grid.views[inside]
    # Every cell is in two photos or more, and all but the first metres of the middle lane in
    # three or more: the plane enters that lane pitched up by up to 21 degrees (climbing back
    # to its height after the turn) and its fixed camera looks ahead, ~20 m at 60 m, while the
    # planner starts triggering at the parcel's edge.
    assert int(views.min()) >= 2
    assert np.mean(views >= 3) > 0.97
    assert full.report.skipped_tilt == full.report.skipped_off_dem == 0
    assert full.report.seen_fraction > 0.95


@pytest.mark.parametrize("degraded", ["every_other", "lane_lost"])
def test_a_bad_survey_leaves_a_hole_in_the_kept_cloud(
        degraded: str, full: SurveyFilter, cloud_file: Path,
        request: pytest.FixtureRequest) -> None:
    bad: SurveyFilter = request.getfixturevalue(degraded)
    inside = vineyard_cells(full.grid, cloud_file)
    unseen = inside & (bad.grid.views < 3)
    print(f"{degraded}: {bad.report.photos_used} photos, {unseen.sum()} of {inside.sum()} "
          f"vineyard cells under 3 views, kept {bad.report.kept_fraction:.3f} of the points")
    assert unseen.sum() > 0.1 * inside.sum()
    assert bad.report.points_kept < 0.9 * full.report.points_kept
    assert np.all(bad.grid.views <= full.grid.views)  # fewer photos never see more


def row_summary(result: SurveyFilter) -> tuple[int, float]:
    kept = PointCloud(np.ascontiguousarray(result.cloud.xyz[result.keep]), result.cloud.origin,
                      result.cloud.crs, result.cloud.source)
    built = build_map(kept, MapSettings(pictures=False))
    rows = built.detection.rows
    return len(rows), float(sum(r.length_m for r in rows))


def test_the_map_of_a_bad_survey_has_fewer_or_shorter_rows(
        full: SurveyFilter, every_other: SurveyFilter, lane_lost: SurveyFilter) -> None:
    rows_full, length_full = row_summary(full)
    assert rows_full == 16  # Parcel F's rows, all found
    for name, bad in (("every other photo", every_other), ("a lane lost", lane_lost)):
        rows, length = row_summary(bad)
        print(f"{name}: {rows} rows, {length:.0f} m of rows (whole survey: {rows_full}, "
              f"{length_full:.0f} m)")
        assert length < 0.9 * length_full


def test_a_banked_photo_is_skipped_and_a_tilted_one_moves_its_footprint() -> None:
    ground = ParcelFHillside()
    frame_lat, frame_lon = 44.61535, 7.9253
    alt = float(ground.height_m(frame_lat, frame_lon)) + 60.0
    level = Photo(0, 0.0, frame_lat, frame_lon, alt, 0.0, 0.0, math.pi / 2)
    rolled = Photo(1, 0.0, frame_lat, frame_lon, alt, math.radians(10.0), 0.0, math.pi / 2)
    banked = Photo(2, 0.0, frame_lat, frame_lon, alt, math.radians(60.0), 0.0, math.pi / 2)
    prints = project_footprints([level, rolled, banked], RED_EDGE, ground.heights_m,
                                CoverageSettings())
    assert prints.skipped_tilt == 1 and len(prints.photos) == 2
    to_frame = transformer(WGS84, ground.crs)
    x0, y0 = to_frame.transform(frame_lon, frame_lat)
    level_xy = np.column_stack(to_frame.transform(*prints.corners_lonlat[0].T)) - (x0, y0)
    rolled_xy = np.column_stack(to_frame.transform(*prints.corners_lonlat[1].T)) - (x0, y0)
    # heading east, the long side is across the track (north-south), ~53 m at 60 m
    assert np.ptp(level_xy[:, 1]) > np.ptp(level_xy[:, 0])
    assert 45.0 < np.ptp(level_xy[:, 1]) < 62.0
    # rolled right (right wing down) while heading east, the fixed camera looks left, north:
    # by ~60 m x tan(10 deg)
    shift = rolled_xy[:, 1].mean() - level_xy[:, 1].mean()
    assert 8.0 < shift < 14.0


def test_cli_writes_the_kept_cloud_the_coverage_and_the_map(survey: Survey, cloud_file: Path,
                                                    tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    tlog = write_tlog(survey.flight, tmp_path / "survey.tlog")
    out = tmp_path / "out"
    assert companion_main(["map", "from-survey", "--tlog", str(tlog), "--cloud",
                           str(cloud_file), "--terrain", "parcel-f", "--out", str(out),
                           "--build", "--no-pictures"]) == 0
    summary = json.loads((out / "coverage.json").read_text())
    assert summary["photos_used"] == len(survey.lane_of)
    assert summary["min_views"] == 3
    kept = read_cloud(out / "cloud.laz")
    assert kept.n_points == summary["points_kept"] > 0
    assert not (out / "coverage.png").exists()  # --no-pictures
    built = json.loads((out / "map" / "report.json").read_text())
    assert built["points_in"] == kept.n_points and built["rows_detected"] == 16
    assert (out / "map" / "dem.tif").is_file()
    import rasterio
    with rasterio.open(out / "coverage.tif") as tif:
        assert tif.read(1).max() >= 3
    assert "photos used" in capsys.readouterr().out
    # and with its picture
    assert companion_main(["map", "from-survey", "--tlog", str(tlog), "--cloud",
                           str(cloud_file), "--terrain", "parcel-f", "--out", str(out),
                           "--quiet"]) == 0
    assert (out / "coverage.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the demo's phase 2 for the report
    phase = map_phase(out, tmp_path)
    by_name = {m.name: m for m in phase.metrics}
    assert by_name["rows_detected"].passed and by_name["rows_detected"].value == 16
    assert by_name["cells_seen_fraction"].value == summary["seen_fraction"]
    assert [i.file for i in phase.images] == ["out/coverage.png"]
    page = render_report(Metrics("demo", (phase,)), tmp_path)
    assert page.count("data:image/png;base64,") == 1


def test_cli_bad_input_is_one_line_and_exit_2(cloud_file: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    out = tmp_path / "out"
    assert companion_main(["map", "from-survey", "--tlog", str(empty), "--cloud",
                           str(cloud_file), "--terrain", "parcel-f", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no CAMERA_TRIGGER" in err and str(empty) in err
    assert not out.exists()
    assert companion_main(["map", "from-survey", "--tlog", str(empty), "--cloud",
                           str(cloud_file), "--terrain", str(tmp_path / "nope.tif"), "--out",
                           str(out)]) == 2
    assert "nope.tif" in capsys.readouterr().err
