"""`companion map ...`: build synthetic clouds and light vineyard maps from point clouds.

    companion map synth --out cloud.laz [--parcel F|estate] [--density 1500] [--seed 1]
    companion map build CLOUD --out DIR [--crs EPSG:CODE] [--boundary FILE]
                        [--tile-m M [--scheduler ADDRESS] [--workers N]]
    companion map from-survey --tlog FILE --cloud CLOUD --terrain DEM|parcel-f --out DIR
                              [--min-views 3] [--cell-m 1] [--camera rededge] [--build]

Exit status 0 on success; 2 for bad input (the cloud, the boundary, the arguments, a
scheduler address that cannot be parsed), printed as one line naming the file and what is
wrong, never a traceback; 1 when the Dask scheduler of a tiled build (``--scheduler``) does
not answer (the command was right, the cluster is not there).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from companion.mapping.errors import MappingError, SchedulerError
from mission_io.atomic import remove_pending
from mission_io.errors import MissionIoError


def add_map_commands(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``map`` with its ``synth`` and ``build`` subcommands to an argparse subparsers
    object; each parser's ``handler`` default runs it."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "map", help="point cloud -> rows -> light meshes -> occupancy map",
        description="Low-complexity vineyard maps (paper §3).")
    sub = parser.add_subparsers(dest="map_command", required=True)

    p = sub.add_parser("synth", help="write a synthetic vineyard cloud and its ground truth")
    p.add_argument("--out", required=True, help="cloud file: .laz, .las, .ply or .xyz")
    p.add_argument("--parcel", choices=["F", "estate", "grid"], default="F",
                   help="F: the paper's Parcel F (default); estate: four parcels, ~4.6 ha "
                        "(for --tile-m builds); grid: a block set by the options below")
    p.add_argument("--density", type=float, default=1500.0, help="points per m^2")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--crs", default="EPSG:32632",
                   help="output CRS (default UTM 32N), or 'local' for none")
    p.add_argument("--rows", type=int, default=8, help="grid: number of rows")
    p.add_argument("--spacing", type=float, default=2.5, help="grid: metres between rows")
    p.add_argument("--azimuth", type=float, default=104.0, help="grid: rows' azimuth, deg")
    p.add_argument("--length", type=float, default=30.0, help="grid: row length, m")
    p.add_argument("--missing", type=float, default=0.05, help="grid: fraction of plants "
                                                               "missing")
    p.add_argument("--curve", type=float, default=0.0, help="grid: rows' bow (sagitta), m")
    p.set_defaults(handler=_synth)

    p = sub.add_parser("build", help="build the map of a point cloud into a directory")
    p.add_argument("cloud", help="LAS/LAZ, PLY or XYZ text")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--crs", default=None,
                   help="the cloud's CRS (e.g. EPSG:32632; EPSG:4326 for lon/lat), needed "
                        "for PLY/XYZ; overrides the file's")
    p.add_argument("--boundary", default=None,
                   help="parcel boundary: GeoJSON (lon/lat) or WKT (the cloud's CRS); "
                        "default: the concave hull of the cloud")
    p.add_argument("--resolution", type=float, default=0.1, help="occupancy cell, m")
    p.add_argument("--dem-cell", type=float, default=0.5, help="DEM cell, m")
    p.add_argument("--slice", type=float, default=0.3, help="mesh slice length, m")
    p.add_argument("--mesh-format", choices=["ply", "obj"], default="ply")
    p.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")
    p.add_argument("--stream", action="store_true",
                   help="re-read the file in chunks for every pass instead of keeping it "
                        "in memory (clouds larger than memory)")
    p.add_argument("--tile-m", type=float, default=None, metavar="M",
                   help="build tile by tile, M-metre square tiles, as Dask tasks (clouds "
                        "larger than memory: a worker holds one tile)")
    p.add_argument("--overlap-m", type=float, default=15.0,
                   help="with --tile-m: the tiles' overlap, wider than a row spacing "
                        "(default 15)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="with --tile-m: a Dask scheduler (tcp://host:8786) whose workers "
                        "see --out at the same path; default: a local cluster")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="with --tile-m: local worker processes (default: one per CPU); "
                        "with --scheduler: wait for N workers")
    p.add_argument("--scheduler-timeout", type=float, default=10.0, metavar="S",
                   help="with --scheduler: seconds to wait for it and its workers")
    p.add_argument("--progress", action="store_true", default=None,
                   help="show progress bars (default: when stderr is a terminal)")
    p.add_argument("--quiet", action="store_true", help="no progress, no summary")
    p.set_defaults(handler=_build)

    p = sub.add_parser(
        "from-survey", help="keep a cloud's points where a recorded survey's photos saw the "
                            "ground (CAMERA_TRIGGER in a .tlog), optionally build its map",
        description="Project each CAMERA_TRIGGER photo's footprint (position and attitude "
                    "from GLOBAL_POSITION_INT and ATTITUDE) on the terrain, count the photos "
                    "per ground cell, keep the cloud's points in cells seen by at least "
                    "--min-views photos. Writes DIR/cloud.<suffix>, coverage.tif, coverage.png, "
                    "coverage.json (and DIR/map/ with --build).")
    p.add_argument("--tlog", required=True, help="the survey flight's .tlog")
    p.add_argument("--cloud", required=True, help="the point cloud (LAS/LAZ, PLY, XYZ)")
    p.add_argument("--terrain", required=True,
                   help="the ground the footprints are projected on: a GeoTIFF DEM or "
                        "'parcel-f' (the built-in hillside)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--min-views", type=int, default=3,
                   help="photos a cell needs for its points to be kept (default 3)")
    p.add_argument("--cell-m", type=float, default=1.0, help="coverage cell, m (default 1)")
    p.add_argument("--camera", default="rededge", help="the survey camera (default rededge)")
    p.add_argument("--sysid", type=int, default=None,
                   help="the vehicle whose photos to use (default: the first that sent a "
                        "CAMERA_TRIGGER)")
    p.add_argument("--crs", default=None, help="the cloud's CRS, as for map build")
    p.add_argument("--build", action="store_true",
                   help="then build the map of the kept points into DIR/map/ (map build's "
                        "defaults)")
    p.add_argument("--no-pictures", action="store_true", help="skip the PNG pictures")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.set_defaults(handler=_from_survey)
    return parser


def _progress(args: argparse.Namespace) -> bool:
    if args.quiet:
        return False
    if args.progress is not None:
        return bool(args.progress)
    return sys.stderr.isatty()


def _synth(args: argparse.Namespace) -> int:
    from companion.mapping import synth

    if args.parcel == "F":
        layout = synth.parcel_f_layout()
    elif args.parcel == "estate":
        layout = synth.estate_layout()
    else:
        layout = synth.grid_layout(n_rows=args.rows, spacing_m=args.spacing,
                                   azimuth_deg=args.azimuth, length_m=args.length,
                                   missing_fraction=args.missing, sagitta_m=args.curve)
    settings = synth.SynthSettings(density_per_m2=args.density, crs=args.crs)
    truth = synth.write_synthetic(args.out, layout, settings, np.random.default_rng(args.seed))
    print(f"{args.out}: {truth.n_points} points, {len(truth.rows)} rows (mean length "
          f"{np.mean([r.length_m for r in truth.rows]):.1f} m), {truth.crs}; truth "
          f"{synth.truth_path(args.out).name}, boundary {synth.boundary_path(args.out).name}")
    return 0


def _build(args: argparse.Namespace) -> int:
    from companion.mapping.dem import DemSettings
    from companion.mapping.meshes import MeshSettings
    from companion.mapping.occupancy import OccupancySettings
    from companion.mapping.pipeline import MapSettings, map_file, write_map

    settings = MapSettings(
        dem=DemSettings(cell_m=args.dem_cell),
        mesh=MeshSettings(slice_m=args.slice),
        occupancy=OccupancySettings(resolution_m=args.resolution),
        mesh_format=args.mesh_format,
        pictures=not args.no_pictures,
    )
    progress = _progress(args)
    tiled = ""
    if args.tile_m is None:
        for option, value in (("--scheduler", args.scheduler), ("--workers", args.workers)):
            if value is not None:
                raise ValueError(f"{option} needs --tile-m (a tiled build)")
        result = map_file(args.cloud, settings, args.crs, args.boundary, progress, args.stream)
        report = write_map(result, args.out, progress)
    else:
        if args.stream:
            raise ValueError("--stream and --tile-m exclude each other (a tiled build "
                             "never holds the cloud)")
        report = _build_tiled(args, settings, progress)
        result = None
        tiled = (f"; {report['tiles']['with_points']} tiles, {report['workers']['count']} "
                 f"workers")
    if not args.quiet:
        local = report["crs"] == "local" if result is None else result.crs is None
        note = " (local metres: no CRS)" if local else ""
        print(f"{args.cloud}: {report['points_in']} points, {report['rows_detected']} rows "
              f"(mean length {report['mean_row_length_m']:.1f} m), meshes "
              f"{report['mesh_vertices']} vertices / {report['mesh_faces']} faces, "
              f"reduction {report['reduction_percent']:.2f} %{tiled}; wrote "
              f"{Path(args.out)}{note}")
    return 0


def _from_survey(args: argparse.Namespace) -> int:
    from companion.mapping.coverage import CoverageSettings
    from companion.mapping.pipeline import MapSettings, map_file, write_map
    from companion.mapping.survey_map import write_survey_map
    from mission_io.camera import camera_named
    from mission_io.terrain import open_terrain

    settings = CoverageSettings(min_views=args.min_views, cell_m=args.cell_m)
    result = write_survey_map(args.tlog, args.cloud, args.out, camera_named(args.camera),
                              open_terrain(args.terrain), settings, args.sysid, args.crs,
                              pictures=not args.no_pictures)
    r = result.report
    if not args.quiet:
        print(f"{args.tlog}: {r.photos_used} of {r.triggers} photos used (system {r.sysid}); "
              f"{r.points_kept} of {r.points_in} points kept ({100 * r.kept_fraction:.1f} %), "
              f"{100 * r.seen_fraction:.1f} % of the cloud's cells seen by >= {r.min_views} "
              f"photos; wrote {Path(args.out)}")
    if args.build:
        suffix = Path(args.cloud).suffix.lower()
        kept = Path(args.out) / f"cloud{suffix}"
        built = map_file(kept, MapSettings(pictures=not args.no_pictures), args.crs)
        report = write_map(built, Path(args.out) / "map")
        if not args.quiet:
            print(f"{kept}: {report['rows_detected']} rows (mean length "
                  f"{report['mean_row_length_m']:.1f} m); wrote {Path(args.out) / 'map'}")
    return 0
class _Interrupted(BaseException):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _interrupt(signum: int, frame: object) -> None:
    raise _Interrupted(signum)


def _build_tiled(args: argparse.Namespace, settings: Any, progress: bool) -> dict[str, Any]:
    from companion.mapping.cluster import ClusterSettings
    from companion.mapping.estate import build_estate
    from companion.mapping.tiles import TileSettings

    tiles = TileSettings(tile_m=args.tile_m, overlap_m=args.overlap_m)
    cluster = ClusterSettings(scheduler=args.scheduler, workers=args.workers,
                              timeout_s=args.scheduler_timeout)
    # Ctrl-C / SIGTERM unwind here (not os._exit): the local cluster's worker processes are
    # stopped and the spilled tiles removed on the way out
    stops = (signal.SIGINT, signal.SIGTERM)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = [signal.signal(s, _interrupt) for s in stops] if main_thread else []
    try:
        _, report = build_estate(args.cloud, args.out, settings, tiles, cluster, args.crs,
                                 args.boundary, progress)
    finally:
        for stop, handler in zip(stops, previous, strict=False):
            signal.signal(stop, handler)
    return report


def _stopped(signum: int, frame: object) -> None:
    # Ctrl-C or SIGTERM: remove the half-written temp files and end at once. Unwinding instead
    # would go through the LAZ compressor's write callback, which turns the exception into a
    # LazrsError (and a traceback).
    remove_pending()
    print(f"companion map: stopped by {signal.Signals(signum).name}", file=sys.stderr,
          flush=True)
    os._exit(128 + signum)


def run_map_command(args: argparse.Namespace) -> int:
    """Run a parsed ``map`` subcommand: bad input -> one line on stderr, status 2."""
    stops = (signal.SIGINT, signal.SIGTERM)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = [signal.signal(s, _stopped) for s in stops] if main_thread else []
    try:
        return _run_handler(args)
    finally:
        for stop, handler in zip(stops, previous, strict=False):
            signal.signal(stop, handler)


def _run_handler(args: argparse.Namespace) -> int:
    try:
        return int(args.handler(args))
    except _Interrupted as stop:
        remove_pending()
        print(f"companion map: stopped by {signal.Signals(stop.signum).name}",
              file=sys.stderr, flush=True)
        return 128 + stop.signum
    except SchedulerError as exc:  # before OSError: the cluster is not there, exit 1
        print(f"companion map: {exc}", file=sys.stderr)
        return 1
    except (MappingError, MissionIoError) as exc:
        print(f"companion map: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # settings out of range (e.g. --density -1)
        print(f"companion map: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = exc.filename if exc.filename else ""
        print(f"companion map: {where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
