"""`companion`: the command line of the `companion` package.

    companion run --vehicle V --connect URL ...   run a vehicle's job, then hand it back
    companion field --map DIR --rover URL --copter URL --out DIR   rover + quadrotor in the field
    companion map synth ...     synthetic vineyard point clouds (with ground truth)
    companion map build ...     point cloud -> rows -> light meshes -> occupancy map
    companion plan ...          the 4WS rover's route through a map (lanes, turns, reference)
    companion campaign SPEC.toml --out DIR   many closed-loop scenarios on Dask: table, plots
    companion report METRICS    the self-contained offline report.html of a metrics.json
    companion demo [--out DIR]  the cooperative mission against the SITL: survey, map, field
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from companion.campaign.cli import add_campaign_command, run_campaign_command
from companion.coop.field import add_field_command, run_field_command
from companion.demo.cli import add_demo_command, run_demo_command
from companion.mapping.cli import add_map_commands, run_map_command
from companion.planning.cli import add_plan_command, run_plan_command
from companion.report.cli import add_report_command, run_report_command
from companion.run import add_run_command, run_command
from mission_io.cliargs import OneLineParser, attach_negative_values

#: options whose value may start with a minus sign (southern latitudes, western longitudes)
_NUMERIC_OPTIONS = frozenset({"--start", "--home"})


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="companion", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    add_run_command(sub)
    add_field_command(sub)
    add_map_commands(sub)
    add_plan_command(sub)
    add_campaign_command(sub)
    add_report_command(sub)
    add_demo_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(
        attach_negative_values(sys.argv[1:] if argv is None else argv, _NUMERIC_OPTIONS))
    if args.command == "map":
        return run_map_command(args)
    if args.command == "plan":
        return run_plan_command(args)
    if args.command == "run":
        return run_command(args)
    if args.command == "field":
        return run_field_command(args)
    if args.command == "campaign":
        return run_campaign_command(args)
    if args.command == "report":
        return run_report_command(args)
    if args.command == "demo":
        return run_demo_command(args)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    sys.exit(main())
