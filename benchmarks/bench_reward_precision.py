"""How far bfloat16 scoring moves the learned reward: the same env steps scored in float32 and in bf16.

    python benchmarks/bench_reward_precision.py --scorer RUN/checkpoints/scorer.pt --terrain waves
    python benchmarks/bench_reward_precision.py            # a freshly initialised CPU-preset scorer

Two ``LearnedReward`` objects (``mapl.reward_precision`` fp32 and bf16) read every step of one rollout (random
actions, N(0, ``--action-std``^2)); prints the bf16 rewards' error against the float32 ones, in units of the
float32 rewards' spread, their correlation and the mean error (a bias would shift what the policy is paid for).
"""

from __future__ import annotations

# isort: off
import mapl.sim  # noqa: F401  (first: the passive OpenMP wait `mapl` runs with is read when torch loads)

# isort: on
import argparse
import copy
import json
from pathlib import Path

import numpy as np
import torch

from mapl.config.methods import MaplConfig
from mapl.methods.mapl import head_inputs, load_scorer, queries_of
from mapl.rewards.lambdas import LAMBDA_PRESETS, resolve_lambdas
from mapl.rewards.learned import LearnedReward
from mapl.rewards.wrapper import RewardWrapper
from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.sim.features import STATE_DIM


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scorer", type=Path, help="a run's checkpoints/scorer.pt (default: an untrained one)")
    parser.add_argument("--terrain", default="plane")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--action-std", type=float, default=0.3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.scorer:
        scorer = load_scorer(args.scorer)
    else:
        arch = {"embed_dim": 128, "ff_dim": 256, "head_inputs": head_inputs(queries_of(MaplConfig()))}
        scorer = PreferenceScorer(ScorerConfig(input_dim=STATE_DIM, **arch)).eval()
        scorer.normalise_heads(torch.randn(4096, STATE_DIM))
    env = RewardWrapper(mapl.make_vec_env(args.terrain, args.num_envs, seed=0))
    lambdas = resolve_lambdas(scorer.objectives, LAMBDA_PRESETS.get(args.terrain, LAMBDA_PRESETS["plane"]))
    rewards = {p: LearnedReward(copy.deepcopy(scorer), lambdas, args.num_envs, interval=10, terminal_potential="zero",
                                precision=p) for p in ("fp32", "bf16")}  # fmt: skip
    env.reward = None  # both read the record of each step; neither is the env's
    gen = torch.Generator().manual_seed(0)
    got: dict[str, list[np.ndarray]] = {p: [] for p in rewards}
    for _ in range(args.steps):
        env.step(torch.randn(args.num_envs, 12, generator=gen) * args.action_std)
        for p, reward in rewards.items():
            got[p].append(np.asarray(reward(env), dtype=np.float64).copy())
    full, half = (np.array(got[p][20:]) for p in ("fp32", "bf16"))  # after the trailing windows have filled
    error = half - full
    print(json.dumps({
        "scorer": str(args.scorer or "untrained cpu preset"),
        "terrain": args.terrain,
        "rewards": int(full.size),
        "reward_std": round(float(full.std()), 5),
        "error_std_over_reward_std": round(float(error.std() / full.std()), 4),
        "mean_error_over_reward_std": round(float(error.mean() / full.std()), 5),
        "correlation": round(float(np.corrcoef(full.ravel(), half.ravel())[0, 1]), 5),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
