"""What a fall is worth under a MAPL run's learned reward: sigma before falls against sigma while up.

    python benchmarks/fall_incentive.py RUN_DIR [--envs 128 --steps 500 --threads 1 --deterministic]

Rolls out the run's policy (actions sampled as in training unless ``--deterministic``; pushes off; the run's
terrain and curriculum) with its last scorer,
sigma normalised as in training (each head z-scored over the buffer, the run's lambdas). With
``terminal_potential=zero`` a fall ends in potential 0, so after it the robot "earns" 0 per step for ever, which
is what a state with sigma = 0 earns; staying up is worth more only where the states ahead score above 0.
Reports the mean and quantiles of sigma over the states of robots that stay up, sigma in the last state before
each fall, the share of falls whose step reward (0 - sigma(s_{T-1})) is positive, and the falls per
robot-minute of the rollout. Prints one JSON object.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from run_rollout import fell, rebuild, roll_out, rollout_arguments


def record_sigma(run: Path, envs: int, steps: int, seed: int, threads: int, stochastic: bool) -> dict[str, np.ndarray]:
    """Per step (T, N): sigma of the state reached, whether the robot fell there, whether it timed out."""
    env, reward, policy = rebuild(run, envs, seed, threads, stochastic)

    def read(env) -> dict[str, np.ndarray]:  # the record is written before any reset: sigma of s_t itself
        return {"sigma": reward(env), "fell": fell(env.state_record), "time_out": env.state_record["time_out"]}

    return {**roll_out(env, policy, steps, read), "dt": env.dt}


def analyse(data: dict[str, np.ndarray]) -> dict[str, float]:
    sigma, fallen = data["sigma"], data["fell"]
    up = ~fallen & ~data["time_out"].astype(bool)
    before = np.zeros_like(fallen)
    before[:-1] = fallen[1:]  # the state one step before a fall: the fall step's reward is 0 - sigma there
    falls = int(fallen.sum())
    out = {
        "falls": falls,
        "falls_per_robot_min": falls / (sigma.size * float(data["dt"]) / 60.0),
        "sigma_up_mean": float(sigma[up].mean()),
        "sigma_up_std": float(sigma[up].std()),
        **{f"sigma_up_q{q:02d}": float(np.quantile(sigma[up], q / 100)) for q in (5, 25, 50, 75, 95)},
    }
    if falls:
        out["sigma_before_fall_mean"] = float(sigma[before].mean())
        out["share_of_falls_paid_positive"] = float((sigma[before] < 0).mean())
        out["sigma_at_fall_mean"] = float(sigma[fallen].mean())
    return out


def main() -> None:
    parser = rollout_arguments(__doc__, envs=128, steps=500)
    parser.add_argument("--deterministic", action="store_true", help="the actor's mean action, as in mapl eval")
    args = parser.parse_args()
    data = record_sigma(args.run_dir, args.envs, args.steps, args.seed, args.threads, not args.deterministic)
    head = {"run_dir": str(args.run_dir), "envs": args.envs, "steps": args.steps, "deterministic": args.deterministic}
    print(json.dumps({**head, **analyse(data)}, indent=2))


if __name__ == "__main__":
    main()
