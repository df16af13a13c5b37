"""The tiled map build (``companion map build --tile-m M``) on Dask: peak memory per worker
on estates of two sizes (flat while the estate grows: it is set by the tile, not the estate),
wall and CPU time with 1 and 2 workers and against the number of tiles, next to the single
in-memory build where it fits; and how far the tiled rows are from the single build's and
both from the ground truth.

    python -m benchmarks.bench_estate [--quick] [--density 1500] [--tile-m 60]
                                      [--tiles 40,60,120] [--workdir DIR]

Estates (`companion map synth`, each written to a LAZ file strip by strip in its own process,
the generator never holding the cloud): "F", the paper's Parcel F alone (1 parcel, ~1.1 ha,
~17 M points at the full 1500 points/m^2), and "estate", `synth.estate_layout()` (4 parcels,
~4.6 ha, ~69 M points). On both: the single build and the tiled build with `tile_m` and 2
workers; on the estate also `tile_m` with 1 worker and the other tile sides of `tiles`.

Every build runs as its own process (``python -m companion map build ...``): its wall time,
its CPU time and peak RSS from `os.wait4` (the process and the worker processes it reaped:
on Linux the rusage of a waited-for child includes its own waited-for children). The peak
RSS per worker (the worker's VmHWM, reset before the build and after each stage) and the
tasks' CPU time per stage come from the build's report.json. A single build runs when its
estimated peak (~40 bytes per point, measured on Parcel F) is below half the memory
available.

Measurements, not tests: nothing here fails on time. On a shared machine the wall times are
inflated by the load (the load average is recorded); CPU times and memory are the comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.mapping.geo import from_lonlat, parse_crs
from companion.mapping.lines import point_to_polyline_m, resample

#: the single build's peak memory per point (Parcel F at full density: ~0.65 GB / 17 M)
SINGLE_BYTES_PER_POINT = 40.0
#: the issue's bounds of a tiled row against the single build's
AXIS_BOUND_M = 0.02
LENGTH_BOUND = 0.01
ESTATES = (("F", "Parcel F alone: 1 parcel"), ("estate", "synth.estate_layout(): 4 parcels"))

Axis = NDArray[np.float64]


def _available_mb() -> float:
    """Memory available for a new process (Linux MemAvailable), MB."""
    try:
        with open("/proc/meminfo") as info:
            for line in info:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 1e6


def _run(args: list[str]) -> dict[str, Any]:
    """Run a `python -m companion ...` child: its wall time, and its CPU time and peak RSS
    with those of the children it reaped."""
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([sys.executable, "-m", "companion", *args],
                                stdout=subprocess.DEVNULL, stderr=err, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise RuntimeError(f"companion {' '.join(args)}: exit {proc.returncode}: "
                               f"{err.read()[-2000:]}")
    return {"wall_s": round(wall, 2), "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
            "peak_rss_mb": round(usage.ru_maxrss / 1024.0, 1)}


def _rows(out: Path) -> list[tuple[Axis, float]]:
    """Each row of a map's rows.geojson: its axis in the map's CRS and its length."""
    report = json.loads((out / "report.json").read_text())
    crs = parse_crs(report["crs"])
    data = json.loads((out / "rows.geojson").read_text())
    rows = []
    for f in data["features"]:
        if f["properties"].get("kind") != "row":
            continue
        lonlat = np.asarray(f["geometry"]["coordinates"], float)
        x, y = from_lonlat(crs, lonlat[:, 0], lonlat[:, 1])
        rows.append((np.column_stack([x, y]), float(f["properties"]["length_m"])))
    return rows


def _distance(a: Axis, b: Axis) -> float:
    """Mean distance between two axes, each sampled every 0.5 m, the larger way round."""
    return max(float(point_to_polyline_m(resample(a, 0.5), b).mean()),
               float(point_to_polyline_m(resample(b, 0.5), a).mean()))


def _nearest(axis: Axis, others: list[Axis], centres: NDArray[np.float64]
             ) -> tuple[int, float]:
    """The nearest of `others` (among the 6 with the nearest centres) and its distance."""
    near = np.argsort(np.hypot(*(centres - axis.mean(axis=0)).T))[:6]
    best = min((int(k) for k in near), key=lambda k: _distance(axis, others[k]))
    return best, _distance(axis, others[best])


def _truth_rows(truth: dict[str, Any]) -> list[tuple[Axis, float, float]]:
    return [(np.asarray(r["axis"], float), float(r["length_m"]),
             float(r["spacing_m"] or 2.5)) for r in truth["rows"]]


def _score(truth: list[tuple[Axis, float, float]], out: Path) -> dict[str, Any]:
    """A map's rows against the true rows: a row matches the nearest true row when its axis
    is within a quarter spacing of it (as `companion.mapping.evaluate` matches)."""
    rows = _rows(out)
    axes = [t[0] for t in truth]
    centres = np.array([a.mean(axis=0) for a in axes])
    matched: set[int] = set()
    worst_axis = 0.0
    worst_length = 0.0
    invented = 0
    for axis, length in rows:
        k, d = _nearest(axis, axes, centres)
        if d > 0.25 * truth[k][2] or k in matched:
            invented += 1
            continue
        matched.add(k)
        worst_axis = max(worst_axis, d)
        worst_length = max(worst_length, abs(length - truth[k][1]) / truth[k][1])
    return {"rows": len(rows), "true_rows": len(truth), "matched": len(matched),
            "missed": len(truth) - len(matched), "invented": invented,
            "worst_axis_distance_m": round(worst_axis, 4),
            "worst_length_error": round(worst_length, 4)}


def _compare(single: Path, tiled: Path) -> dict[str, Any]:
    """The tiled rows against the single build's: for each single row, the nearest tiled
    row; how many are within the issue's bounds (0.02 m mean axis distance, 1 % length)."""
    a, b = _rows(single), _rows(tiled)
    axes_b = [axis for axis, _ in b]
    centres = np.array([axis.mean(axis=0) for axis in axes_b])
    within = 0
    used: set[int] = set()
    distances = []
    for axis, length in a:
        k, d = _nearest(axis, axes_b, centres)
        used.add(k)
        distances.append(d)
        if d <= AXIS_BOUND_M and abs(b[k][1] - length) <= LENGTH_BOUND * length:
            within += 1
    return {"rows_single": len(a), "rows_tiled": len(b), "tiled_rows_matched": len(used),
            "single_rows_within_bounds": within,
            "median_axis_distance_m": round(float(np.median(distances)), 4)}


def _tiled_entry(out: Path, run: dict[str, Any], tile_m: float, workers: int, points: int
                 ) -> dict[str, Any]:
    report = json.loads((out / "report.json").read_text())
    per_worker = report["workers"]["per_worker"].values()
    return {
        "tile_m": tile_m, "workers": workers,
        "tiles": report["tiles"]["with_points"],
        "points_per_tile_max": report["tiles"]["points_max"],
        "points_stored_over_points": round(report["tiles"]["points_stored"] / points, 3),
        "peak_rss_mb_per_worker": sorted(w["peak_rss_mb"] for w in per_worker),
        "peak_rss_mb_by_stage": report["workers"]["peak_rss_mb_by_stage"],
        "rss_at_start_mb_per_worker": sorted(w["rss_at_start_mb"] for w in per_worker),
        "driver_peak_rss_mb": max(report["peak_rss_mb_after"].values()),
        **run,
        "task_cpu_s": report["task_cpu_s"],
        "task_cpu_s_total": round(sum(report["task_cpu_s"].values()), 2),
        "stage_wall_s": report["timings_s"],
        "rows_detected": report["rows_detected"],
    }


def _estate(root: Path, parcel: str, label: str, density: float, seed: int,
            builds: list[tuple[float, int]], given: Path | None,
            record: Callable[[dict[str, Any]], None], single: bool = True
            ) -> dict[str, Any]:
    """Synthesise one estate (or take the `given` cloud that `map synth --parcel PARCEL`
    wrote, with its truth beside it); its single build (where it fits) and tiled `builds`
    ((tile side, workers) each). `record` gets the result so far after every build."""
    if given is None:
        cloud = root / f"{parcel}.laz"
        synth: dict[str, Any] | str = _run(["map", "synth", "--parcel", parcel, "--density",
                                            f"{density:g}", "--seed", str(seed), "--out",
                                            str(cloud)])
    else:
        cloud = given
        synth = f"given: {given}"
    truth_doc = json.loads(cloud.with_suffix(".truth.json").read_text())
    if truth_doc["density_per_m2"] != density or truth_doc["layout"] != parcel:
        raise ValueError(f"{given}: not a {parcel} cloud at {density:g} points/m^2")
    truth = _truth_rows(truth_doc)
    points = int(truth_doc["n_points"])
    result: dict[str, Any] = {
        "parcel": parcel, "estate": label, "density_per_m2": density, "points": points,
        "rows_true": len(truth), "cloud_file_mb": round(cloud.stat().st_size / 1e6, 1),
        "load_average_at_start": [round(v, 2) for v in os.getloadavg()],
        "generator": synth,
    }
    tiled: list[dict[str, Any]] = []
    result["tiled"] = tiled
    record(result)
    outs = []
    for tile_m, workers in builds:  # the tiled builds first: they are the point
        out = root / f"{parcel}_tiled_{int(tile_m)}_{workers}"
        run_tiled = _run(["map", "build", str(cloud), "--out", str(out), "--quiet",
                          "--no-pictures", "--tile-m", f"{tile_m:g}", "--workers",
                          str(workers)])
        entry = _tiled_entry(out, run_tiled, tile_m, workers, points)
        entry["against_truth"] = _score(truth, out)
        tiled.append(entry)
        outs.append(out)
        record(result)
    need_mb = SINGLE_BYTES_PER_POINT * points / 1e6
    available_mb = _available_mb()
    single_out = root / f"{parcel}_single"
    if single and need_mb < 0.5 * available_mb:
        run_single = _run(["map", "build", str(cloud), "--out", str(single_out), "--quiet",
                           "--no-pictures"])
        report = json.loads((single_out / "report.json").read_text())
        result["single"] = {**run_single, "rows_detected": report["rows_detected"],
                            "stage_wall_s": report["timings_s"],
                            "against_truth": _score(truth, single_out)}
        for entry, out in zip(tiled, outs, strict=True):
            entry["against_single"] = _compare(single_out, out)
    else:
        result["single"] = {"skipped": "not asked" if not single else
                            f"needs ~{need_mb:.0f} MB, {available_mb:.0f} MB available"}
    record(result)
    for out in [*outs, single_out]:
        shutil.rmtree(out, ignore_errors=True)
    if given is None:
        cloud.unlink()
    return result


def run(quick: bool = False, density: float | None = None, tile_m: float | None = None,
        tiles: tuple[float, ...] | None = None, seed: int = 1,
        workdir: str | None = None, estates: tuple[str, ...] = ("F", "estate"),
        one_worker: bool = True, given: dict[str, Path] | None = None,
        out: Path | None = None, single: bool = True) -> dict[str, Any]:
    """JSON-able results (module docstring); `quick`: 150 points/m^2, tiles of 60 and
    120 m. `out`: the results so far are written there after every build."""
    density = density if density is not None else (150.0 if quick else 1500.0)
    tile_m = tile_m if tile_m is not None else 60.0
    tiles = tiles if tiles is not None else ((60.0, 120.0) if quick else (40.0, 60.0, 120.0))
    labels = dict(ESTATES)
    result: dict[str, Any] = {"cpu_count": os.cpu_count(), "tile_m": tile_m,
                              "density_per_m2": density, "estates": {}}

    def record(entry: dict[str, Any]) -> None:
        result["estates"][entry["parcel"]] = entry
        if out is not None:
            out.write_text(json.dumps(result, indent=2) + "\n")

    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        root = Path(tmp)
        for parcel in estates:
            builds = [(tile_m, 2)]
            if parcel == "estate":  # the largest: 1 worker, and against the tile count
                builds += ([(tile_m, 1)] if one_worker else []) + [
                    (t, 2) for t in tiles if t != tile_m]
            result["estates"][parcel] = _estate(root, parcel, labels[parcel], density, seed,
                                                builds, (given or {}).get(parcel), record,
                                                single)
    if set(estates) != {"F", "estate"}:
        return result
    # the point of the exercise: the worker's peak does not follow the estate's size
    small, large = result["estates"]["F"], result["estates"]["estate"]
    peak = [max(next(b for b in e["tiled"] if b["tile_m"] == tile_m and b["workers"] == 2)
                ["peak_rss_mb_per_worker"]) for e in (small, large)]
    result["growth"] = {"points": round(large["points"] / small["points"], 2),
                        "peak_rss_mb_per_worker": peak,
                        "peak_rss_per_worker_ratio": round(peak[1] / peak[0], 3)}
    if out is not None:
        out.write_text(json.dumps(result, indent=2) + "\n")
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="150 points/m^2, tiles of 60 and 120 m")
    parser.add_argument("--density", type=float, default=None, help="points per m^2")
    parser.add_argument("--tile-m", type=float, default=None,
                        help="tile side for the two estates and 1 vs 2 workers (60)")
    parser.add_argument("--tiles", default=None,
                        help="tile sides on the estate, m, comma separated")
    parser.add_argument("--workdir", default=None, help="where the clouds are written")
    parser.add_argument("--estates", default="F,estate", help="of F and estate")
    parser.add_argument("--no-single", action="store_true", help="skip the single builds")
    parser.add_argument("--no-one-worker", action="store_true",
                        help="skip the estate's build on 1 worker")
    parser.add_argument("--cloud", action="append", default=[], metavar="ESTATE=FILE",
                        help="use this `map synth --parcel ESTATE` cloud (its truth beside "
                             "it) instead of synthesising one")
    parser.add_argument("--out", default=None,
                        help="also write the JSON here (after every build)")
    args = parser.parse_args()
    tiles = tuple(float(t) for t in args.tiles.split(",")) if args.tiles else None
    estates = tuple(e for e in args.estates.split(",") if e)
    if not estates or not set(estates) <= set(dict(ESTATES)):
        parser.error(f"--estates: of {', '.join(dict(ESTATES))}")
    given = {}
    for item in args.cloud:
        name, _, path = item.partition("=")
        if name not in dict(ESTATES) or not path:
            parser.error(f"--cloud {item!r}: ESTATE=FILE")
        given[name] = Path(path)
    result = run(args.quick, args.density, args.tile_m, tiles, workdir=args.workdir,
                 estates=estates, one_worker=not args.no_one_worker, given=given,
                 out=Path(args.out) if args.out else None, single=not args.no_single)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
