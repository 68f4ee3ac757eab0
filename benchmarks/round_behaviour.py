"""What each scorer round of a MAPL run was shown: the behaviour in the trajectories its pairs were drawn from.

    python benchmarks/round_behaviour.py RUN [RUN ...]

Per round (from the run's label store), over the labelled trajectories: the mean forward-velocity error
|cmd_x - v_x|, the share commanded at least 0.3 m/s forward or back and, of those, the share that follow the
command (v_x in its direction at half its size or more), the share commanded 0.8 m/s or more forward (a tenth
under uniform commands; a policy that falls at once under them leaves few: benchmarks/falls_by_command.py), and
the share cut by a termination. A velocity head can only learn "walk at the command" from rounds that hold
trajectories that do.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mapl.store.label_store import LabelStore


def round_rows(run: Path) -> list[dict[str, float]]:
    rows = []
    with LabelStore.open(run / "labels.sqlite") as store:
        for rnd in store.rounds():
            _, a, b = store.pairs(round=rnd)
            ids = np.unique(np.concatenate([a, b]))
            feats = store.features(ids)
            vx = feats["lin_vel_xy"][..., 0].mean(axis=1)
            cmd = feats["commands"][..., 0].mean(axis=1)
            ended = [store.trajectory_meta(int(i))["terminal"] for i in ids]
            moving = np.abs(cmd) >= 0.3
            follows = vx[moving] * np.sign(cmd[moving]) >= 0.5 * np.abs(cmd[moving])
            rows.append({"round": rnd, "trajectories": len(ids), "error": float(np.abs(cmd - vx).mean()),
                         "commanded": float(moving.mean()), "follows": float(follows.mean()) if moving.any() else 0.0,
                         "fast_forward": float((cmd >= 0.8).mean()),
                         "terminal": float(np.mean(ended))})  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    for run in args.runs:
        print(run)
        print("  round  trajectories  vx error  commanded  follow it  >= 0.8 fwd  terminal")
        for r in round_rows(run):
            print(f"  {r['round']:5d}  {r['trajectories']:12d}  {r['error']:8.2f}  {r['commanded']:9.0%}  "
                  f"{r['follows']:9.0%}  {r['fast_forward']:10.0%}  {r['terminal']:8.0%}")  # fmt: skip


if __name__ == "__main__":
    main()
