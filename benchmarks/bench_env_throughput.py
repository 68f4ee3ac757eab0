"""Env throughput vs raw mujoco.rollout of the same model and settings, side by side in one process.

    python benchmarks/bench_env_throughput.py --num-envs 1024 --steps 200

Raw: one Rollout call per policy step over preallocated arrays (the physics alone). Env: LocomotionEnv.step
with random actions (physics + observations, rewards, terminations, resets, commands, tensors). Also prints
the peak resident memory of the process.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
import torch

import mapl


def raw_rollout_rate(env, steps: int) -> float:
    """Policy steps/s of bare Rollout calls on the env's own models, state and control buffers."""
    state = env.state.copy()
    ctrl = env.ctrl.copy()
    physics = env.physics  # the C backend's RolloutPhysics
    out_state, out_sensor = physics.out_state.copy(), physics.out_sensor.copy()
    rng = np.random.default_rng(0)
    decim = env.cfg.physics.decimation
    start = time.perf_counter()
    for _ in range(steps):
        ctrl[:] = (env.default_dof_pos + 0.25 * rng.uniform(-1, 1, size=(env.num_envs, 12)))[:, None, :]
        physics.rollout.rollout(
            physics.models,
            physics.datas,
            state,
            ctrl,
            nstep=decim,
            state=out_state,
            sensordata=out_sensor,
            skip_checks=True,
        )
        state[:] = out_state[:, -1]
    return steps * env.num_envs / (time.perf_counter() - start)


def env_rate(env, steps: int) -> float:
    gen = torch.Generator().manual_seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(torch.rand(env.num_envs, 12, generator=gen) * 2 - 1)
    return steps * env.num_envs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--terrain", default="plane")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    env = mapl.make_vec_env(args.terrain, args.num_envs, seed=0)
    env_rate(env, 20)  # warm up
    raws, envs = [], []
    for _ in range(args.repeats):  # interleaved, so background load hits both alike
        raws.append(raw_rollout_rate(env, args.steps))
        envs.append(env_rate(env, args.steps))
    raw, full = float(np.median(raws)), float(np.median(envs))
    result = {
        "terrain": args.terrain,
        "num_envs": args.num_envs,
        "raw_rollout_steps_per_s": round(raw),
        "env_steps_per_s": round(full),
        "ratio": round(full / raw, 3),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "faults": env.fault_count,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
