"""``mapl accuracy``: the paper's ranking-accuracy table (Table II) for any teacher.

Rolls out pairs of trajectories, labels them with SOSQ, MOSQ, MOMQ (MAPL) and LAPP queries, and reports how often
each label agrees with the expert reward (split per objective for the multi-objective strategies; see
:mod:`mapl.eval.ranking`). Labels and every reply go to ``--out/labels.sqlite`` and the rollout to
``--out/rollout.npz``: a rerun with the same settings rolls out nothing and asks the teacher nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from mapl.arg_types import non_negative_int, positive_int
from mapl.errors import ConfigError, MaplError
from mapl.eval import ranking
from mapl.files import check_output_folder
from mapl.help_format import DefaultsHelpFormatter
from mapl.run_folder import RunFolder
from mapl.store.label_store import LabelStore
from mapl.teachers.cli import add_teacher_arguments, teacher_settings
from mapl.teachers.factory import make_teacher
from mapl.teachers.labeler import LabelSettings
from mapl.trajectories.recorder import DEFAULT_HORIZON, DEFAULT_STATES

STORE_FILE = RunFolder.STORE
ROLLOUT_FILE = RunFolder.ROLLOUT
RESULT_FILE = "accuracy.json"
RULE_NOTE = (
    "the offline rule teacher, not an LLM: its mistake rates are calibrated to the paper's Table II, so landing "
    "near the paper checks the pipeline and is not a result"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "accuracy",
        help="ranking accuracy of SOSQ, MOSQ, MOMQ (MAPL) and LAPP against the expert reward (paper Table II)",
        description=(
            "Roll out trajectory pairs (H steps, M states), label them with each query strategy and report how often "
            "the labels agree with the expert reward: the full reward for SOSQ and LAPP, its velocity, stability and "
            "smoothness parts for MOSQ and MOMQ. Any teacher: the offline rule teacher by default, an LLM with "
            "--llm-base-url. Replies are cached in OUT/labels.sqlite, so a rerun costs nothing."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--pairs", type=positive_int, default=100, help="trajectory pairs")
    p.add_argument("--seed", type=int, default=0, help="env, policy, noise and pairing seed")
    p.add_argument("--votes", type=positive_int, default=3, help="K samples per batch, majority vote")
    p.add_argument(
        "--strategies", default=",".join(ranking.STRATEGIES), help="comma list of " + ", ".join(ranking.STRATEGIES)
    )
    p.add_argument("--num-envs", type=positive_int, default=None, help="envs to roll out; None: 2 x pairs")
    p.add_argument("--run", help="run folder or checkpoint whose policy rolls out; None: a fresh RSL-RL actor")
    p.add_argument(
        "--action-noise",
        type=float,
        default=1.0,
        help="per-env Gaussian action noise, std drawn uniformly from [0, this]",
    )
    p.add_argument(
        "--pairing",
        choices=("random", "matched"),
        default="random",
        help="random disjoint pairs, or partners with similar commands (as the MAPL loop)",
    )
    p.add_argument("--warmup", type=non_negative_int, default=0, help="env steps rolled out before recording starts")
    p.add_argument(
        "--tie-tolerance",
        type=float,
        default=0.0,
        help="relative expert-reward difference below which the expert says 'equal'",
    )
    p.add_argument(
        "--assign",
        action="append",
        default=[],
        metavar="TERM=OBJECTIVE",
        help="move an expert term to another objective, e.g. collision=stability (repeatable)",
    )
    p.add_argument("--horizon", type=positive_int, default=DEFAULT_HORIZON, help="steps per trajectory (H)")
    p.add_argument("--states", type=positive_int, default=DEFAULT_STATES, help="downsampled states (M)")
    p.add_argument("--batch-size", type=positive_int, default=20, help="pairs per request")
    p.add_argument("--max-reasks", type=non_negative_int, default=2, help="follow-ups after an unusable reply")
    p.add_argument("--out", type=Path, default=Path("runs/accuracy"), help="folder for labels, rollout and JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_teacher_arguments(p)
    p.set_defaults(func=run_accuracy)


def _strategies(text: str) -> list[str]:
    names = [s.strip().lower() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in ranking.STRATEGIES]
    if unknown or not names:
        raise ConfigError(f"--strategies: unknown {unknown or text!r}; choose from {', '.join(ranking.STRATEGIES)}")
    return list(dict.fromkeys(names))


def _split(items: list[str]) -> dict[str, tuple[str, ...]]:
    moves = {}
    for item in items:
        term, sep, objective = item.partition("=")
        if not sep:
            raise ConfigError(f"--assign {item!r} must look like TERM=OBJECTIVE")
        moves[term.strip()] = objective.strip()
    try:
        return ranking.reassign(ranking.EXPERT_SPLIT, moves)
    except ValueError as exc:
        raise ConfigError(f"--assign: {exc}") from None


def _describe_teacher(teacher: Any, settings: dict) -> str:
    if settings["kind"] == "rule":
        rates = settings.get("error_rates") or {}
        given = ", ".join(f"{k}={v:g}" for k, v in rates.items())
        rates_text = given if "all" in rates else "the paper's Table II" + (f", except {given}" if given else "")
        return f"rule-teacher (error rates: {rates_text}; sample flips {settings['sample_flip_rate']:g}): {RULE_NOTE}"
    return f"LLM {teacher.model} at {settings.get('base_url') or 'the default OpenAI endpoint'}"


def _make_env(args: argparse.Namespace) -> tuple[Any, dict | None, str]:
    """The env (the run's own env config with --run, else the plane), the run's PPO config, the policy source."""
    from mapl.sim.locomotion import LocomotionEnv
    from mapl.training import run_dir as rd
    from mapl.training.checkpoints import resolve_checkpoint

    num_envs = args.num_envs or 2 * args.pairs
    train_cfg, source = None, "a fresh RSL-RL actor (seeded initial weights)"
    if args.run:
        ckpt, run = resolve_checkpoint(args.run)
        source = f"the policy of {ckpt}"
        if run is not None:
            config = rd.load_config(run)
            train_cfg = config.train
            env_dict = dict(rd.env_config_to_dict(config.env), num_envs=num_envs)
            env_dict.pop("rewards", None)  # the reference is the paper's expert reward, whatever the run trained on
            env_dict["physics"] = dict(env_dict.get("physics", {}), num_threads=1)
            return LocomotionEnv(rd.env_config_from_dict(env_dict), seed=args.seed), train_cfg, source
    import mapl

    try:
        env = mapl.make_vec_env("plane", num_envs, seed=args.seed, **{"physics.num_threads": 1})
    except ModuleNotFoundError as exc:
        raise MaplError(f"the simulation environment is not available in this build ({exc})") from None
    return env, train_cfg, source


def _rollout(args: argparse.Namespace, store: LabelStore) -> dict[str, Any]:
    """Roll out, pick the pairs, register them in the store; returns what ``rollout.npz`` holds."""
    import torch

    from mapl.training.checkpoints import load_inference_policy

    torch.set_num_threads(1)
    started = time.perf_counter()
    env, train_cfg, source = _make_env(args)
    try:
        if args.run:
            base = load_inference_policy(args.run, env)
        else:
            base = ranking.initial_policy(env, args.seed, train_cfg)
        policy, _ = ranking.noisy_policy(base, env.num_envs, args.action_noise, args.seed)
        known = store.trajectory_ids()
        first_id = int(known.max()) + 1 if len(known) else 0
        batch, sums, terms = ranking.roll_out(
            env, policy, 2 * args.pairs, args.horizon, args.states, first_id, args.warmup, progress=not args.no_progress
        )
        terrain, steps = env.cfg.terrain, env.common_step_counter
    finally:
        env.close()
    if len(batch) < 2 * args.pairs:
        raise MaplError(
            f"only {len(batch)} trajectories of {args.horizon} steps recorded, {2 * args.pairs} needed: "
            "use more --num-envs"
        )
    rng = np.random.default_rng([args.seed, 11])
    pos = ranking.choose_pairs(batch.features["commands"].mean(axis=1), args.pairs, rng, args.pairing)
    store.add_trajectories(batch.take(np.unique(pos)), source=f"mapl accuracy seed={args.seed}")
    traj = batch.ids[pos]
    pair_ids = store.add_pairs(traj[:, 0], traj[:, 1])
    return {
        "pair_ids": pair_ids,
        "traj": traj,
        "sums": sums[pos],  # (pairs, 2, terms)
        "terms": list(terms),
        "info": {
            "policy": source,
            "terrain": terrain,
            "env_steps": int(steps),
            "trajectories": len(batch),
            "seconds": round(time.perf_counter() - started, 2),
        },
    }


def _fingerprint(args: argparse.Namespace) -> dict[str, Any]:
    keys = ("pairs", "seed", "num_envs", "run", "action_noise", "pairing", "warmup", "horizon", "states")
    return {k: getattr(args, k) for k in keys}


def _save_rollout(path: Path, data: dict[str, Any], fingerprint: dict) -> None:
    meta = {"settings": fingerprint, "terms": data["terms"], "info": data["info"]}
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, pair_ids=data["pair_ids"], traj=data["traj"], sums=data["sums"], meta=np.array(json.dumps(meta)))
    os.replace(tmp, path)


def _load_rollout(path: Path, fingerprint: dict, store: LabelStore) -> dict[str, Any] | None:
    """The saved rollout when it was made with the same settings and its pairs are in the store."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in ("pair_ids", "traj", "sums")}
            meta = json.loads(str(f["meta"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # damaged: rolled out again
        return None
    if meta.get("settings") != fingerprint:
        return None
    ids, a, b = store.pairs()
    stored = {int(p): (int(x), int(y)) for p, x, y in zip(ids, a, b, strict=True)}
    if any(stored.get(int(p)) != (int(x), int(y)) for p, (x, y) in zip(data["pair_ids"], data["traj"], strict=True)):
        return None
    return {**data, "terms": meta["terms"], "info": {**meta["info"], "reused": True}}


def run_accuracy(args: argparse.Namespace) -> int:
    from mapl.training.checkpoints import check_checkpoint

    if args.action_noise < 0 or args.tie_tolerance < 0:
        raise ConfigError("--action-noise and --tie-tolerance must be >= 0")
    if args.horizon < args.states or args.horizon % args.states:
        raise ConfigError(f"--horizon ({args.horizon}) must be a multiple of --states ({args.states})")
    strategies = [ranking.STRATEGIES[s] for s in _strategies(args.strategies)]
    split = _split(args.assign)
    settings = teacher_settings(args)
    teacher = make_teacher(settings)
    described = _describe_teacher(teacher, settings)
    if args.run:
        check_checkpoint(args.run)
    check_output_folder(args.out, "--out").mkdir(parents=True, exist_ok=True)
    fingerprint = _fingerprint(args)
    label_settings = LabelSettings(
        votes=args.votes, batch_size=args.batch_size, max_reasks=args.max_reasks, progress=not args.no_progress
    )
    with LabelStore.open(args.out / STORE_FILE) as store:
        data = _load_rollout(args.out / ROLLOUT_FILE, fingerprint, store)
        if data is None:
            data = _rollout(args, store)
            _save_rollout(args.out / ROLLOUT_FILE, data, fingerprint)
        term_sums = {t: data["sums"][:, :, j] for j, t in enumerate(data["terms"])}
        parts = ranking.expert_parts(term_sums, split)
        parts0 = {k: v[:, 0] for k, v in parts.items()}
        parts1 = {k: v[:, 1] for k, v in parts.items()}
        print(
            f"{len(data['pair_ids'])} pairs from {data['info']['policy']} on {data['info']['terrain']}; "
            f"teacher: {described}",
            flush=True,
        )
        results, summaries, status = {}, {}, 0
        for strategy in strategies:
            labels, summary = ranking.label_strategy(store, teacher, strategy, data["pair_ids"], label_settings)
            results[strategy.name] = ranking.score_strategy(strategy, labels, parts0, parts1, args.tie_tolerance)
            summaries[strategy.name] = summary.as_dict()
            if summary.stopped.startswith(("auth", "not_found")):
                raise MaplError(summary.stopped)
            if summary.stopped or summary.batches_failed:
                status = 1
                print(f"{strategy.title}: " + "; ".join(summary.lines()))
    requests = sum(s["requests"] for s in summaries.values())
    cached = sum(s["cache_hits"] for s in summaries.values())
    result = {
        "pairs": int(len(data["pair_ids"])),
        "teacher": teacher.model,
        "teacher_kind": settings["kind"],
        "teacher_settings": {k: v for k, v in settings.items() if k != "kind"},
        "teacher_description": described,
        "votes": args.votes,
        "tie_tolerance": args.tie_tolerance,
        "expert_split": {k: list(v) for k, v in split.items()},
        "overall": "sum of every expert term (before the per-step clip at zero)",
        "rollout": {**data["info"], **fingerprint},
        "results": results,
        "requests": requests,
        "cache_hits": cached,
        "label_summaries": summaries,
        "cpu_count": os.cpu_count(),
    }
    from mapl.training.run_dir import write_atomic

    write_atomic(args.out / RESULT_FILE, json.dumps(result, indent=2, default=str))
    print("\n".join(format_report(result)))
    print(f"written to {args.out / RESULT_FILE}")
    return status


def format_report(result: dict[str, Any]) -> list[str]:
    """The table with the pair counts and the teacher."""
    cells = [c for row in result["results"].values() for c in row.values()]
    labeled = sorted({c["labeled"] for c in cells})
    failed = sum(c["failed"] for c in cells)
    lines = [
        "",
        f"Ranking accuracy (paper Table II): measured (paper) over {result['pairs']} pairs; x = no such ranking",
        *ranking.format_table(result["results"]),
        f"labeled pairs per cell: {', '.join(map(str, labeled))}; pair-labels the teacher failed on (excluded): "
        f"{failed}; 'equal' counts as a disagreement (tie tolerance {result['tie_tolerance']:g})",
        *_equal_line(result),
        f"teacher: {result['teacher_description']}",
        f"teacher requests: {result['requests']} answered, {result['cache_hits']} from the cache",
    ]
    return lines


def _equal_line(result: dict[str, Any]) -> list[str]:
    cells = [
        f"{ranking.STRATEGIES[name].title} {column} {cell['equal_answers']}"
        for name, row in result["results"].items()
        for column, cell in row.items()
        if cell["equal_answers"]
    ]
    return ["'equal' answers: " + ", ".join(cells)] if cells else []
