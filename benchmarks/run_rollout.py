"""A MAPL run's env, learned reward and policy, rebuilt for an offline rollout (the benchmarks that study it).

The env is the run's own (terrain, curriculum, commands) with pushes off and ``threads`` physics threads; the
reward is the run's last scorer with its lambdas, in score mode, so ``reward(env)`` is sigma of each state (None for
a run without a scorer, such as the expert's).
"""

from __future__ import annotations

# isort: off
import mapl.sim  # noqa: F401  (first: the passive OpenMP wait `mapl` runs with is read when torch loads)

# isort: on
import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapl.methods.mapl import load_scorer
from mapl.rewards.lambdas import aggregation_weights
from mapl.rewards.learned import LearnedReward
from mapl.run_folder import RunFolder
from mapl.sim.locomotion import LocomotionEnv
from mapl.training import run_dir as rd
from mapl.training.checkpoints import load_inference_policy


def rebuild(
    run: Path, envs: int, seed: int, threads: int, stochastic: bool = False, needs_scorer: bool = True
) -> tuple[Any, Any, Any]:
    """(env, reward, policy) of ``run`` for ``envs`` robots; torch and the physics on ``threads`` threads. The
    reward is None for a run without a scorer unless ``needs_scorer``, which refuses such a run."""
    torch.set_num_threads(threads)
    config = rd.load_config(run)
    env_dict = dict(rd.env_config_to_dict(config.env), num_envs=envs)
    env_dict["physics"] = dict(env_dict.get("physics", {}), num_threads=threads)
    env_dict["domain_rand"] = dict(env_dict.get("domain_rand", {}), push_robots=False)
    env = LocomotionEnv(rd.env_config_from_dict(env_dict), seed=seed)
    policy = load_inference_policy(run, env, stochastic=stochastic)
    if not RunFolder(run).scorer.exists():
        if needs_scorer:
            raise SystemExit(f"{run} has no scorer: this benchmark needs a MAPL or LAPP run")
        return env, None, policy
    cfg = config.mapl
    scorer = load_scorer(RunFolder(run).scorer)
    lambdas = aggregation_weights(scorer.objectives, cfg.lambdas, env.cfg.terrain)
    reward = LearnedReward(scorer, lambdas, envs, cfg.horizon // cfg.states, mode="score")
    return env, reward, policy


def rollout_arguments(description: str, envs: int, steps: int, many: bool = False) -> argparse.ArgumentParser:
    """The command line the rollout benchmarks share: RUN_DIR (more of them if ``many``), --envs, --steps,
    --seed, --threads."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    if many:
        parser.add_argument("more_runs", type=Path, nargs="*", help="further run folders, rolled out the same way")
    parser.add_argument("--envs", type=int, default=envs)
    parser.add_argument("--steps", type=int, default=steps)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    return parser


def run_dirs(args: argparse.Namespace) -> list[Path]:
    """Every run folder named on a ``many`` command line, in order."""
    return [args.run_dir, *getattr(args, "more_runs", [])]


def roll_out(env: Any, policy: Any, steps: int, read: Callable[[Any], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """``steps`` steps of ``policy`` from the env's current state; ``read(env)`` after each step, stacked (T, ...)."""
    obs = env.get_observations()
    rows = []
    for _ in range(steps):
        obs, _, _, _ = env.step(policy(obs))
        rows.append({key: np.array(value, copy=True) for key, value in read(env).items()})
    return {key: np.stack([row[key] for row in rows]) for key in rows[0]}


def fell(record: Any) -> np.ndarray:
    """(N,) True where the robot's episode ended this step by a termination, not a time-out."""
    return np.asarray(record["done"], bool) & ~np.asarray(record["time_out"], bool)
