"""Synthetic trajectories and small builders shared by the preference tests."""

from __future__ import annotations

import numpy as np

from mapl.objectives.prompts import PairBatch
from mapl.sim.features import FEATURES
from mapl.trajectories.recorder import META_FIELDS, TrajectoryBatch

STATES, HORIZON = 6, 60


def features(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Plausible features of n walking trajectories (integral features hold counts / flags)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, f in FEATURES.items():
        shape = (n, STATES, f.width)
        if name == "foot_contacts":
            out[name] = rng.integers(0, 2, shape).astype(np.float32)
        elif f.integral:
            out[name] = rng.poisson(0.3, shape).astype(np.float32)
        elif name == "base_height":
            out[name] = (0.34 + 0.03 * rng.normal(size=shape)).astype(np.float32)
        elif name == "action_change":
            out[name] = (10 * rng.uniform(0.5, 2.0, shape)).astype(np.float32)
        else:
            out[name] = (0.3 * rng.normal(size=shape)).astype(np.float32)
    return out


def walking_qpos(n: int, frames: int = HORIZON // 2, seed: int = 0) -> np.ndarray:
    """(n, frames, 19) joint states of a standing Go2 whose base slides forward at 0.2-1 m/s, 25 frames/s."""
    rng = np.random.default_rng(seed)
    qpos = np.zeros((n, frames, 19), np.float32)
    t = np.arange(1, frames + 1) / 25.0
    qpos[:, :, 0] = rng.uniform(-2, 2, (n, 1)) + rng.uniform(0.2, 1.0, (n, 1)) * t
    qpos[:, :, 1] = rng.uniform(-2, 2, (n, 1))
    qpos[:, :, 2] = 0.32
    qpos[:, :, 3] = 1.0
    qpos[:, :, 7:] = np.tile([0.0, 0.8, -1.5], 4)
    return qpos


def batch(n: int, seed: int = 0, first_id: int = 0, qpos: bool = False) -> TrajectoryBatch:
    meta = {k: np.zeros(n, d) for k, d in META_FIELDS.items()}
    ids = np.arange(first_id, first_id + n, dtype=np.int64)
    return TrajectoryBatch(ids, features(n, seed), meta, HORIZON, qpos=walking_qpos(n, seed=seed) if qpos else None)


def pair_batch(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> PairBatch:
    n = len(next(iter(a.values())))
    ids = np.arange(n, dtype=np.int64)
    return PairBatch(ids, ids, ids + n, a, b, HORIZON)


def filled_store(store, n_traj: int = 60, n_pairs: int = 40, seed: int = 0, qpos: bool = False) -> np.ndarray:
    """Put synthetic trajectories (with joint states if ``qpos``) and random pairs in ``store``; returns pair ids."""
    store.add_trajectories(batch(n_traj, seed, qpos=qpos), source="synthetic")
    rng = np.random.default_rng(seed)
    a = rng.integers(0, n_traj // 2, n_pairs)
    b = rng.integers(n_traj // 2, n_traj, n_pairs)
    return store.add_pairs(a, b)
