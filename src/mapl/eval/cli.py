"""``mapl eval``: run a trained checkpoint and report the paper's metrics as JSON and a table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mapl.arg_types import non_negative_int, positive_int
from mapl.errors import ConfigError
from mapl.files import check_output_file
from mapl.help_format import DefaultsHelpFormatter
from mapl.run_folder import RunFolder, write_atomic
from mapl.sim.config import BACKENDS


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a run's policy: tracking rewards and the forward-velocity error sweep",
        description=(
            "Roll out a run's latest (or a given) checkpoint deterministically. Reports the linear and angular "
            "velocity tracking rewards (exp kernel, sigma 0.25; difficulty-weighted on uneven terrains), the "
            "walking posture, and the forward-velocity error at fixed commands (20-step windows over 500 steps)."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("run_dir", type=Path, help="run folder (or a checkpoint file inside one)")
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint file (default: the run's latest)")
    p.add_argument("--num-envs", type=positive_int, default=64)
    p.add_argument(
        "--steps", type=positive_int, default=500, help="steps of the tracking rollout and of each sweep point"
    )
    p.add_argument("--commands", default="0.4,0.5,0.6,0.7,0.8,0.9,1.0", help="forward commands (m/s), comma list")
    p.add_argument("--posture-envs", type=non_negative_int, default=16, help="envs of the posture sample (0: none)")
    p.add_argument("--posture-samples", type=positive_int, default=20, help="random steps sampled per posture env")
    p.add_argument(
        "--levels",
        default="0,3,6,9",
        help="uneven terrains: fixed terrain levels for the success table, comma list ('none': skip)",
    )
    p.add_argument(
        "--level-seconds", type=float, default=20.0, help="length of each level's rollout (success: no fall in it)"
    )
    p.add_argument("--backend", choices=BACKENDS, default=None, help="physics backend (default: the run's)")
    p.add_argument("--seed", type=int, default=1234)
    p.add_argument("--out", type=Path, default=None, help="JSON output (default: RUN_DIR/eval.json)")
    p.set_defaults(func=run_eval)

    q = subparsers.add_parser(
        "plot",
        help="learning curves of run folders (mean and standard error over seeds)",
        description="Plot a metric of metrics.csv for run folders; runs named NAME-sSEED are grouped by NAME.",
        formatter_class=DefaultsHelpFormatter,
    )
    q.add_argument("run_dirs", type=Path, nargs="+")
    q.add_argument("--metric", default="lin_vel_tracking")
    q.add_argument("--x", choices=("env_steps", "wall_time_s", "iteration"), default="env_steps")
    q.add_argument("--smooth", type=positive_int, default=5, help="moving-average window (iterations)")
    q.add_argument("--out", type=Path, default=Path("learning_curve.png"))
    q.set_defaults(func=run_plot)


def run_plot(args: argparse.Namespace) -> int:
    from mapl.eval.plots import plot_learning_curves

    check_output_file(args.out, "--out")
    for run in args.run_dirs:
        if not RunFolder(run).metrics.is_file():
            raise ConfigError(f"{run} has no metrics.csv")
    print(f"written to {plot_learning_curves(args.run_dirs, args.out, args.metric, args.x, args.smooth)}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    import torch

    from mapl.eval.metrics import posture_samples, terrain_level_success, tracking_rewards, velocity_error_sweep
    from mapl.sim.locomotion import LocomotionEnv
    from mapl.training import run_dir as rd
    from mapl.training.checkpoints import load_inference_policy, read_checkpoint, resolve_checkpoint

    ckpt, run = resolve_checkpoint(args.checkpoint or args.run_dir)
    run = run or (args.run_dir if args.run_dir.is_dir() else None)
    if run is None:
        raise ConfigError(f"cannot find the run folder (config.yaml) for {args.checkpoint or args.run_dir}")
    try:
        commands = [float(c) for c in args.commands.split(",") if c.strip()]
    except ValueError:
        raise ConfigError(f"--commands must be a comma-separated list of numbers, got {args.commands!r}") from None
    if args.steps < 20:
        raise ConfigError("--steps must be >= 20")
    levels = parse_levels(args.levels)
    if not args.level_seconds > 0:
        raise ConfigError(f"--level-seconds must be positive, got {args.level_seconds}")
    out = check_output_file(args.out or RunFolder(run).evaluation, "--out")
    config = rd.load_config(run)
    read_checkpoint(ckpt)
    env_dict = dict(rd.env_config_to_dict(config.env), num_envs=args.num_envs)
    env_dict["domain_rand"] = dict(env_dict.get("domain_rand", {}), push_robots=False)
    if args.backend:
        env_dict["physics"] = dict(env_dict.get("physics", {}), backend=args.backend)
    device = config.device
    env = LocomotionEnv(rd.env_config_from_dict(env_dict), seed=args.seed, device=device)
    torch.manual_seed(args.seed)
    policy = load_inference_policy(ckpt, env)
    rows = env.cfg.terrain_grid.num_rows
    if levels and env.terrain is not None and max(levels) >= rows:
        raise ConfigError(f"--levels must lie in 0..{rows - 1} for this terrain, got {max(levels)}")
    result = {
        "run_dir": str(run),
        "checkpoint": str(ckpt),
        "terrain": env.cfg.terrain,
        "num_envs": args.num_envs,
        "tracking": tracking_rewards(env, policy, args.steps),
        "velocity_error": velocity_error_sweep(env, policy, commands, steps=args.steps),
    }
    if args.posture_envs > 0:
        env_dict["num_envs"] = args.posture_envs
        posture_env = LocomotionEnv(rd.env_config_from_dict(env_dict), seed=args.seed + 1, device=device)
        posture_policy = load_inference_policy(ckpt, posture_env)
        steps = max(args.steps // 2, args.posture_samples)
        result["posture"] = posture_samples(posture_env, posture_policy, args.posture_samples, steps, args.seed)
    if levels and env.terrain is not None:
        env_dict.update(num_envs=args.num_envs, curriculum=False)
        level_env = LocomotionEnv(rd.env_config_from_dict(env_dict), seed=args.seed + 2, device=device)
        level_policy = load_inference_policy(ckpt, level_env)
        steps = max(1, round(args.level_seconds / level_env.cfg.policy_dt))
        result["levels"] = terrain_level_success(level_env, level_policy, levels, steps)
        result["level_seconds"] = args.level_seconds
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, json.dumps(result, indent=2))  # a kill meanwhile (a stopped sweep) leaves no half of it
    print(format_table(result))
    print(f"written to {out}")
    return 0


def parse_levels(text: str) -> list[int]:
    """``--levels``: a comma list of non-negative integers, or 'none'."""
    if text.strip().lower() in ("", "none"):
        return []
    try:
        levels = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--levels must be a comma-separated list of integers or 'none', got {text!r}") from None
    if any(v < 0 for v in levels):
        raise ConfigError(f"--levels must be >= 0, got {text!r}")
    return levels


def format_table(result: dict) -> str:
    lines = [f"evaluation of {result['checkpoint']} on {result['terrain']} ({result['num_envs']} envs)", ""]
    for key, value in result["tracking"].items():
        lines.append(f"  {key:30s} {value:8.4f}")
    lines += ["", "  command m/s   mean vx   |error| mean   |error| std over envs"]
    for row in result["velocity_error"]:
        lines.append(
            f"  {row['command']:11.2f} {row['mean_vx']:9.3f} {row['abs_error_mean']:14.3f} {row['abs_error_std']:12.3f}"
        )
    mean_err = np.mean([r["abs_error_mean"] for r in result["velocity_error"]])
    lines.append(f"  mean forward-velocity error over the sweep: {mean_err:.3f} m/s")
    if result.get("levels"):
        lines += ["", f"  terrain level   success ({result['level_seconds']:g} s, no fall)   linear / angular tracking"]
        for row in result["levels"]:
            tracking = f"{row['lin_vel_tracking']:.3f} / {row['ang_vel_tracking']:.3f}"
            lines.append(f"  {row['level']:13d} {row['success']:17.0%}   {tracking:>28s}")
    return "\n".join(lines)
