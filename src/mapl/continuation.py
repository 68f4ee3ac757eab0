"""A run's continuation: what ``--resume`` needs beyond the checkpoint to go on as the run would have gone on.

A checkpoint holds the networks and the optimiser; a continuation holds the rest of a run's state at the same
iteration's end: the envs mid-episode (physics state, commands, counters, the last observations), the random
generators (torch's, numpy's, Python's, the env's and a method's own) and a method's per-env history (MAPL's
partly recorded trajectories and the potential of each env's last state). A run that stops at an iteration's end
(its ``--iterations`` done, or a first Ctrl-C or SIGTERM: ``mapl.training.stopping``) writes one, and ``--resume``
from it gives the run that never stopped, bit for bit (``tests/test_continuation.py``, ``tests/test_stopping.py``;
the envs on both physics backends). A run killed mid-iteration (a second signal, SIGKILL, a crash) leaves none for
its last checkpoint and resumes as before: every env reset, episode lengths spread again.

Saved with ``torch.save`` and read with ``torch.load(weights_only=True)``: tensors and plain containers only.
Arrays are carried as CPU tensors and copied back into the arrays they came from, so arrays that alias each
other (numpy views, mirrors) still do.
"""

from __future__ import annotations

import os
import random
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapl.errors import MaplError


class ContinuationMismatch(MaplError):
    """A continuation that does not fit the run it is restored into (another env count, another layout)."""


def carried(owner: Any, names: Iterable[str]) -> dict[str, Any]:
    """``owner``'s attributes ``names`` as a continuation part: arrays as CPU tensor copies, dicts of arrays as
    dicts of them, numbers, strings and None as they are."""
    return {name: _saved(getattr(owner, name)) for name in names}


def restore(owner: Any, part: dict[str, Any], names: Iterable[str]) -> None:
    """Copy a ``carried`` part back into ``owner``'s attributes ``names``: arrays in place (shape and dtype
    checked), everything else by assignment."""
    for name in names:
        if name not in part:
            raise ContinuationMismatch(f"the continuation has no {name!r}")
        current = getattr(owner, name)
        setattr(owner, name, restored(current, part[name], name))


def _saved(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value.copy())
    if isinstance(value, torch.Tensor):
        return value.detach().to("cpu", copy=True)
    if isinstance(value, dict):
        return {k: _saved(v) for k, v in value.items()}
    if isinstance(value, np.generic):  # numpy's scalars as Python's: the weights-only reader takes no numpy types
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"cannot carry a {type(value).__name__} in a continuation")


def restored(current: Any, saved: Any, name: str) -> Any:
    """``saved`` put back into ``current``: an array copied in place and returned, a dict key by key, anything
    else returned as saved; ``name`` for the error when it does not fit."""
    if isinstance(current, np.ndarray | torch.Tensor):
        if not isinstance(saved, torch.Tensor) or tuple(saved.shape) != tuple(current.shape):
            shape = tuple(saved.shape) if isinstance(saved, torch.Tensor) else type(saved).__name__
            raise ContinuationMismatch(f"{name}: the continuation holds {shape}, this run {tuple(current.shape)}")
        if isinstance(current, np.ndarray):
            current[...] = saved.numpy().astype(current.dtype, copy=False)
        else:
            current.copy_(saved.to(current.device, current.dtype))
        return current
    if isinstance(current, dict):
        if not isinstance(saved, dict) or saved.keys() != current.keys():
            raise ContinuationMismatch(f"{name}: the continuation holds other keys than this run")
        for key in current:
            current[key] = restored(current[key], saved[key], f"{name}.{key}")
        return current
    if current is not None and saved is not None and not _same_kind(current, saved):
        raise ContinuationMismatch(f"{name}: the continuation holds a {type(saved).__name__}, this run a "
                                   f"{type(current).__name__}")  # fmt: skip
    return saved


def _same_kind(current: Any, saved: Any) -> bool:
    """Whether a saved plain value may replace ``current``: the same type, or any real number for a float."""
    if isinstance(current, bool) or isinstance(saved, bool):
        return isinstance(current, bool) and isinstance(saved, bool)
    if isinstance(current, float):
        return isinstance(saved, int | float)
    return type(saved) is type(current)


def check_range(name: str, value: Any, low: int, high: int | None = None) -> None:
    """Refuse a restored count or index outside ``low..high`` (inclusive; None: no upper bound)."""
    values = value.reshape(-1) if isinstance(value, np.ndarray | torch.Tensor) else [value]
    lo, hi = min(values, default=low), max(values, default=low)
    if lo < low or (high is not None and hi > high):
        raise ContinuationMismatch(f"{name} outside {low}..{'' if high is None else high}")


def generator_states() -> dict[str, Any]:
    """The process-wide generators: torch's (CPU, and CUDA's where it is in use), numpy's legacy one, Python's."""
    legacy = np.random.get_state(legacy=False)
    states = {
        "torch": torch.get_rng_state(),
        "numpy": {
            **legacy,
            "state": {
                "key": torch.from_numpy(legacy["state"]["key"].astype(np.int64)),
                "pos": int(legacy["state"]["pos"]),
            },
        },
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def set_generator_states(states: dict[str, Any]) -> None:
    """Put back what ``generator_states`` returned."""
    torch.set_rng_state(states["torch"])
    legacy = states["numpy"]
    key = legacy["state"]["key"].numpy().astype(np.uint32)
    np.random.set_state({**legacy, "state": {"key": key, "pos": legacy["state"]["pos"]}})
    version, internal, gauss = states["python"]
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in states and torch.cuda.is_available():  # on as many GPUs as both machines have
        for device, state in enumerate(states["cuda"][: torch.cuda.device_count()]):
            torch.cuda.set_rng_state(state, device)


def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy ``Generator``'s state (plain ints and strings)."""
    return rng.bit_generator.state


def set_generator_state(rng: np.random.Generator, state: dict[str, Any]) -> None:
    try:
        rng.bit_generator.state = state
    except (TypeError, ValueError, KeyError, OverflowError) as exc:
        raise ContinuationMismatch(f"a generator's state does not fit: {exc}") from None


def write_continuation(path: Path, iteration: int, parts: dict[str, Any]) -> None:
    """Save ``parts`` as the continuation of the checkpoint of ``iteration`` (atomically)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"iteration": int(iteration), **parts}, tmp)
    os.replace(tmp, path)


def read_continuation(path: Path, iteration: int) -> dict[str, Any] | None:
    """The continuation of the checkpoint of ``iteration``, or None (none written, another iteration's, or a file
    that is not one: the run then resumes with fresh episodes)."""
    if not path.is_file():
        return None
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # whatever the bytes make torch raise, the run can go on without it
        return None
    if not isinstance(data, dict) or data.get("iteration") != int(iteration):
        return None
    return data
