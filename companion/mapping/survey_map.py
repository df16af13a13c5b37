"""`companion map from-survey`: a point cloud kept where a recorded survey's photos saw the
ground (`coverage`), with the coverage as a GeoTIFF, a PNG and a JSON summary, and optionally
the map built from what is left (`pipeline`).

Files written into the output directory (each atomically):

    cloud.<suffix of the input>   the kept points (same format and CRS as the input)
    coverage.tif                  photos per cell (uint16, the cloud's CRS)
    coverage.png                  the same as a picture, with the photos and the min-views line
    coverage.json                 the summary (`SurveyMapReport.as_json`)
    map/                          with `build`: what `companion map build` writes
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.mapping.cloud_io import PointCloud, check_cloud_suffix, read_cloud, write_cloud
from companion.mapping.coverage import (
    CoverageGrid,
    CoverageSettings,
    Footprints,
    count_views,
    keep_seen,
    occupied_cells,
    project_footprints,
    write_coverage_geotiff,
)
from companion.mapping.errors import EmptyCloudError, MappingError
from companion.mapping.survey_photos import SurveyPhotos, read_survey_photos
from companion.report.metrics import Bound, Image, Metric, Phase
from mission_io.atomic import replacing, write_text_atomic
from mission_io.camera import Camera
from mission_io.terrain import Terrain

__all__ = ["SurveyMapReport", "filter_by_survey", "map_phase", "write_survey_map"]


@dataclass(frozen=True)
class SurveyMapReport:
    """What the survey saw of the cloud: photos used and skipped, points and cells kept."""

    tlog: str
    cloud: str
    sysid: int
    camera: str
    terrain: str
    min_views: int
    cell_m: float
    triggers: int
    photos_used: int
    skipped_no_state: int
    skipped_tilt: int
    skipped_off_dem: int
    points_in: int
    points_kept: int
    cloud_cells: int
    cloud_cells_seen: int

    @property
    def kept_fraction(self) -> float:
        return self.points_kept / self.points_in if self.points_in else 0.0

    @property
    def seen_fraction(self) -> float:
        """Of the cells holding cloud points, the fraction seen by >= min_views photos."""
        return self.cloud_cells_seen / self.cloud_cells if self.cloud_cells else 0.0

    def as_json(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["kept_fraction"] = round(self.kept_fraction, 6)
        out["seen_fraction"] = round(self.seen_fraction, 6)
        return out


@dataclass(frozen=True, eq=False)
class SurveyFilter:
    """The in-memory result: the photos, their footprints, the grid and the kept mask."""

    photos: SurveyPhotos
    footprints: Footprints
    grid: CoverageGrid
    cloud: PointCloud
    keep: np.ndarray
    report: SurveyMapReport


def filter_by_survey(photos: SurveyPhotos, cloud: PointCloud, camera: Camera, terrain: Terrain,
                     settings: CoverageSettings | None = None) -> SurveyFilter:
    """Project the photos on `terrain`, count the views per cell over the cloud, and mark the
    cloud's points seen by at least `settings.min_views` photos."""
    s = settings if settings is not None else CoverageSettings()
    if cloud.crs is None:
        raise MappingError(cloud.source, "the cloud has no CRS, so the photos (lat/lon) cannot "
                                         "be placed on it: give --crs")
    if not cloud.crs.is_projected:
        raise MappingError(cloud.source, "the cloud's CRS is not projected (metres)")
    footprints = project_footprints(photos.photos, camera, terrain.heights_m, s)
    xmin, ymin, _, xmax, ymax, _ = cloud.bounds()
    ox, oy, _ = cloud.origin
    grid = count_views(footprints, cloud.crs, (xmin + ox, ymin + oy, xmax + ox, ymax + oy),
                       s.cell_m)
    keep = keep_seen(cloud, grid, s.min_views)
    occupied = occupied_cells(cloud, grid)
    report = SurveyMapReport(
        tlog=photos.source, cloud=cloud.source, sysid=photos.sysid, camera=camera.name,
        terrain=terrain.name, min_views=s.min_views, cell_m=s.cell_m,
        triggers=photos.triggers, photos_used=len(footprints.photos),
        skipped_no_state=photos.skipped_no_state, skipped_tilt=footprints.skipped_tilt,
        skipped_off_dem=footprints.skipped_off_dem, points_in=cloud.n_points,
        points_kept=int(keep.sum()), cloud_cells=int(occupied.sum()),
        cloud_cells_seen=int((occupied & (grid.views >= s.min_views)).sum()))
    return SurveyFilter(photos, footprints, grid, cloud, keep, report)


def write_survey_map(tlog: str | Path, cloud_path: str | Path, out_dir: str | Path,
                     camera: Camera, terrain: Terrain, settings: CoverageSettings | None = None,
                     sysid: int | None = None, crs: str | None = None, pictures: bool = True,
                     ) -> SurveyFilter:
    """Read the log and the cloud, filter (`filter_by_survey`) and write the files of the
    module docstring (without map/: build that from ``out_dir/cloud.*``)."""
    suffix = check_cloud_suffix(cloud_path)
    photos = read_survey_photos(tlog, sysid)
    cloud = read_cloud(cloud_path, crs)
    result = filter_by_survey(photos, cloud, camera, terrain, settings)
    if result.report.points_kept == 0:
        raise EmptyCloudError(str(cloud_path), f"no point of the cloud was seen by "
                                               f"{result.report.min_views} photos of {tlog} "
                                               f"({result.report.photos_used} photos used)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    kept = cloud.absolute(cloud.xyz[result.keep])
    with replacing(out / f"cloud{suffix}") as tmp:
        write_cloud(tmp, [kept], len(kept), cloud.crs)
    with replacing(out / "coverage.tif") as tmp:
        write_coverage_geotiff(result.grid, tmp)
    if pictures:
        from companion.mapping.coverage_picture import draw_coverage

        with replacing(out / "coverage.png") as tmp:
            draw_coverage(result, tmp)
    write_text_atomic(out / "coverage.json",
                      json.dumps(result.report.as_json(), indent=2) + "\n")
    return result


def map_phase(out_dir: str | Path, base_dir: str | Path, expected_rows: int = 16) -> Phase:
    """The demo's phase 2 for `companion.report`: what the survey saw and the map built from
    it, read from a `write_survey_map` directory built with ``--build`` (coverage.json and
    map/report.json); the pictures that exist, as paths relative to `base_dir` (the metrics
    file's folder). Bounds: the paper's Parcel F map (Mammarella et al. 2022, §3: 16 rows
    detected, 98.6 % volume reduction against the cloud); the share of the cloud's cells seen by
    min_views photos is information (a bad survey lowers it, and the rows then fail)."""
    out = Path(out_dir)
    base = Path(base_dir)
    try:
        seen = json.loads((out / "coverage.json").read_text())
        built = json.loads((out / "map" / "report.json").read_text())
    except (OSError, ValueError) as exc:
        raise MappingError(str(out), f"not a from-survey --build folder: {exc}") from None
    paper = "Mammarella et al. 2022, §3 (Parcel F)"
    metrics = (
        Metric("photos_used", float(seen["photos_used"]), "", "survey photos used"),
        Metric("cells_seen_fraction", float(seen["seen_fraction"]), "",
               f"share of the cloud's cells in >= {seen['min_views']} photos"),
        Metric("points_kept_fraction", float(seen["kept_fraction"]), "",
               "share of the cloud's points kept"),
        Metric("rows_detected", float(built["rows_detected"]), "", "vine rows detected",
               Bound("==", float(expected_rows), paper)),
        Metric("mean_row_length_m", float(built["mean_row_length_m"]), "m", "mean row length"),
        Metric("reduction_percent", float(built["reduction_percent"]), "%",
               "mesh size against the cloud's", Bound(">=", 98.6, paper)),
    )
    images = [Image(str((out / name).resolve().relative_to(base.resolve())), caption)
              for name, caption in (("coverage.png", "photos per ground cell"),
                                    ("map/rows_top.png", "rows detected"),
                                    ("map/occupancy.png", "occupancy map"))
              if (out / name).is_file()]
    return Phase("map", "Map from the survey", f"{seen['photos_used']} photos of "
                 f"{seen['triggers']} used; {built['rows_detected']} rows.", metrics,
                 tuple(images))
