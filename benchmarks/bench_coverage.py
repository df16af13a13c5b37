"""`companion map from-survey`'s stages on Parcel F: projecting the photos' footprints on the
hillside, counting the views per 1 m cell, and keeping the cloud's points, as CPU time (the
machine is shared: wall time would measure the neighbours).

    python -m benchmarks.bench_coverage [--density 150]

The photos are a level survey of the parcel at 60 m (lanes east-west, 37 m apart, a photo
every 8 m: 80 % / 30 % overlap, as tests/test_mapping_from_survey.py flies it) built here, not
flown, so that the numbers do not include the simulator. Measurements, not tests.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from companion.mapping import synth
from companion.mapping.coverage import CoverageSettings, count_views, keep_seen, project_footprints
from companion.mapping.geo import WGS84, transformer
from companion.mapping.survey_photos import Photo
from mission_io.camera import camera_named
from mission_io.terrain import ParcelFHillside


def survey_photos(ground: ParcelFHillside, height_m: float = 60.0) -> list[Photo]:
    to_geo = transformer(ground.crs, WGS84)
    xmin, ymin, xmax, ymax = synth.parcel_f_extent_m()
    photos: list[Photo] = []
    for k, north in enumerate(np.arange(ymin + 18.5, ymax, 37.0)):
        easts = np.arange(xmin, xmax + 1e-9, 8.0)
        yaw = math.pi / 2 if k % 2 == 0 else -math.pi / 2
        for east in easts if k % 2 == 0 else easts[::-1]:
            lon, lat = to_geo.transform(east, north)
            alt = float(ground.height_xy_m(east, north)) + height_m
            photos.append(Photo(len(photos), 0.0, lat, lon, alt, 0.0, 0.05, yaw))
    return photos


def run(density_per_m2: float = 150.0) -> dict[str, Any]:
    ground = ParcelFHillside()
    camera = camera_named("rededge")
    photos = survey_photos(ground)
    generated = synth.generate(synth.parcel_f_layout(),
                               synth.SynthSettings(density_per_m2=density_per_m2),
                               np.random.default_rng(1))
    cloud = generated.cloud
    assert cloud.crs is not None
    settings = CoverageSettings()

    t = time.process_time()
    prints = project_footprints(photos, camera, ground.heights_m, settings)
    project_s = time.process_time() - t
    xmin, ymin, _, xmax, ymax, _ = cloud.bounds()
    ox, oy, _ = cloud.origin
    t = time.process_time()
    grid = count_views(prints, cloud.crs, (xmin + ox, ymin + oy, xmax + ox, ymax + oy),
                       settings.cell_m)
    count_s = time.process_time() - t
    t = time.process_time()
    keep = keep_seen(cloud, grid, settings.min_views)
    keep_s = time.process_time() - t
    return {
        "photos": len(photos),
        "points": cloud.n_points,
        "cells": int(grid.views.size),
        "kept_fraction": round(float(keep.mean()), 4),
        "cpu_s": {"project_footprints": round(project_s, 4), "count_views": round(count_s, 4),
                  "keep_points": round(keep_s, 4)},
        "cpu_us_per_photo": {"project": round(1e6 * project_s / len(photos), 1),
                             "count": round(1e6 * count_s / len(photos), 1)},
        "cpu_ns_per_point_kept_or_dropped": round(1e9 * keep_s / cloud.n_points, 1),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--density", type=float, default=150.0, help="cloud points per m^2")
    args = parser.parse_args()
    print(json.dumps(run(args.density), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
