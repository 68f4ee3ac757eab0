"""``mapl labels export``: a label store's labels as CSV or JSON."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from mapl.errors import ConfigError
from mapl.files import check_output_file
from mapl.store.label_store import LABEL_COLUMNS, LabelStore


def register(subparsers) -> None:
    """Add ``mapl labels export`` to the ``mapl`` parser."""
    labels = subparsers.add_parser("labels", help="inspect a label store")
    sub = labels.add_subparsers(title="label commands", metavar="COMMAND")
    export = sub.add_parser("export", help="write a store's labels as CSV or JSON")
    export.add_argument("--store", required=True, help="label store (labels.sqlite)")
    export.add_argument("--format", choices=("csv", "json"), default="csv")
    export.add_argument("--out", default="-", help="output file (default: stdout)")
    export.add_argument("--objective", help="only this objective's labels")
    export.set_defaults(func=_export)
    labels.set_defaults(func=lambda args: labels.print_help() or 2)


def _export(args) -> int:
    path = Path(args.store)
    if not path.exists():
        raise ConfigError(f"label store {path} does not exist")
    if path.is_file() and path.stat().st_size == 0:
        raise ConfigError(f"label store {path} is empty")
    if args.out != "-":
        check_output_file(args.out, "--out")
    with LabelStore.open(path) as store:
        rows = store.labels(args.objective)
    out = sys.stdout if args.out == "-" else open(args.out, "w", newline="")
    try:
        if args.format == "json":
            json.dump(rows, out, indent=1)
            out.write("\n")
        else:
            writer = csv.DictWriter(out, fieldnames=LABEL_COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
    except BrokenPipeError:  # e.g. piped into head
        sys.stderr.close()
        return 0
    finally:
        if out is not sys.stdout:
            out.close()
    if args.out != "-":
        print(f"{len(rows)} labels written to {args.out}", file=sys.stderr)
    return 0
