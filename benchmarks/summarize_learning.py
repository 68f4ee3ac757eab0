"""Learning comparison of run folders: time and env steps to a tracking threshold, and the ratio at equal steps.

    python benchmarks/summarize_learning.py runs/expert-plane-s0 runs/expert-plane-s1 ... --threshold 0.7 \
        --plot docs/img/learning_plane.png

Runs named NAME-sSEED are grouped by NAME. For each run: the first iteration whose lin_vel_tracking reaches the
threshold, with its env steps and wall-clock minutes, and the mean over the last ``--window`` iterations. For
each group: mean and standard error over seeds; the first group is the reference for the ratio.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mapl.eval.plots import group_runs, plot_learning_curves, read_metrics


def run_summary(run: Path, threshold: float, window: int) -> dict:
    m = read_metrics(run)
    lin = m["lin_vel_tracking"]
    hit = np.flatnonzero(lin >= threshold)
    out = {
        "run": run.name,
        "iterations": int(len(lin)),
        "env_steps": int(m["env_steps"][-1]),
        "final_lin_vel_tracking": float(lin[-window:].mean()),
        "final_ang_vel_tracking": float(m["ang_vel_tracking"][-window:].mean()),
        "final_base_height": float(m["base_height"][-window:].mean()),
    }
    if hit.size:
        i = int(hit[0])
        out.update(reached_at_iteration=i, reached_env_steps=int(m["env_steps"][i]),
                   reached_minutes=round(float(m["wall_time_s"][i]) / 60, 2))  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--threshold", type=float, default=0.7)
    parser.add_argument("--window", type=int, default=20)
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    groups = group_runs(args.runs)
    report: dict = {"threshold": args.threshold, "groups": {}}
    for name, runs in groups.items():
        rows = [run_summary(r, args.threshold, args.window) for r in runs]
        finals = np.array([r["final_lin_vel_tracking"] for r in rows])
        steps = min(r["env_steps"] for r in rows)
        report["groups"][name] = {
            "runs": rows,
            "final_lin_vel_tracking_mean": float(finals.mean()),
            "final_lin_vel_tracking_se": float(finals.std(ddof=1) / np.sqrt(len(finals))) if len(finals) > 1 else 0.0,
            "env_steps": steps,
        }
    names = list(groups)
    if len(names) > 1:
        ref = report["groups"][names[0]]["final_lin_vel_tracking_mean"]
        report["ratio_to_" + names[0]] = {n: report["groups"][n]["final_lin_vel_tracking_mean"] / ref for n in names}
    print(json.dumps(report, indent=1))
    if args.plot:
        plot_learning_curves(args.runs, args.plot, x="env_steps")
        plot_learning_curves(args.runs, args.plot.with_name(args.plot.stem + "_minutes.png"), x="wall_time_s")
        print(f"plots written to {args.plot} and {args.plot.stem}_minutes.png")


if __name__ == "__main__":
    main()
