"""The env as PPO sees it under a learned reward: a VecEnv wrapper that replaces the reward, nothing else.

In the spirit of imitation's ``RewardVecEnvWrapper``: the env steps, computes and logs its own (expert) reward
terms and the paper's metrics as always, and knows nothing about scorers; the wrapper returns
``reward(env)`` in its place, computed from ``env.state_record`` of the step just taken (written before any
reset, so a finished episode's row is its terminal state). A step whose physics faulted gets 0, as the env
does for its own reward. Every other attribute is the wrapped env's.

A privileged (asymmetric) critic: with ``critic_width > 0`` the wrapper appends ``critic_width`` columns to the
``critic`` observation group, from ``critic_inputs(dones)`` (zeros until a method installs it), so the value
function can see what the learned reward is computed from; the actor's observations are unchanged.

Rewards and critic columns may be numpy arrays or, on an env whose arrays are torch tensors (the Warp backend),
tensors on its device; ``critic_inputs`` is then given the dones as a device tensor too.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from mapl.continuation import ContinuationMismatch, carried
from mapl.sim.arrays import Array

RewardFn = Callable[[Any], Array]  # env -> (N,) rewards of the step just taken
CriticInputs = Callable[[Array], Array]  # (N,) dones -> (N, critic_width) for the new observations

_OWN = ("env", "reward", "critic_width", "critic_inputs", "_last_extra")


class RewardWrapper:
    """``env`` with ``reward`` (when set) as the reward returned by ``step``."""

    def __init__(self, env: Any, reward: RewardFn | None = None, critic_width: int = 0) -> None:
        object.__setattr__(self, "env", env)
        object.__setattr__(self, "reward", reward)
        object.__setattr__(self, "critic_width", int(critic_width))
        object.__setattr__(self, "critic_inputs", None)
        object.__setattr__(self, "_last_extra", None)  # the critic columns of the observations last returned

    def step(self, actions: torch.Tensor):
        obs, rew, dones, extras = self.env.step(actions)
        if self.reward is not None:
            rew = self._checked(self.reward(self.env), rew.device)
        if self.critic_width:
            space = getattr(self.env, "arr", None)
            on_torch = space is not None and space.is_torch
            done = dones.to(space.device) if on_torch else dones.cpu().numpy().astype(bool)
            self._last_extra = self.critic_inputs(done) if self.critic_inputs is not None else None
            obs = self._with_critic_columns(obs, self._last_extra)
        return obs, rew, dones, extras

    def _checked(self, value: Array, device: torch.device) -> torch.Tensor:
        """The reward as PPO's float32 tensor: non-finite values and faulted steps give 0."""
        if isinstance(value, torch.Tensor):
            value = torch.nan_to_num(value.to(torch.float64), nan=0.0, posinf=0.0, neginf=0.0)
            if self.env.step_faults.any():  # checked on the host: no copy to the device on a normal step
                value[torch.from_numpy(self.env.step_faults).to(value.device)] = 0.0
            return value.to(device, torch.float32)
        value = np.nan_to_num(np.asarray(value, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        value[self.env.step_faults] = 0.0
        return torch.from_numpy(value.astype(np.float32)).to(device)

    def get_observations(self):
        """The observations the last step returned (PPO asks again each time it resumes collecting)."""
        obs = self.env.get_observations()
        return self._with_critic_columns(obs, self._last_extra) if self.critic_width else obs

    def continuation(self) -> dict[str, Any]:
        """The env's continuation and the critic columns of its last observations (``mapl.continuation``)."""
        return {"env": self.env.continuation(), **carried(self, ("_last_extra",))}

    def continue_from(self, part: dict[str, Any]) -> None:
        self.env.continue_from(part["env"])
        columns = part["_last_extra"]
        width = (self.env.num_envs, self.critic_width)
        if columns is not None and (not isinstance(columns, torch.Tensor) or tuple(columns.shape) != width):
            raise ContinuationMismatch(f"the wrapper's critic columns are not a {width} array")
        space = getattr(self.env, "arr", None)
        on_torch = space is not None and space.is_torch
        self._last_extra = None if columns is None else (columns.to(space.device) if on_torch else columns.numpy())

    def _with_critic_columns(self, obs, extra: Array | None):
        n = obs.batch_size[0]
        obs = obs.clone(recurse=False)
        critic = obs["critic"]
        if extra is None:
            extra = torch.zeros((n, self.critic_width), dtype=critic.dtype, device=critic.device)
        elif not isinstance(extra, torch.Tensor):
            extra = torch.from_numpy(np.asarray(extra, dtype=np.float32))
        extra = torch.nan_to_num(extra.to(critic.device, torch.float32), nan=0.0, posinf=0.0, neginf=0.0)
        obs["critic"] = torch.cat([critic, extra], dim=1)
        return obs

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def __setattr__(self, name: str, value: Any) -> None:  # RSL-RL sets episode_length_buf on its env
        if name in _OWN:
            object.__setattr__(self, name, value)
        else:
            setattr(self.env, name, value)
