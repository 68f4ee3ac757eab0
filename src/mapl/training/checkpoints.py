"""Checkpoints: saved atomically, loaded without executing anything (``torch.load(weights_only=True)``)."""

from __future__ import annotations

import contextlib
import copy
import os
import pickle
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from mapl.errors import MaplError
from mapl.training import run_dir as rd


def save_checkpoint(runner: Any, path: Path, extra: dict[str, Any] | None = None) -> None:
    """Save the runner's state (models, optimiser, iteration) to ``path`` via a temporary file."""
    state = runner.alg.save()
    state["iter"] = runner.current_learning_iteration
    state["infos"] = extra or {}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def read_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint file safely: tensors and plain containers only, never pickled code."""
    path = Path(path)
    if not path.is_file():
        raise MaplError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # whatever the bytes make torch raise, the answer is the same
        raise MaplError(f"{path} is not a mapl checkpoint ({_load_failure(exc)})") from None
    if not isinstance(data, dict) or "actor_state_dict" not in data or "iter" not in data:
        raise MaplError(f"{path} is not a mapl checkpoint (no actor_state_dict / iter)")
    return data


def _load_failure(exc: Exception) -> str:
    """torch.load's reason in one line, without its advice to retry with ``weights_only=False``: that runs any
    code in the file, and a checkpoint may come from anywhere."""
    if isinstance(exc, EOFError):
        return "empty or truncated"
    text = str(exc)
    if isinstance(exc, pickle.UnpicklingError):
        _, _, text = text.partition("WeightsUnpickler error:")
        prefix = "not tensors and plain containers, or damaged"
    else:
        prefix = "damaged or not a torch file"
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    detail = re.sub(r"^\[enforce fail at [^]]*\]", "", first).split(". ")[0].strip().rstrip(".")
    return f"{prefix}: {detail}" if detail and "weights_only" not in detail else prefix


def load_into_runner(runner: Any, path: Path, actor_only: bool = False) -> int:
    """Restore a runner from ``path``; returns the iteration stored in it. ``actor_only`` for inference: the
    critic (which may see privileged columns a bare env does not give) and the optimiser are not read."""
    data = read_checkpoint(path)
    parts = {"actor": True} if actor_only else None
    try:
        runner.alg.load(data, parts, True)
    except (RuntimeError, KeyError) as exc:
        raise MaplError(f"{path} does not match this run's networks: {exc}") from None
    runner.current_learning_iteration = int(data["iter"])
    return int(data["iter"])


def resolve_checkpoint(path: str | Path) -> tuple[Path, Path | None]:
    """(checkpoint file, run folder or None) for a run folder or a checkpoint file."""
    path = Path(path)
    if path.is_dir():
        ckpt = rd.latest_checkpoint(path)
        if ckpt is None:
            raise MaplError(f"no checkpoint in {path} (expected {rd.CHECKPOINT_DIR}/{rd.LATEST})")
        return ckpt, path
    if path.is_file():
        parent = path.parent.parent if path.parent.name == rd.CHECKPOINT_DIR else None
        return path, parent if parent is not None and (parent / rd.CONFIG_FILE).is_file() else None
    raise MaplError(f"checkpoint or run folder not found: {path}")


def check_checkpoint(path: str | Path) -> Path:
    """The checkpoint of a run folder or checkpoint file, read once so a bad file is refused before any work."""
    ckpt, _ = resolve_checkpoint(path)
    read_checkpoint(ckpt)
    return ckpt


def load_inference_policy(path: str | Path, env: Any, stochastic: bool = False) -> Callable[[TensorDict], torch.Tensor]:
    """The deterministic policy of a run folder or checkpoint, for ``env`` (which fixes the obs shapes);
    ``stochastic``: actions sampled as in training, with the actor's exploration noise."""
    from rsl_rl.runners import OnPolicyRunner

    ckpt, run = resolve_checkpoint(path)
    train_cfg = rd.load_config(run).train if run is not None else None
    if train_cfg is None:
        from mapl.config.ppo import make_train_config

        train_cfg = make_train_config("cpu")
    with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):  # RSL-RL prints the networks
        runner = OnPolicyRunner(env, copy.deepcopy(train_cfg), log_dir=None, device=str(env.device))
    load_into_runner(runner, ckpt, actor_only=True)
    policy = runner.get_inference_policy(device=str(env.device))
    actor = runner.alg.actor

    def act(obs: TensorDict) -> torch.Tensor:
        with torch.inference_mode():
            return actor(obs, stochastic_output=True) if stochastic else policy(obs)

    return act
