"""Early learning of runs side by side: tracking at given iterations and the adaptive learning rate.

    python benchmarks/learning_rate_table.py "waves, no scan=runs/cpu/waves/mapl/s0" "waves, scan=runs/scan-s0"

Tracking is the mean linear tracking of the 10 iterations ending at each of ``--at``; the learning rate is the
median of RSL-RL's adaptive one (``Loss/learning_rate`` in the run's TensorBoard files) over iterations
``0 .. --lr-until - 1``. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import csv
import statistics
from pathlib import Path

from tb_scalars import read_scalars


def learning_rates(run: Path) -> dict[int, float]:
    values: dict[int, float] = {}
    for series in read_scalars(run, lambda tag: "learning_rate" in tag.lower()).values():
        values.update(series)
    return values


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="NAME=RUN_DIR")
    p.add_argument("--at", type=int, nargs="+", default=[40, 60, 80])
    p.add_argument("--lr-until", type=int, default=80)
    args = p.parse_args()
    at = " / ".join(str(i) for i in args.at)
    print(f"| run | iterations | tracking at {at} | median learning rate, iterations 0-{args.lr_until - 1} |")
    print("|---|---|---|---|")
    for item in args.runs:
        name, _, path = item.rpartition("=")
        run = Path(path)
        rows = list(csv.DictReader((run / "metrics.csv").open()))
        track = [float(r["lin_vel_tracking"]) for r in rows]
        cells = [f"{statistics.mean(track[max(0, i - 9) : i + 1]):.2f}" if len(track) > i else "-" for i in args.at]
        rates = [v for s, v in learning_rates(run).items() if s < args.lr_until]
        rate = f"{statistics.median(rates):.1e}" if rates else "-"
        print(f"| {name or path} | {len(rows)} | {' / '.join(cells)} | {rate} |")


if __name__ == "__main__":
    main()
