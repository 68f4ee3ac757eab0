"""The env as PPO sees it under a learned reward: a VecEnv wrapper that replaces the reward, nothing else.

In the spirit of imitation's ``RewardVecEnvWrapper``: the env steps, computes and logs its own (expert) reward
terms and the paper's metrics as always, and knows nothing about scorers; the wrapper returns
``reward(env)`` in its place, computed from ``env.state_record`` of the step just taken (written before any
reset, so a finished episode's row is its terminal state). A step whose physics faulted gets 0, as the env
does for its own reward. Every other attribute is the wrapped env's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

RewardFn = Callable[[Any], np.ndarray]  # env -> (N,) rewards of the step just taken

_OWN = ("env", "reward")


class RewardWrapper:
    """``env`` with ``reward`` (when set) as the reward returned by ``step``."""

    def __init__(self, env: Any, reward: RewardFn | None = None) -> None:
        object.__setattr__(self, "env", env)
        object.__setattr__(self, "reward", reward)

    def step(self, actions: torch.Tensor):
        obs, rew, dones, extras = self.env.step(actions)
        if self.reward is not None:
            value = np.asarray(self.reward(self.env), dtype=np.float64)
            value = np.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)
            value[self.env.step_faults] = 0.0
            rew = torch.from_numpy(value.astype(np.float32)).to(rew.device)
        return obs, rew, dones, extras

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def __setattr__(self, name: str, value: Any) -> None:  # RSL-RL sets episode_length_buf on its env
        if name in _OWN:
            object.__setattr__(self, name, value)
        else:
            setattr(self.env, name, value)
