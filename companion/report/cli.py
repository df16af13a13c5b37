"""`companion report METRICS.json [--out report.html]`: the offline HTML report of a run.

Exit status 0 written; 2 for a bad metrics file or picture (one line on stderr naming it)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from companion.report.errors import ReportError


def add_report_command(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "report", help="write the self-contained offline report.html of a metrics.json",
        description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("metrics", help="a metrics.json (schema companion.metrics/1)")
    p.add_argument("--out", default=None, help="the HTML file (default: report.html beside "
                                               "the metrics file)")
    return p


def run_report_command(args: argparse.Namespace) -> int:
    from companion.report.html import write_report

    try:
        out = write_report(args.metrics, args.out)
    except ReportError as exc:
        print(f"companion report: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"companion report: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0
