"""``mapl train``: PPO on the Go2 env with a chosen reward method, in a run folder."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mapl.arg_types import non_negative_int, positive_int
from mapl.config.loader import SECTIONS
from mapl.config.methods import METHOD_DEFAULTS
from mapl.config.presets import PRESETS
from mapl.config.run import RunConfig
from mapl.errors import ConfigError, MaplError
from mapl.files import check_output_folder, read_text
from mapl.help_format import DefaultsHelpFormatter
from mapl.methods.registry import METHODS
from mapl.run_folder import RunFolder
from mapl.sim.config import BACKENDS, TERRAINS

if TYPE_CHECKING:  # torch and the simulator load only when a command needs them
    from mapl.training.trainer import Trainer


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a policy with PPO (RSL-RL) in a run folder",
        description=(
            "Train a Go2 locomotion policy with RSL-RL PPO. The run folder gets config.yaml, TensorBoard logs, "
            "metrics.csv, train.log and checkpoints; --resume continues a run from its last finished iteration. "
            "Ctrl-C or SIGTERM stops it at the end of the iteration under way (Ctrl-C again: at once), and --resume "
            "then goes on as if it had never stopped."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument(
        "--method",
        choices=tuple(METHODS),
        default="expert",
        help="reward: expert (the paper's Table), mapl (multi-objective preferences), lapp (one overall "
        "preference, a single-head reward model), llm-reward (a reward function written by the LLM)",
    )
    p.add_argument("--terrain", choices=TERRAINS, default="plane")
    p.add_argument("--num-envs", type=positive_int, default=None, help="parallel robots (default: the preset's)")
    p.add_argument(
        "--iterations", type=non_negative_int, default=300, help="PPO iterations to run (more, with --resume)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/METHOD-TERRAIN-sSEED)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default="cpu",
        help="PPO preset (docs/training.md); 'cpu' also trains blind (no height scan) on uneven terrain",
    )
    p.add_argument("--device", default="cpu", help="torch device for the policy and tensors")
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default=None,
        help="physics: C MuJoCo on CPU threads (the default), or MuJoCo Warp (the warp extra; on --device cuda, "
        "the GPU); overrides env.physics.backend of --config or --set",
    )
    p.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="CPU threads for torch and for MuJoCo's rollout pool (default: torch's choice, 2 for MuJoCo); "
        "give each of several concurrent runs its share of the cores, or they slow each other down",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help=f"YAML file of overrides in the sections {', '.join(SECTIONS)}; --set and the flags win",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override one setting (sections {', '.join(SECTIONS)}), e.g. env.noise.enabled=false or "
        "train.algorithm.learning_rate=5e-4",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    m = p.add_argument_group(
        "MAPL and LAPP (--method mapl/lapp; every field also as --set mapl.KEY=VALUE); --objectives, "
        "--objective-file and --reward-mode also apply to llm-reward"
    )
    m.add_argument(
        "--objectives", default=None, help="comma list of objectives (default: velocity,stability,smoothness)"
    )
    m.add_argument("--objective-file", action="append", default=[], help="objective YAML file (repeatable)")
    m.add_argument("--query", choices=("momq", "mosq", "sosq"), default=None, help="prompting strategy (default momq)")
    lambdas_help = ("aggregation weights, e.g. velocity=1.5,stability=1,smoothness=0.1, or 'paper' for the paper's "
                    "per-terrain weights (default: the shipped per-terrain weights, docs/mapl.md)")  # fmt: skip
    m.add_argument("--lambdas", default=None, help=lambdas_help)
    for flag, text in (
        ("--votes", "K queries per batch, majority vote (default 3)"),
        ("--update-every", "T_P: PPO iterations between scorer updates"),
        ("--initial-pairs", "pairs labelled before PPO starts (default 500)"),
        ("--pairs-per-update", "pairs labelled per scorer update (default 500)"),
        ("--buffer-size", "B: trajectories kept"),
    ):
        m.add_argument(flag, type=positive_int, default=None, help=text)
    m.add_argument(
        "--initial-labels",
        type=Path,
        default=None,
        help="a label store (e.g. another run's labels.sqlite, labelled in 'mapl ui'): its labelled pairs are the "
        "initial round, instead of rolling out and asking the teacher",
    )
    m.add_argument(
        "--reward-mode",
        choices=("potential", "score"),
        default=None,
        help="potential: the paper's r_t = f(s_t) - f(s_{t-1}) (MAPL's default, with a privileged critic); score: "
        "r_t = f(s_t) (LAPP's and LLM Reward's default; docs/mapl.md measures both)",
    )
    c = p.add_argument_group("LLM Reward (--method llm-reward; every field also as --set llm_reward.KEY=VALUE)")
    c.add_argument(
        "--reward-code",
        type=Path,
        default=None,
        help="a hand-written compute_reward(s) file instead of asking the LLM (same checks and sandbox)",
    )
    from mapl.teachers.cli import add_teacher_arguments

    add_teacher_arguments(p)
    p.set_defaults(func=run_train)


def build_run_config(args: argparse.Namespace) -> RunConfig:
    """The resolved config of a new run from the command line, checked before anything is written."""
    from mapl.config.loader import RunRequest, resolve_run_config
    from mapl.sim.physics import require_backend

    request = RunRequest(
        method=args.method,
        terrain=args.terrain,
        preset=args.preset,
        seed=args.seed,
        device=args.device,
        config_file=args.config,
        sets=args.overrides,
        num_envs=args.num_envs,
        backend=args.backend,
        method_flags=method_flags(args) if METHOD_DEFAULTS[args.method].section else {},
    )
    config = resolve_run_config(request)
    require_backend(config.env.physics.backend)
    for section in (config.mapl, config.llm_reward):
        if section is not None:
            _check_objectives(section)
    if config.llm_reward is not None and config.llm_reward.code_file:
        _check_reward_code(config.llm_reward.code_file)
    return config


def method_flags(args: argparse.Namespace) -> dict[str, Any]:
    """The named flags of the preference and code methods, as fields of their config sections (None: not given)."""
    from mapl.arg_types import key_values
    from mapl.teachers.cli import teacher_settings

    flags: dict[str, Any] = {
        "query": args.query,
        "votes": args.votes,
        "update_every": args.update_every,
        "initial_pairs": args.initial_pairs,
        "pairs_per_update": args.pairs_per_update,
        "buffer_size": args.buffer_size,
        "reward_mode": args.reward_mode,
        "teacher": teacher_settings(args),
    }
    if args.initial_labels is not None:
        if not args.initial_labels.is_file():
            raise ConfigError(f"--initial-labels {args.initial_labels}: no label store there")
        flags["initial_labels"] = str(args.initial_labels.resolve())
    if args.reward_code:
        flags["code_file"] = str(args.reward_code.resolve())
    if args.objectives:
        flags["objectives"] = [n.strip() for n in args.objectives.split(",") if n.strip()]
    if args.objective_file:
        flags["objective_files"] = [str(Path(f).resolve()) for f in args.objective_file]
    if args.lambdas:
        paper = args.lambdas.strip() == "paper"
        flags["lambdas"] = "paper" if paper else key_values(args.lambdas.split(","), "--lambdas")
    return flags


def _check_objectives(cfg: Any) -> None:
    """Read the objectives now, so a bad objective file is refused before the run folder is written."""
    from mapl.objectives.spec import load_objectives

    load_objectives(cfg.objectives, cfg.objective_files, cfg.objective_params)


def _check_reward_code(path: str) -> None:
    """The static checks of a hand-written reward function, before the run folder is written."""
    from mapl.methods.llm_reward import FIELD_SHAPES
    from mapl.methods.reward_code import RewardCodeError, validate

    try:
        validate(read_text(path, "reward code file"), FIELD_SHAPES)
    except RewardCodeError as exc:
        raise ConfigError(f"{path}: the reward function was refused: {exc}") from None


def run_train(args: argparse.Namespace) -> int:
    from mapl.sim.locomotion import LocomotionEnv, resolve_device
    from mapl.training import run_dir as rd
    from mapl.training.trainer import Trainer, seed_everything

    resolve_device(args.device)
    run_dir = args.out or Path("runs") / f"{args.method}-{args.terrain}-s{args.seed}"
    if args.resume:
        config = rd.load_config(run_dir)
        _check_resumable(run_dir)
    else:
        if rd.latest_checkpoint(check_output_folder(run_dir, "--out")) is not None:
            raise MaplError(f"{run_dir} already holds a run: pass --resume to continue it, or choose another --out")
        config = build_run_config(args)
        run_dir.mkdir(parents=True, exist_ok=True)
        rd.save_config(run_dir, config)
    note = slow_bf16_note(config)
    if note:
        print(note, file=sys.stderr)
    seed_everything(config.seed)
    env_cfg = config.env_config()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
        env_cfg.physics.num_threads = args.threads
    env = LocomotionEnv(env_cfg, seed=config.seed, device=config.device)
    spec = METHODS[config.method]
    if spec.learned_reward:
        from mapl.methods.mapl import privileged_critic_width
        from mapl.rewards.wrapper import RewardWrapper

        # the method installs its reward before PPO starts; the critic's width is fixed now, with the runner
        env = RewardWrapper(env, critic_width=privileged_critic_width(config))
    trainer = Trainer(run_dir, config, env, resume=args.resume)
    method = spec.build(trainer, config, args.resume, not args.no_progress)
    start = time.time()
    first = trainer.next_iteration
    try:
        with trainer.stop_signals.installed():
            method.start()
            trainer.continue_method(method)
            method.train(args.iterations, show_progress=not args.no_progress)
            trainer.write_continuation(method)
    finally:
        method.close()
    summary = summarize(run_dir, minutes=(time.time() - start) / 60)
    rd.write_summary(run_dir, summary)
    print(format_summary(summary))
    left = args.iterations - (trainer.next_iteration - first)
    if not trainer.stopping or left <= 0:  # a signal during the last iteration: the run ended as asked
        return 0
    print(stopped_note(trainer, run_dir, left), file=sys.stderr)
    return trainer.stop_signals.exit_code


def stopped_note(trainer: Trainer, run_dir: Path, left: int) -> str:
    """What a signal's stop left, and the command that goes on from there."""
    done = trainer.next_iteration
    where = f"after iteration {done - 1}" if done else "before the first PPO iteration"
    if not trainer.folder.latest.is_file():
        return f"mapl: {trainer.stop_signals.name}: stopped {where}, with no checkpoint to resume from"
    how = "exactly" if trainer.folder.continuation.is_file() else "with every env starting a new episode"
    return (f"mapl: {trainer.stop_signals.name}: stopped {where}; to go on {how} from there: "
            f"mapl train --resume --out {run_dir} --iterations {left}")  # fmt: skip


def native_bf16() -> bool | None:
    """Whether this CPU multiplies bfloat16 natively (AVX-512 BF16 or AMX); None when torch cannot say."""
    import torch

    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without these probes
        return None


def slow_bf16_note(config: RunConfig) -> str | None:
    """One line when a run asks for bfloat16 products on a CPU that would emulate them (slower than float32)."""
    asked = []
    if config.train.get("algorithm", {}).get("use_mixed_precision"):
        asked.append("train.algorithm.use_mixed_precision")
    if config.mapl is not None and config.mapl.scorer_train.get("precision") == "bf16":
        asked.append("mapl.scorer_train.precision=bf16")
    if config.mapl is not None and config.mapl.reward_precision == "bf16":
        asked.append("mapl.reward_precision=bf16")
    if not asked or not config.device.startswith("cpu") or native_bf16() is not False:
        return None
    return (f"mapl: note: {' and '.join(asked)} on a CPU without native bfloat16 (AVX-512 BF16 or AMX): "
            "bf16 is emulated here and slower than float32")  # fmt: skip


def _check_resumable(run_dir: Path) -> None:
    """Refuse a missing or damaged checkpoint before the run folder is touched."""
    from mapl.training import run_dir as rd
    from mapl.training.checkpoints import read_checkpoint

    ckpt = rd.latest_checkpoint(run_dir)
    if ckpt is None:
        raise MaplError(f"--resume: no checkpoint {run_dir / rd.CHECKPOINT_DIR / rd.LATEST}")
    read_checkpoint(ckpt)


def summarize(run_dir: Path, minutes: float, window: int = 10) -> dict[str, Any]:
    """Final metrics: means over the last ``window`` iterations of metrics.csv."""
    import csv

    path = RunFolder(run_dir).metrics
    rows = list(csv.DictReader(path.open())) if path.is_file() else []
    tail = rows[-window:]
    keys = (
        "lin_vel_tracking",
        "ang_vel_tracking",
        "lin_vel_tracking_weighted",
        "ang_vel_tracking_weighted",
        "base_height",
        "terrain_level",
        "expert_reward",
    )
    summary: dict[str, Any] = {
        "run_dir": str(run_dir),
        "iterations": len(rows),
        "session_minutes": round(minutes, 2),
    }
    if tail:
        summary.update({k: round(sum(float(r[k]) for r in tail) / len(tail), 4) for k in keys if k in tail[0]})
        summary["env_steps"] = int(tail[-1]["env_steps"])
        summary["wall_time_min"] = round(float(tail[-1]["wall_time_s"]) / 60, 2)
        summary["faults"] = int(sum(float(r["faults"]) for r in rows))
    return summary


def format_summary(summary: dict[str, Any]) -> str:
    lines = ["", "== training summary (means over the last 10 iterations) =="]
    for key, value in summary.items():
        lines.append(f"  {key:28s} {value}")
    lines.append(f"run written to: {summary['run_dir']}")
    return "\n".join(lines) + "\n" + json.dumps(summary)
