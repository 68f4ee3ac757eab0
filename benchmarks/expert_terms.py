"""What the expert reward's terms pay a run's policy, whatever reward it was trained on.

    python benchmarks/expert_terms.py "stairs, LLM Reward=runs/cpu/stairs/llm-reward/s0" "stairs, expert=..." --last 50

The env computes every expert term on every step of every method (``Episode_Reward/TERM`` in the run's
TensorBoard files: the episode's sum of the scaled, dt-weighted term over the episode length, Legged Gym's
convention, so per second of a full episode). Per run, the mean over the last ``--last`` iterations of each
term, the positive and negative sums and their total before the ``only_positive_rewards`` clip. A policy whose
penalties outweigh its tracking is one the expert reward pays about nothing, however well it walks.
Prints a Markdown table, terms down, runs across.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from tb_scalars import read_scalars

PREFIX = "Episode_Reward/"


def term_means(run: Path, last: int) -> dict[str, float]:
    """Mean of each expert term over the run's last ``last`` logged iterations."""
    series = read_scalars(run, lambda tag: tag.startswith(PREFIX))
    if not series:
        raise SystemExit(f"{run}: no {PREFIX}* scalars (no TensorBoard files in the run folder?)")
    out = {}
    for tag, values in series.items():
        steps = sorted(values)[-last:]
        out[tag.removeprefix(PREFIX)] = statistics.mean(values[s] for s in steps)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="NAME=RUN_DIR")
    p.add_argument("--last", type=int, default=50, help="iterations averaged, from the end (default: 50)")
    args = p.parse_args()
    names, tables = [], []
    for item in args.runs:
        name, _, path = item.rpartition("=")
        names.append(name or path)
        tables.append(term_means(Path(path), args.last))
    terms = list(dict.fromkeys(t for table in tables for t in table))
    print(f"| expert term (per second, last {args.last} iterations) | " + " | ".join(names) + " |")
    print("|---" * (len(names) + 1) + "|")
    for term in terms:
        print(f"| {term} | " + " | ".join(f"{t.get(term, float('nan')):+.3f}" for t in tables) + " |")
    for label, keep in (("positive terms", lambda v: v > 0), ("negative terms", lambda v: v < 0)):
        sums = [sum(v for v in t.values() if keep(v)) for t in tables]
        print(f"| **{label}** | " + " | ".join(f"{s:+.3f}" for s in sums) + " |")
    print("| **total, before the clip at 0** | " + " | ".join(f"{sum(t.values()):+.3f}" for t in tables) + " |")


if __name__ == "__main__":
    main()
