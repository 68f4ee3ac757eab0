"""Where a policy's tracking goes: error per command axis and posture, at fixed terrain levels.

    python benchmarks/tracking_by_axis.py RUN_DIR [RUN_DIR ...] [--levels 0,3 --envs 128 --steps 500]

Resets every robot onto each terrain level (on the plane: level 0 only) under the run's own random commands
(the mean action, pushes off) and keeps each robot's first episode. Per level: the mean absolute error of v_x,
v_y and the yaw rate against the command, the squared-error tracking kernel of the xy pair (Legged Gym's
exp(-|e|^2/0.25)), the share that fell, and mean base height, |roll| and |pitch|. The difficulty-weighted
tracking of a run mixes how far it climbs with how well it tracks; this splits the second into axes, so two
runs on the same level can be compared directly. Prints one JSON object per run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from run_rollout import fell, rebuild, rollout_arguments, run_dirs

#: Legged Gym's tracking sigma (m^2/s^2) for the xy kernel.
TRACKING_SIGMA = 0.25


def level_rows(run: Path, levels: list[int], envs: int, steps: int, seed: int, threads: int) -> list[dict]:
    env, _, policy = rebuild(run, envs, seed, threads, stochastic=False, needs_scorer=False)
    rows = []
    for level in levels if env.terrain is not None else [0]:
        obs = env.reset_to_level(level) if env.terrain is not None else env.reset()
        active = np.ones(envs, bool)
        fallen = np.zeros(envs, bool)
        sums = {key: np.zeros(envs) for key in ("vx", "vy", "yaw", "kernel", "height", "roll", "pitch", "steps")}
        for _ in range(steps):
            obs, _, _, _ = env.step(policy(obs))
            rec = env.state_record
            error = np.abs(rec["base_lin_vel"][:, :2] - rec["commands"][:, :2])
            values = {
                "vx": error[:, 0], "vy": error[:, 1],
                "yaw": np.abs(rec["base_ang_vel"][:, 2] - rec["commands"][:, 2]),
                "kernel": np.exp(-np.square(error).sum(axis=1) / TRACKING_SIGMA),
                "height": rec["base_height"], "roll": np.abs(rec["roll"]), "pitch": np.abs(rec["pitch"]),
                "steps": np.ones(envs),
            }  # fmt: skip
            for key, value in values.items():
                sums[key] += np.where(active, value, 0.0)
            fallen |= active & fell(rec)
            active &= ~np.asarray(rec["done"], bool)
            if not active.any():
                break
        up = sums.pop("steps").sum()
        rows.append({"level": level, "fell": float(fallen.mean()), **{k: float(v.sum() / up) for k, v in sums.items()}})
    return rows


def main() -> None:
    parser = rollout_arguments(__doc__, envs=128, steps=500, many=True)
    parser.add_argument("--levels", default="0,3", help="terrain levels, comma-separated (ignored on the plane)")
    args = parser.parse_args()
    levels = [int(x) for x in args.levels.split(",")]
    for run in run_dirs(args):
        rows = level_rows(run, levels, args.envs, args.steps, args.seed, args.threads)
        print(json.dumps({"run_dir": str(run), "envs": args.envs, "steps": args.steps, "levels": rows}))


if __name__ == "__main__":
    main()
