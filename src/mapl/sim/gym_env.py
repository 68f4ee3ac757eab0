"""Gymnasium single-env adapter over the batched env (one robot), registered as ``mapl/Go2-<Terrain>-v0``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mapl.sim.config import TERRAINS

ENV_IDS = {terrain: f"mapl/Go2-{terrain.capitalize()}-v0" for terrain in TERRAINS}


class Go2Env(gym.Env):
    """One Go2 on a terrain with Gymnasium's API: ``terminated`` for falls, ``truncated`` at the time limit.

    Observations are the policy group (noisy, as a policy sees them); ``info["critic_obs"]`` has the clean
    ones, and ``info["state_record"]`` the step's state record. Actions are joint offsets in units of the
    action scale (0.25 rad), clipped to +-100 like Legged Gym.
    """

    metadata = {"render_modes": []}

    def __init__(self, terrain: str = "plane", **overrides: Any):
        from mapl.sim.locomotion import make_vec_env

        overrides.setdefault("physics", {}).setdefault("num_threads", 1)
        self._overrides = overrides
        self._terrain = terrain
        self._vec = make_vec_env(terrain, 1, seed=0, **overrides)
        clip = self._vec.cfg.physics.clip_actions
        high_obs = np.full(self._vec.num_obs, self._vec.cfg.physics.clip_observations, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high_obs, high_obs, dtype=np.float32)
        self.action_space = gym.spaces.Box(-clip, clip, shape=(12,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            from mapl.sim.locomotion import make_vec_env

            self._vec = make_vec_env(self._terrain, 1, seed=seed, **self._overrides)
        obs = self._vec.reset()
        return obs["policy"][0].cpu().numpy().copy(), {"critic_obs": obs["critic"][0].cpu().numpy().copy()}

    def step(self, action):
        act = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, 12))
        obs, rew, done, extras = self._vec.step(act)
        time_out = bool(extras["time_outs"][0])
        terminated = bool(done[0]) and not time_out
        record = {k: v[0].copy() for k, v in self._vec.state_record.items()}
        if bool(done[0]):
            # Gymnasium returns the terminal observation; the batched env already reset underneath, so the
            # next step() continues a fresh episode unless the caller resets first (which it should).
            final = self._vec.terminal_obs
            observation = final["policy"][0].cpu().numpy().copy()
        else:
            observation = obs["policy"][0].cpu().numpy().copy()
        info = {"critic_obs": obs["critic"][0].cpu().numpy().copy(), "state_record": record}
        return observation, float(rew[0]), terminated, time_out, info

    def close(self) -> None:
        self._vec.close()


def register_envs() -> None:
    """Register the four Go2 ids with Gymnasium (idempotent)."""
    for terrain, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="mapl.sim.gym_env:Go2Env", kwargs={"terrain": terrain})
