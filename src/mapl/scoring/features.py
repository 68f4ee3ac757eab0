"""The scorer's per-state input vector, built the same way from downsampled trajectories (training) and
from the env's live state record (policy time).

A state is the concatenation of every trajectory feature in ``prefs.features.FEATURES`` order, followed by
three derived numbers, the tracking errors (commanded minus actual vx, vy and yaw rate). The teacher sees
commands and velocities separately; giving the scorer their difference as well lets a small network express
"close to the command" without first learning a subtraction from a few hundred noisy pairs. Sampled
features are the state's own values; summed features (action change, stumbles, collisions) are the sum over
the ``interval`` steps ending at the state, which is what a downsampled trajectory state carries (H / M
steps per interval). At policy time those sums run over a trailing window inside the current episode.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mapl.prefs.features import FEATURES

FEATURE_ORDER: tuple[str, ...] = tuple(FEATURES)
DERIVED = ("err_vx", "err_vy", "err_yaw")  # commands - (lin_vel_xy, yaw_rate)
BASE_DIM = sum(f.width for f in FEATURES.values())
STATE_DIM = BASE_DIM + len(DERIVED)
SUMMED = tuple(name for name, f in FEATURES.items() if f.reduce == "sum")
assert all(FEATURES[name].width == 1 for name in SUMMED), "summed features are scalars"


def stack_features(features: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per-feature arrays (..., M, width) -> state vectors (..., M, STATE_DIM) float32."""
    parts = [np.asarray(features[name], dtype=np.float32) for name in FEATURE_ORDER]
    cmd = np.asarray(features["commands"], dtype=np.float32)
    vel = np.concatenate([features["lin_vel_xy"], features["yaw_rate"]], axis=-1).astype(np.float32)
    return np.concatenate([*parts, cmd - vel], axis=-1)


class LiveStateFeatures:
    """State vectors (N, STATE_DIM) from the env's per-step state record, with trailing interval sums."""

    def __init__(self, num_envs: int, interval: int):
        if interval < 1:
            raise ValueError("interval must be >= 1")
        self.interval = interval
        self.ring = {name: np.zeros((num_envs, interval), dtype=np.float32) for name in SUMMED}
        self.ptr = 0
        self.out = np.zeros((num_envs, STATE_DIM), dtype=np.float32)

    def __call__(self, record: Mapping[str, np.ndarray]) -> np.ndarray:
        fresh = record["episode_step"] == 1  # first step of an episode: forget the previous episode's steps
        for ring in self.ring.values():
            ring[fresh] = 0.0
        col = 0
        for name in FEATURE_ORDER:
            feat = FEATURES[name]
            if feat.reduce == "sum":
                (field, comp) = feat.sources[0]
                value = record[field] if comp is None else record[field][:, comp]
                ring = self.ring[name]
                ring[:, self.ptr] = value
                self.out[:, col] = ring.sum(axis=1)
            else:
                for field, comp in feat.sources:
                    self.out[:, col] = record[field] if comp is None else record[field][:, comp]
                    col += 1
                continue
            col += 1
        self.ptr = (self.ptr + 1) % self.interval
        self.out[:, BASE_DIM : BASE_DIM + 2] = record["commands"][:, :2] - record["base_lin_vel"][:, :2]
        self.out[:, BASE_DIM + 2] = record["commands"][:, 2] - record["base_ang_vel"][:, 2]
        return self.out
