"""``mapl label`` and ``mapl llm-server``, and the teacher options ``mapl train`` and ``mapl accuracy`` share."""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import time
from pathlib import Path
from types import FrameType

import numpy as np

from mapl.arg_types import json_object, key_values, non_negative_int, port_number, positive_int
from mapl.errors import MaplError
from mapl.objectives.prompts import STRATEGIES
from mapl.objectives.spec import DEFAULT_OBJECTIVES, builtin_names
from mapl.signal_handlers import handling
from mapl.store.label_store import RUN_STORE_FILE, LabelStore
from mapl.teachers.factory import make_teacher
from mapl.teachers.llm import (
    DEFAULT_TEMPERATURE,
    LOCAL_CONCURRENCY,
    LOCAL_TIMEOUT,
    REMOTE_CONCURRENCY,
    REMOTE_TIMEOUT,
    LLMConfig,
)
from mapl.teachers.local_server import (
    DEFAULT_PORT,
    INSTALL,
    MODEL_ALIAS,
    MODEL_CONTEXT,
    MODEL_FILE,
    LocalLLMServer,
    ServerSettings,
)
from mapl.teachers.rule_teacher import DEFAULT_SAMPLE_FLIP_RATE
from mapl.teachers.structured import MODES
from mapl.trajectories.buffer import RUN_TRAJECTORY_FILE, TrajectoryBuffer, sample_pairs

ENV_BASE_URL = "MAPL_LLM_BASE_URL"
ENV_MODEL = "MAPL_LLM_MODEL"
D = LLMConfig()  # defaults shown by --help


def register(subparsers) -> None:
    """Add ``mapl label`` and ``mapl llm-server`` to the ``mapl`` parser."""
    _register_label(subparsers)
    _register_llm_server(subparsers)


def _register_label(subparsers) -> None:
    p = subparsers.add_parser(
        "label",
        help="label pairs of trajectories with an LLM or the offline rule teacher",
        description="Sample pairs from a trajectory file (or a run folder), ask the teacher K times per batch and "
        "objective, and store the majority labels, vote counts and every reply in a SQLite label store. "
        "Re-running resumes: answered requests are served from the store.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--trajectories", help="trajectory file from 'mapl collect' (.npz)")
    src.add_argument("--run", help=f"run folder: reads {RUN_TRAJECTORY_FILE} if present, writes {RUN_STORE_FILE}")
    p.add_argument("--store", help=f"label store (default: {RUN_STORE_FILE} beside the trajectories)")
    p.add_argument("--pairs", type=positive_int, default=500, help="pairs to label (default: 500; stored pairs count)")
    p.add_argument("--seed", type=int, default=0, help="pair sampling seed")
    p.add_argument(
        "--objectives",
        default=",".join(DEFAULT_OBJECTIVES),
        help=f"comma-separated objectives (built in: {', '.join(builtin_names())})",
    )
    p.add_argument("--objective-file", action="append", default=[], help="objective YAML file (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="OBJ.PARAM=VALUE", help="override a parameter")
    p.add_argument("--query", choices=STRATEGIES, default="momq", help="momq (MAPL, default), mosq or sosq")
    p.add_argument("--votes", type=positive_int, default=3, help="K queries per batch, majority vote (default: 3)")
    p.add_argument("--batch-size", type=positive_int, default=20, help="pairs per request (default: 20)")
    p.add_argument(
        "--max-reasks", type=non_negative_int, default=2, help="follow-ups after an unusable reply (default: 2)"
    )
    p.add_argument("--relabel", action="store_true", help="re-vote pairs already labeled (cached replies reused)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", action="store_true", help="log every re-ask and failed request")
    add_teacher_arguments(p)
    p.set_defaults(func=_label)


def add_teacher_arguments(p) -> None:
    """The --teacher, LLM endpoint and rule-teacher options (shared by ``mapl label`` and ``mapl train``)."""
    p.add_argument("--teacher", choices=("auto", "rule", "rules", "llm"), default="auto",
                   help=f"auto: llm when --llm-base-url (or {ENV_BASE_URL}) is given, else rule")  # fmt: skip
    g = p.add_argument_group("LLM teacher (key from MAPL_LLM_API_KEY or OPENAI_API_KEY)")
    g.add_argument("--llm-base-url", default=os.environ.get(ENV_BASE_URL), help="OpenAI-compatible base URL")
    g.add_argument("--llm-model", default=os.environ.get(ENV_MODEL, D.model), help=f"model (default: {D.model})")
    g.add_argument(
        "--llm-timeout",
        type=float,
        help=f"seconds per request (default: {LOCAL_TIMEOUT:g} on a loopback URL, else {REMOTE_TIMEOUT:g})",
    )
    g.add_argument(
        "--llm-concurrency",
        type=positive_int,
        help=f"requests in flight (default: {LOCAL_CONCURRENCY} on a loopback URL, else {REMOTE_CONCURRENCY})",
    )
    g.add_argument(
        "--llm-max-retries", type=int, default=D.max_retries, help=f"retries per request (default: {D.max_retries})"
    )
    g.add_argument("--llm-backoff", type=float, default=D.backoff_base, help="first retry delay in s, doubling")
    g.add_argument(
        "--llm-temperature", type=float, help=f"sampling temperature, always sent (default: {DEFAULT_TEMPERATURE:g})"
    )
    g.add_argument(
        "--llm-max-completion-tokens",
        type=non_negative_int,
        help="reply cap, sent as max_completion_tokens and max_tokens (default: sized to the answer on a "
        "loopback URL, none elsewhere; 0: none)",
    )
    g.add_argument("--llm-reasoning-effort", help="for reasoning models: minimal, low, medium, high")
    g.add_argument(
        "--llm-structured",
        choices=MODES,
        default=D.structured,
        help="constrain replies to the answer's JSON: json_schema (OpenAI), response_format (llama.cpp "
        "json_object + schema), grammar (GBNF), none; auto tries them in that order (default: auto)",
    )
    g.add_argument(
        "--llm-extra-body",
        type=json_object,
        metavar="JSON",
        help='extra request fields; "$schema" / "$grammar" are replaced by the batch\'s answer schema / '
        'grammar, e.g. \'{"guided_json": "$schema"}\'',
    )
    g.add_argument(
        "--llm-context-window",
        type=positive_int,
        help="the model's context in tokens (default: learned from the server's first refusal)",
    )
    g.add_argument(
        "--llm-max-pairs",
        type=positive_int,
        help="most pairs per request, below --batch-size (default: none; on a CPU llama.cpp server 2 is fastest)",
    )
    g.add_argument("--max-requests", type=int, help="budget: HTTP requests in this run")
    g.add_argument("--max-tokens", type=int, help="budget: prompt + completion tokens in this run")
    g.add_argument(
        "--price-input",
        type=float,
        help="USD per 1M prompt tokens (default: gpt-5-mini's 0.25 on api.openai.com, else no cost shown)",
    )
    g.add_argument(
        "--price-output", type=float, help="USD per 1M completion tokens (default: gpt-5-mini's 2.00 on api.openai.com)"
    )
    r = p.add_argument_group("rule teacher")
    r.add_argument("--rule-error-rate", action="append", default=[], metavar="NAME=RATE",
                   help="mistake rate per objective (or overall, or all); defaults from the paper")  # fmt: skip
    r.add_argument("--rule-sample-flip-rate", type=float, default=DEFAULT_SAMPLE_FLIP_RATE,
                   help="independent per-sample mistakes (default: %(default)s)")  # fmt: skip
    r.add_argument("--rule-seed", type=int, default=0)


# argparse dest -> LLMConfig field
_LLM_FLAGS = {
    "llm_model": "model",
    "llm_base_url": "base_url",
    "llm_timeout": "timeout",
    "llm_max_retries": "max_retries",
    "llm_backoff": "backoff_base",
    "llm_concurrency": "concurrency",
    "llm_temperature": "temperature",
    "llm_max_completion_tokens": "max_completion_tokens",
    "llm_reasoning_effort": "reasoning_effort",
    "llm_structured": "structured",
    "llm_extra_body": "extra_body",
    "llm_context_window": "context_window",
    "llm_max_pairs": "max_pairs",
    "max_requests": "max_requests",
    "max_tokens": "max_tokens",
    "price_input": "price_input",
    "price_output": "price_output",
}


def teacher_settings(args) -> dict:
    """The teacher options as a plain dict, safe to write to a run's config (the API key is never in it)."""
    kind = {"rules": "rule"}.get(args.teacher, args.teacher)
    if kind == "auto":
        kind = "llm" if args.llm_base_url else "rule"
    if kind == "rule":
        return {
            "kind": "rule",
            "error_rates": key_values(args.rule_error_rate, "--rule-error-rate"),
            "sample_flip_rate": args.rule_sample_flip_rate,
            "seed": args.rule_seed,
        }
    return {"kind": "llm", **{field: getattr(args, flag) for flag, field in _LLM_FLAGS.items()}}


def _make_teacher(args):
    return make_teacher(teacher_settings(args))


def _open_sources(args) -> tuple[LabelStore, np.ndarray | None]:
    """The store, with the trajectory file (if any) registered in it; returns the file's trajectory ids."""
    if args.run:
        run = Path(args.run)
        traj_file = run / RUN_TRAJECTORY_FILE
        traj_file = traj_file if traj_file.exists() else None
        store_path = Path(args.store) if args.store else run / RUN_STORE_FILE
        if traj_file is None and not store_path.exists():
            raise MaplError(f"{run} holds neither {RUN_TRAJECTORY_FILE} nor {RUN_STORE_FILE}")
    else:
        traj_file = Path(args.trajectories)
        store_path = Path(args.store) if args.store else traj_file.with_name(RUN_STORE_FILE)
    batch = None if traj_file is None else TrajectoryBuffer.load(traj_file).all()  # before the store is created
    store = LabelStore.open(store_path)
    if batch is None:
        return store, None
    store.add_trajectories(batch, source=str(traj_file))
    return store, batch.ids


def _pairs(store: LabelStore, ids: np.ndarray | None, wanted: int, seed: int) -> np.ndarray:
    """The first ``wanted`` stored pairs, sampling (deterministically) as many new ones as are missing."""
    pair_ids, _, _ = store.pairs()
    if len(pair_ids) >= wanted:
        return pair_ids[:wanted]
    ids = store.trajectory_ids() if ids is None else ids
    if len(ids) < 2:
        raise MaplError("need at least 2 trajectories to make pairs")
    rng = np.random.default_rng([seed, len(pair_ids)])
    new = sample_pairs(ids, wanted - len(pair_ids), rng)
    return np.concatenate([pair_ids, store.add_pairs(new[:, 0], new[:, 1])])


def _label(args) -> int:
    from mapl.objectives.prompts import build_queries
    from mapl.objectives.spec import load_objectives
    from mapl.teachers.labeler import Labeler, LabelSettings

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    names = [n.strip() for n in args.objectives.split(",") if n.strip()]
    objectives = load_objectives(names, args.objective_file, key_values(args.set, "--set"))
    queries = build_queries(args.query, objectives)
    teacher = _make_teacher(args)
    settings = LabelSettings(
        votes=args.votes,
        batch_size=args.batch_size,
        max_reasks=args.max_reasks,
        overwrite=args.relabel,
        progress=not args.no_progress,
    )
    store, ids = _open_sources(args)
    with store:
        pair_ids = _pairs(store, ids, args.pairs, args.seed)
        where = getattr(teacher, "config", None)
        target = f"{teacher.model} at {where.base_url or 'the default OpenAI endpoint'}" if where else teacher.model
        print(f"labeling {len(pair_ids)} pairs x {len(queries)} queries x K={args.votes} with {target} -> {store.path}")
        summary = Labeler(store, teacher, queries, settings).label(pair_ids)
    print("\n".join(summary.lines()))
    if summary.refused:
        raise MaplError(summary.stopped)
    return 1 if summary.stopped or summary.batches_failed else 0


LLM_SERVER_HELP = "serve the bundled SmolLM2-135M-Instruct on 127.0.0.1 (llama.cpp, OpenAI-compatible; local-llm extra)"
LLM_SERVER_DESCRIPTION = (
    "Start llama.cpp's OpenAI-compatible server on 127.0.0.1 with the model bundled in the local-llm extra "
    f"({MODEL_FILE}), print its URL and serve until Ctrl-C or SIGTERM. Then label with "
    f"--teacher llm --llm-base-url URL --llm-model {MODEL_ALIAS}. Install: {INSTALL}."
)


def _register_llm_server(subparsers) -> None:
    p = subparsers.add_parser("llm-server", help=LLM_SERVER_HELP, description=LLM_SERVER_DESCRIPTION)
    p.add_argument("--port", type=port_number, default=DEFAULT_PORT, help="TCP port; 0: any free one (default: 8080)")
    p.add_argument("--model", type=Path, help="another GGUF file (default: the bundled SmolLM2-135M-Instruct)")
    p.add_argument("--alias", default=MODEL_ALIAS, help=f"model name clients use (default: {MODEL_ALIAS})")
    p.add_argument("--context", type=positive_int, default=MODEL_CONTEXT, help="context tokens (default: 8192)")
    p.add_argument("--threads", type=positive_int, default=1, help="CPU threads (default: 1)")
    p.add_argument("--log", type=Path, help="server log file (default: a temporary file)")
    p.set_defaults(func=_llm_server)


def _llm_server(args: argparse.Namespace) -> int:
    settings = ServerSettings(args.model, args.alias, args.port, args.context, args.threads)
    with _sigterm_as_interrupt(), contextlib.suppress(KeyboardInterrupt):
        with LocalLLMServer(settings, args.log) as server:
            print(
                f"{settings.alias} at {server.base_url} (log: {server.log_path}); label with\n"
                f"  --teacher llm --llm-base-url {server.base_url} --llm-model {settings.alias}\n"
                "Ctrl-C stops it",
                flush=True,
            )
            while server.running():
                time.sleep(0.5)
            raise MaplError(f"the llama.cpp server stopped: {server.log_tail()}")
    print("llm-server stopped", flush=True)
    return 0


def _sigterm_as_interrupt() -> contextlib.AbstractContextManager[None]:
    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    return handling((signal.SIGTERM,), handler)
