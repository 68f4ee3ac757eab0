"""Where a policy falls: falls per robot-minute and forward-velocity ratio by commanded forward velocity.

    python benchmarks/falls_by_command.py RUN_DIR [RUN_DIR ...] [--envs 256 --steps 600 --deterministic]

Rolls out each run's policy under the run's own random commands (actions sampled as in training unless
``--deterministic``; pushes off) and bins every step by the commanded v_x. Per bin: the share of env time spent
there, falls per robot-minute and mean v_x over mean command. A fall resets the robot and draws a new command,
so a policy that falls at once under some commands spends little time there, and the trajectories the teacher is
shown (whole 1.2 s windows) hold almost none of them: the scorer cannot learn what it is never shown. Prints one
JSON object per run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from run_rollout import fell, rebuild, roll_out, rollout_arguments, run_dirs

BINS = np.linspace(-1.0, 1.0, 11)


def record_commands(run: Path, envs: int, steps: int, seed: int, threads: int, stochastic: bool) -> dict:
    """Per step (T, N): commanded v_x, v_x, and whether the robot fell there."""
    env, _, policy = rebuild(run, envs, seed, threads, stochastic, needs_scorer=False)

    def read(env) -> dict[str, np.ndarray]:
        record = env.state_record
        return {"command": record["commands"][:, 0], "vx": record["base_lin_vel"][:, 0], "fell": fell(record)}

    return {**roll_out(env, policy, steps, read), "dt": env.dt}


def by_command(data: dict[str, np.ndarray]) -> list[dict[str, float]]:
    command, minutes_per_step = data["command"], float(data["dt"]) / 60.0
    index = np.clip(np.digitize(command, BINS) - 1, 0, len(BINS) - 2)
    rows = []
    for b in range(len(BINS) - 1):
        held = index == b
        steps = int(held.sum())
        ratio = float(data["vx"][held].mean() / command[held].mean()) if steps else float("nan")
        falls = float(data["fell"][held].sum() / max(steps * minutes_per_step, 1e-9))
        rows.append({"command_from": float(BINS[b]), "command_to": float(BINS[b + 1]), "share": steps / command.size,
                     "falls_per_robot_min": falls, "vx_over_command": ratio})  # fmt: skip
    return rows


def main() -> None:
    parser = rollout_arguments(__doc__, envs=256, steps=600, many=True)
    parser.add_argument("--deterministic", action="store_true", help="the actor's mean action, as in mapl eval")
    args = parser.parse_args()
    for run in run_dirs(args):
        data = record_commands(run, args.envs, args.steps, args.seed, args.threads, not args.deterministic)
        head = {"run_dir": str(run), "envs": args.envs, "steps": args.steps, "deterministic": args.deterministic}
        print(json.dumps({**head, "bins": by_command(data)}))


if __name__ == "__main__":
    main()
