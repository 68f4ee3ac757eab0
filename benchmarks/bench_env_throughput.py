"""Env throughput vs raw mujoco.rollout of the same model and settings, side by side in one process.

    python benchmarks/bench_env_throughput.py --num-envs 1024 --steps 200 [--arrays torch]

Raw: one Rollout call per policy step over preallocated arrays (the physics alone). Env: LocomotionEnv.step
with random actions (physics + observations, rewards, terminations, resets, commands, tensors). Host only: the
same env steps with the physics replaced by a stand-in that hands back the states and sensors of one real step
(clock advanced), so what is timed is everything the env does besides the physics: in numpy, or with ``--arrays
torch`` in torch on CPU tensors (the code the Warp backend runs on its device). Also prints the peak resident
memory of the process.
"""

from __future__ import annotations

# isort: off
import mapl.sim  # noqa: F401  (first: the passive OpenMP wait `mapl` runs with is read when torch loads)

# isort: on
import argparse
import json
import resource
import time

import numpy as np
import torch

from mapl.sim.arrays import host
from mapl.sim.locomotion import ROLLOUT_CLOCK
from mapl.sim.physics import ST_TIME


def raw_rollout_rate(env, steps: int) -> float:
    """Policy steps/s of bare Rollout calls on the env's own models, state and control buffers."""
    state = host(env.state).copy()
    ctrl = host(env.ctrl).copy()
    physics = getattr(env.physics, "physics", env.physics)  # the C backend's RolloutPhysics (inside TorchOnHost)
    default_dof_pos = host(env.default_dof_pos)
    out_state, out_sensor = physics.out_state.copy(), physics.out_sensor.copy()
    rng = np.random.default_rng(0)
    decim = env.cfg.physics.decimation
    start = time.perf_counter()
    for _ in range(steps):
        ctrl[:] = (default_dof_pos + 0.25 * rng.uniform(-1, 1, size=(env.num_envs, 12)))[:, None, :]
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


def host_only_rate(env, steps: int) -> float:
    """Policy steps/s of ``env.step`` when the physics costs nothing: each call returns one real step's states and
    sensors with the clock advanced, so no env faults and the robots stay where that step left them."""
    physics = env.physics
    state, sensor = physics.step(env.state, env.ctrl)
    state, sensor = env.arr.copy(state), env.arr.copy(sensor)
    state[:, ST_TIME] = ROLLOUT_CLOCK + env.cfg.physics.decimation * env.cfg.physics.sim_dt

    class StandIn:
        def step(self, _state, _ctrl):
            return env.arr.copy(state), env.arr.copy(sensor)

    env.physics, faults = StandIn(), env.fault_count
    try:
        rate = env_rate(env, steps)
    finally:
        env.physics = physics
    if env.fault_count != faults:
        raise RuntimeError("the stand-in physics made the env fault: the host-only figure would time resets")
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--terrain", default="plane")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--arrays", choices=("numpy", "torch"), default="numpy", help="the env's arithmetic")
    args = parser.parse_args()
    env = mapl.make_vec_env(args.terrain, args.num_envs, seed=0, arrays=args.arrays)
    env_rate(env, 20)  # warm up
    raws, envs, hosts = [], [], []
    for _ in range(args.repeats):  # interleaved, so background load hits all alike
        raws.append(raw_rollout_rate(env, args.steps))
        envs.append(env_rate(env, args.steps))
        hosts.append(host_only_rate(env, args.steps))
    raw, full, host_rate = float(np.median(raws)), float(np.median(envs)), float(np.median(hosts))
    result = {
        "terrain": args.terrain,
        "num_envs": args.num_envs,
        "arrays": args.arrays,
        "raw_rollout_steps_per_s": round(raw),
        "env_steps_per_s": round(full),
        "ratio": round(full / raw, 3),
        "host_only_steps_per_s": round(host_rate),
        "host_ms_per_step": round(1000 * args.num_envs / host_rate, 2),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "faults": env.fault_count,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
