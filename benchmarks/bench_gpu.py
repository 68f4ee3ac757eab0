"""The warp backend's figures for docs/gpu.md, in one command on a GPU machine (or, as a check, on CPU).

    python benchmarks/bench_gpu.py                                   # CUDA: the full set, about 10 min
    python benchmarks/bench_gpu.py --device cpu --worlds 16 --mapl-worlds 16 --ppo-iterations 2 \
        --walk-minutes 0                                             # a CPU check

Prints one JSON object and writes it to ``--out``:

- ``env``: policy steps/s of ``LocomotionEnv.step`` (physics, observations, rewards, resets) with random
  actions, per terrain (plane, stairs) and world count (1024, 4096, 8192), on the warp backend, with the C
  backend at 1024 for comparison; env steps are policy steps of one robot (4 physics sub-steps each); and
  ``arithmetic_ms_per_step``: the same step with the physics replaced by a stand-in that returns one real step's
  state (``bench_env_throughput.host_only_rate``), i.e. what the env's torch arithmetic costs on the device;
- ``mapl_step``: policy steps/s of the same env at ``--mapl-worlds`` on the plane with MAPL's per-step work
  added, the learned reward (paper-width scorer, per-head prompt inputs) and the trajectory recorder, against
  the env alone, so the cost of scoring every world every step on the device shows;
- ``ppo``: seconds per PPO iteration at the paper preset (4096 envs, 512-256-128) on the plane, median of the
  iterations after the first, from RSL-RL's ``train.log``;
- ``walk``: wall-clock seconds from the start of ``mapl train --method expert --backend warp --preset paper``
  on the plane until linear tracking first reaches 0.7 (``metrics.csv``), or how far it got in
  ``--walk-minutes``.

The device, its name, the versions of mujoco, mujoco-warp, warp and torch go into the JSON with the figures.
"""

from __future__ import annotations

# isort: off
import mapl.sim  # noqa: F401  (first: the passive OpenMP wait `mapl` runs with is read when torch loads)

# isort: on
import argparse
import csv
import json
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from bench_env_throughput import host_only_rate  # benchmarks/ is the script's folder

from mapl.sim.locomotion import make_vec_env

TIMES = re.compile(r"Collection time:\s*([\d.]+)s.*?Learning time:\s*([\d.]+)s", re.S)
TRAIN = [sys.executable, "-c", "import sys; from mapl.cli import main; sys.exit(main())", "train"]


def step_rate(env, steps: int) -> float:
    """Policy steps/s of ``env.step`` under four fixed random actions, after three warm-up steps (the first
    compiles and captures the graph)."""
    gen = torch.Generator().manual_seed(0)
    actions = [(torch.rand(env.num_envs, 12, generator=gen) * 2 - 1).to(env.device) for _ in range(4)]
    for k in range(3):
        env.step(actions[k % 4])
    start = time.perf_counter()
    for k in range(steps):
        env.step(actions[k % 4])
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    return steps * env.num_envs / (time.perf_counter() - start)


def env_rate(terrain: str, worlds: int, backend: str, device: str, steps: int) -> tuple[float, float]:
    """Policy steps/s of the env, and milliseconds per step of everything but the physics."""
    env = make_vec_env(terrain, worlds, seed=0, device=device, **{"physics.backend": backend})
    rate = step_rate(env, steps)
    arithmetic_ms = 1000 * worlds / host_only_rate(env, steps)
    env.close()
    return rate, arithmetic_ms


def mapl_step_rate(worlds: int, device: str, steps: int) -> dict[str, float]:
    """Policy steps/s of the warp env alone and with MAPL's learned reward and trajectory recorder on it."""
    from mapl.config.methods import MaplConfig
    from mapl.methods.mapl import head_inputs, queries_of
    from mapl.rewards.lambdas import LAMBDA_PRESETS, resolve_lambdas
    from mapl.rewards.learned import LearnedReward
    from mapl.rewards.wrapper import RewardWrapper
    from mapl.scoring.model import PreferenceScorer, ScorerConfig
    from mapl.sim.features import STATE_DIM
    from mapl.trajectories.buffer import TrajectoryBuffer
    from mapl.trajectories.recorder import TrajectoryRecorder

    env = RewardWrapper(make_vec_env("plane", worlds, seed=0, device=device, **{"physics.backend": "warp"}))
    scorer = PreferenceScorer(ScorerConfig(input_dim=STATE_DIM, head_inputs=head_inputs(queries_of(MaplConfig()))))
    scorer.normalise_heads(torch.randn(4096, STATE_DIM))
    lam = resolve_lambdas(scorer.objectives, LAMBDA_PRESETS["plane"])
    reward = LearnedReward(scorer, lam, worlds, interval=10, device=env.device, space=env.arr)
    recorder = TrajectoryRecorder(worlds, TrajectoryBuffer(4 * worlds))
    alone = step_rate(env, steps)
    env.reward = reward
    env.step_hooks.append(lambda e: recorder.add(e.record))
    with_mapl = step_rate(env, steps)
    env.close()
    return {"worlds": worlds, "env_steps_per_s": round(alone), "with_mapl_steps_per_s": round(with_mapl),
            "trajectories_recorded": recorder.emitted}  # fmt: skip


def ppo_seconds(device: str, iterations: int, num_envs: int | None) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [*TRAIN, "--method", "expert", "--backend", "warp", "--device", device, "--preset", "paper",
               "--iterations", str(iterations), "--out", str(out), "--no-progress"]  # fmt: skip
        if num_envs:
            cmd += ["--num-envs", str(num_envs)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        times = [(float(c), float(u)) for c, u in TIMES.findall((out / "train.log").read_text())][1:] or [(0, 0)]
    return {"collection_s": statistics.median(c for c, _ in times), "update_s": statistics.median(u for _, u in times),
            "iteration_s": statistics.median(c + u for c, u in times), "iterations_timed": len(times)}  # fmt: skip


def time_to_walk(device: str, minutes: float, num_envs: int | None, target: float = 0.7) -> dict[str, float | None]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [*TRAIN, "--method", "expert", "--backend", "warp", "--device", device, "--preset", "paper",
               "--iterations", "100000", "--out", str(out), "--no-progress"]  # fmt: skip
        if num_envs:
            cmd += ["--num-envs", str(num_envs)]
        start = time.time()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
        best, reached, steps = 0.0, None, 0
        try:
            while time.time() - start < minutes * 60 and proc.poll() is None:
                time.sleep(2)
                if not (out / "metrics.csv").is_file():
                    continue
                rows = list(csv.DictReader((out / "metrics.csv").open()))
                if rows:
                    best = max(best, max(float(r["lin_vel_tracking"]) for r in rows))
                    steps = int(rows[-1]["env_steps"])
                if best >= target:
                    reached = time.time() - start
                    break
        finally:
            proc.terminate()
            proc.wait()
    return {"seconds_to_target": reached, "target": target, "best_tracking": best, "env_steps": steps}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 8192])
    p.add_argument("--terrains", nargs="+", default=["plane", "stairs"])
    p.add_argument("--steps", type=int, default=200, help="timed env steps per figure")
    p.add_argument("--mapl-worlds", type=int, default=4096, help="0: skip the MAPL step figure")
    p.add_argument("--ppo-iterations", type=int, default=6)
    p.add_argument("--ppo-envs", type=int, default=None, help="default: the paper preset's 4096")
    p.add_argument("--walk-minutes", type=float, default=5.0, help="0: skip the time-to-walk run")
    p.add_argument("--out", type=Path, default=Path("bench_gpu.json"))
    args = p.parse_args()

    import mujoco
    import mujoco_warp
    import warp

    result = {
        "device": args.device,
        "device_name": torch.cuda.get_device_name() if args.device.startswith("cuda") else platform.machine(),
        "versions": {
            "mujoco": mujoco.__version__,
            "mujoco_warp": getattr(mujoco_warp, "__version__", "?"),
            "warp": warp.__version__,
            "torch": torch.__version__,
        },  # fmt: skip
        "env": [],
    }
    for terrain in args.terrains:
        c_rate, c_ms = env_rate(terrain, min(args.worlds), "mujoco", "cpu", args.steps)
        result["env"].append({"terrain": terrain, "backend": "mujoco", "worlds": min(args.worlds),
                              "steps_per_s": round(c_rate), "arithmetic_ms_per_step": round(c_ms, 2)})  # fmt: skip
        for worlds in args.worlds:
            rate, ms = env_rate(terrain, worlds, "warp", args.device, args.steps)
            result["env"].append({"terrain": terrain, "backend": "warp", "worlds": worlds, "steps_per_s": round(rate),
                                  "arithmetic_ms_per_step": round(ms, 2)})  # fmt: skip
            print(json.dumps(result["env"][-1]), flush=True)
    if args.mapl_worlds > 0:
        result["mapl_step"] = mapl_step_rate(args.mapl_worlds, args.device, args.steps)
        print(json.dumps({"mapl_step": result["mapl_step"]}), flush=True)
    if args.ppo_iterations > 1:
        result["ppo"] = ppo_seconds(args.device, args.ppo_iterations, args.ppo_envs)
        print(json.dumps({"ppo": result["ppo"]}), flush=True)
    if args.walk_minutes > 0:
        result["walk"] = time_to_walk(args.device, args.walk_minutes, args.ppo_envs)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
