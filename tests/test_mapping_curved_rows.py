"""Curved rows at low density, built as a user builds a map of a site we have not seen:
`companion map synth --parcel grid --curve ...` writes a LAZ and its ground truth, then
`companion map build` writes rows.geojson; every true row must be found once, whole, on its
axis. (Before the block profiles were taken across the rows' local direction, the 2 m bow
over 45 m at 150 points/m^2 gave 10 rows for 8: the rows' ends, smeared in their blocks and
steeper than the linking gate, were cut off and detected as a second parcel.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from pyproj import Transformer

from companion.cli import main
from companion.mapping.lines import point_to_polyline_m, resample

DENSITY = "150"


def _rows_utm(rows_geojson: Path, crs: str) -> list[NDArray[np.float64]]:
    """The built rows' axes (rows.geojson is WGS-84) in the truth's CRS."""
    to_utm = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    data = json.loads(rows_geojson.read_text())
    axes = []
    for feature in data["features"]:
        if feature["properties"].get("kind") != "row":
            continue
        lonlat = np.asarray(feature["geometry"]["coordinates"], np.float64)
        x, y = to_utm.transform(lonlat[:, 0], lonlat[:, 1])
        axes.append(np.column_stack([x, y]))
    return axes


@pytest.mark.parametrize(("curve_m", "azimuth_deg", "seed"), [
    (2.0, 15.0, 9),     # the layout the route planner refused lane 0 of
    (3.0, 104.0, 3),    # were 8 rows, up to 2.3 m short
    (3.0, 37.0, 5),     # were 11 rows
])
def test_curved_grid_rows_match_the_ground_truth(tmp_path: Path, curve_m: float,
                                                 azimuth_deg: float, seed: int) -> None:
    cloud = tmp_path / "curved.laz"
    out = tmp_path / "map"
    assert main(["map", "synth", "--parcel", "grid", "--curve", str(curve_m), "--length", "45",
                 "--azimuth", str(azimuth_deg), "--density", DENSITY, "--seed", str(seed),
                 "--out", str(cloud)]) == 0
    assert main(["map", "build", str(cloud), "--out", str(out)]) == 0
    truth = json.loads(cloud.with_name("curved.truth.json").read_text())
    true_axes = [np.asarray(r["axis"], np.float64) for r in truth["rows"]]
    built = _rows_utm(out / "rows.geojson", truth["crs"])
    assert len(built) == len(true_axes) == 8

    matched: set[int] = set()
    for axis in built:
        samples = resample(axis, 0.5)
        distances = [float(point_to_polyline_m(samples, t).mean()) for t in true_axes]
        best = int(np.argmin(distances))
        assert best not in matched, f"two built rows on true row {best}"
        matched.add(best)
        true_row = truth["rows"][best]
        # on the axis (2.5 m spacing: a neighbour would be ~2.5 m away)
        assert distances[best] < 0.1, (best, distances[best])
        # whole: the length and both ends of the true row
        length = float(np.hypot(*np.diff(axis, axis=0).T).sum())
        assert length == pytest.approx(true_row["length_m"], rel=0.03), best
        ends = np.asarray([true_row["start"], true_row["end"]], np.float64)
        for end in (axis[0], axis[-1]):
            assert float(np.hypot(*(ends - end).T).min()) < 0.8, (best, end)
    report = json.loads((out / "report.json").read_text())
    assert report["rows_detected"] == 8
