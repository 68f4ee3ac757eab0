"""``mapl report RUNS_DIR``: the Markdown report of a sweep, with every figure and table."""

from __future__ import annotations

import argparse
from pathlib import Path

from mapl.help_format import DefaultsHelpFormatter


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="write the Markdown report (every figure and table of the paper) of a sweep's runs",
        description=(
            "Read a sweep folder (its sweep.json and run folders) and write report.md with the paper's figures "
            "(Fig. 3-8, PNG) and tables (final tracking, Table II ranking accuracy), each with the commands that "
            "produced it and the paper's result beside it. Runs that are missing are left out and said so."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("runs_dir", type=Path, help="the sweep's runs folder (holds sweep.json)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: RUNS_DIR/report)")
    p.set_defaults(func=run_report)


def run_report(args: argparse.Namespace) -> int:
    from mapl.report.report import write_report

    path = write_report(args.runs_dir, args.out)
    print(f"report written to {path}")
    return 0
