"""Cost of the learned reward in the env step, at 1024 envs: expert reward alone vs learned reward replacing it.

    python benchmarks/bench_learned_reward.py --num-envs 1024 --steps 100
    python benchmarks/bench_learned_reward.py --inputs prompt   # each head reads its prompt's features (default)
    python benchmarks/bench_learned_reward.py --reward-threads 1  # score on one thread, as before 2026-12-18d
    python benchmarks/bench_learned_reward.py --arrays torch      # the env's and the reward's arithmetic on torch
    python benchmarks/bench_learned_reward.py --precisions fp32,bf16  # mapl.reward_precision, both interleaved

Also prints each scorer's pass alone over the envs' states (``score_states_ms``).

As in training, the step runs with torch on one thread (``Trainer``'s ``COLLECTION_THREADS``) and the learned
reward scores on ``--reward-threads`` (a run's ``--threads``, 2 by default).

The learned reward runs the scorer once per env per step (``score_states``) on the live state features. Two
scorer sizes: the paper's (embedding 256, feed-forward 512) and the CPU preset's (128, 256). Interleaved
repeats, median reported.
"""

from __future__ import annotations

# isort: off
import mapl.sim  # noqa: F401  (first: the passive OpenMP wait `mapl` runs with is read when torch loads)

# isort: on
import argparse
import json
import time

import numpy as np
import torch

from mapl.config.methods import MaplConfig
from mapl.methods.mapl import head_inputs, queries_of
from mapl.rewards.lambdas import LAMBDA_PRESETS, resolve_lambdas
from mapl.rewards.learned import LearnedReward
from mapl.rewards.wrapper import RewardWrapper
from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.scoring.train import torch_threads
from mapl.sim.features import STATE_DIM
from mapl.training.trainer import COLLECTION_THREADS


def step_time(env, steps: int) -> float:
    gen = torch.Generator().manual_seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(torch.rand(env.num_envs, 12, generator=gen) * 2 - 1)
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--inputs", choices=("all", "prompt"), default="all", help="mapl.scorer_inputs")
    parser.add_argument("--reward-threads", type=int, default=2, help="torch threads while scoring")
    parser.add_argument("--arrays", choices=("numpy", "torch"), default="numpy", help="the env's array space")
    parser.add_argument("--precisions", default="fp32", help="comma-separated mapl.reward_precision values")
    args = parser.parse_args()
    torch.set_num_threads(COLLECTION_THREADS)
    env = RewardWrapper(mapl.make_vec_env("plane", args.num_envs, seed=0, arrays=args.arrays))
    sizes = {"paper (256/512)": {}, "cpu preset (128/256)": {"embed_dim": 128, "ff_dim": 256}}
    rewards = {}
    inputs = None
    if args.inputs == "prompt":
        inputs = head_inputs(queries_of(MaplConfig()))
    precisions = args.precisions.split(",")
    for name, arch in sizes.items():
        scorer = PreferenceScorer(ScorerConfig(input_dim=STATE_DIM, head_inputs=inputs, **arch))
        scorer.normalise_heads(torch.randn(4096, STATE_DIM))
        lam = resolve_lambdas(scorer.objectives, LAMBDA_PRESETS["plane"])
        for precision in precisions:
            key = name if precisions == ["fp32"] else f"{name}, {precision}"
            rewards[key] = LearnedReward(scorer, lam, args.num_envs, interval=10, threads=args.reward_threads,
                                         space=env.arr, precision=precision)  # fmt: skip
    step_time(env, 10)
    times: dict[str, list[float]] = {"expert": [], **{k: [] for k in rewards}}
    for _ in range(args.repeats):
        env.reward = None
        times["expert"].append(step_time(env, args.steps))
        for name, reward in rewards.items():
            env.reward = reward
            times[name].append(step_time(env, args.steps))
    base = float(np.median(times["expert"]))
    out = {
        "num_envs": args.num_envs,
        "inputs": args.inputs,
        "arrays": args.arrays,
        "reward_threads": args.reward_threads,
        "expert_step_ms": round(base * 1e3, 2),
    }
    for name, reward in rewards.items():
        t = float(np.median(times[name]))
        out[name] = {"step_ms": round(t * 1e3, 2), "added_percent": round(100 * (t - base) / base, 1),
                     "score_states_ms": round(score_time(reward, args.num_envs) * 1e3, 2)}  # fmt: skip
    print(json.dumps(out))


def score_time(reward: LearnedReward, num_envs: int, calls: int = 50) -> float:
    """Median seconds of the scorer's pass alone (with the head normalisation) over ``num_envs`` states, on the
    reward's threads and in its precision."""
    states = torch.randn(num_envs, STATE_DIM, generator=torch.Generator().manual_seed(1))
    seconds = []
    with torch.inference_mode(), torch_threads(reward.threads):
        for _ in range(calls):
            start = time.perf_counter()
            reward.heads(states)
            seconds.append(time.perf_counter() - start)
    return float(np.median(seconds[5:]))


if __name__ == "__main__":
    main()
