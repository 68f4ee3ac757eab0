"""The env's arrays: numpy beside C MuJoCo, torch on the physics device beside MuJoCo Warp.

The env's per-step arithmetic (``sim/locomotion.py``, ``sim/rotations.py``, ``rewards/expert.py``) is written
once against the functions numpy 2 and torch share (``xp.exp``, ``xp.atan2``, ``xp.sum(x, axis=...)``, boolean
and integer indexing, in-place slices), so it runs on numpy arrays for the C backend, unchanged in its numbers,
and on torch tensors on the GPU for Warp, with no host copy of the state. Everything is float64 on both.
Random draws stay numpy's on the host (so one seed gives the same episodes on both) and cross as small arrays.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np
import torch

Array = Any  # np.ndarray or torch.Tensor

ARRAY_KINDS = ("auto", "numpy", "torch")


def namespace(x: Array) -> ModuleType:
    """The array module of ``x``: torch for tensors, numpy otherwise."""
    return torch if isinstance(x, torch.Tensor) else np


def host(x: Array) -> np.ndarray:
    """``x`` as a numpy array (a device-host copy for CUDA tensors, a view for CPU ones and numpy)."""
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def norm(x: Array, axis: int) -> Array:
    """Euclidean norm along ``axis``: the operations of ``np.linalg.norm``, so its numbers on numpy."""
    return namespace(x).sqrt(namespace(x).sum(x * x, axis=axis))


def as_float(x: Array) -> Array:
    """``x`` (counts, flags) as float64."""
    return x.to(torch.float64) if isinstance(x, torch.Tensor) else x.astype(np.float64)


def cast(x: Array, dtype: Any) -> Array:
    """``x`` as numpy ``dtype`` (its torch counterpart for tensors): ``astype`` on both."""
    if isinstance(x, torch.Tensor):
        return x.to(torch.from_numpy(np.zeros(0, dtype)).dtype)
    return np.asarray(x).astype(dtype)


def fill_rows(x: Array, index: Array, value: float | bool) -> None:
    """``x[index] = value`` along the first axis. On torch it is ``index_fill_``: a scalar index-put would first
    copy the value to the device and wait for it, once per call."""
    if isinstance(x, torch.Tensor):
        x.index_fill_(0, index, value)
    else:
        x[index] = value


def fill_masked(x: Array, mask: Array, value: float | bool) -> None:
    """``x[mask] = value`` for a boolean ``mask``. On torch it is ``masked_fill_``: a mask index-put first asks
    the device which rows are set, a wait for everything queued before it."""
    if isinstance(x, torch.Tensor):
        x.masked_fill_(mask, value)
    else:
        x[mask] = value


def skip_uniform_draws(rng: np.random.Generator, count: int) -> None:
    """Move ``rng`` past ``count`` uniform doubles without drawing them, keeping the half-used 32-bit word that
    small-range ``integers`` leave behind (PCG64's ``advance`` alone would drop it)."""
    before = rng.bit_generator.state
    rng.bit_generator.advance(count)
    after = rng.bit_generator.state
    after["has_uint32"], after["uinteger"] = before["has_uint32"], before["uinteger"]
    rng.bit_generator.state = after


class ArraySpace:
    """Allocation and transfers for one namespace: ``numpy``, or ``torch`` on ``device``."""

    def __init__(self, kind: str, device: str | torch.device = "cpu"):
        if kind not in ("numpy", "torch"):
            raise ValueError(f"unknown array kind {kind!r}")
        self.kind = kind
        self.xp: ModuleType = torch if kind == "torch" else np
        self.device = torch.device(device) if kind == "torch" else None

    @property
    def is_torch(self) -> bool:
        return self.kind == "torch"

    def zeros(self, shape: tuple[int, ...] | int, dtype: Any = None) -> Array:
        """Zeros of ``dtype`` (a numpy dtype; float64 by default) in this space, allocated there."""
        dtype = np.dtype(dtype or np.float64)
        if self.is_torch:
            return torch.zeros(shape, dtype=torch.from_numpy(np.zeros(0, dtype)).dtype, device=self.device)
        return np.zeros(shape, dtype=dtype)

    def asarray(self, x: Any) -> Array:
        """A host array (or nested list) in this space, keeping its numpy dtype; numpy input is not copied."""
        x = np.asarray(x)
        return torch.from_numpy(np.ascontiguousarray(x)).to(self.device) if self.is_torch else x

    def index(self, ids: np.ndarray) -> Array:
        """Host integer ids as an index for arrays of this space."""
        return torch.from_numpy(ids).to(self.device) if self.is_torch else ids

    def copy(self, x: Array) -> Array:
        return x.clone() if self.is_torch else x.copy()

    def from_torch(self, t: torch.Tensor) -> Array:
        """A torch tensor (actions) as float64 in this space."""
        t = t.detach()
        return t.to(self.device, torch.float64) if self.is_torch else t.to("cpu", torch.float64).numpy()

    def to_torch(self, x: Array, device: torch.device, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``x`` as a new torch tensor of ``dtype`` on ``device`` (observations, rewards, flags for PPO)."""
        tensor = x if self.is_torch else torch.from_numpy(x)  # a view; the copy below is the one copy
        return tensor.to(device=device, dtype=dtype, copy=True)

    def uniform(self, generator: torch.Generator, shape: tuple[int, ...]) -> torch.Tensor:
        """Uniform draws in [-1, 1) on this (torch) space's device, float64."""
        draws = torch.rand(shape, generator=generator, device=self.device, dtype=torch.float64)
        return draws.mul_(2.0).sub_(1.0)
