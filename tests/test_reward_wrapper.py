"""RewardWrapper: PPO's reward replaced, the env's own untouched, faults and non-finite values zeroed."""

from __future__ import annotations

import numpy as np
import torch

from mapl.rewards.wrapper import RewardWrapper
from mapl.sim.config import make_env_config
from mapl.sim.locomotion import LocomotionEnv


def test_the_wrapper_returns_its_reward_and_leaves_the_env_alone():
    env = LocomotionEnv(make_env_config("plane", 4, physics={"num_threads": 1}), seed=0)
    wrapped = RewardWrapper(env)
    actions = torch.zeros(4, 12)
    _, own, _, _ = wrapped.step(actions)  # no reward set: the env's own
    np.testing.assert_allclose(own.numpy(), env.metrics["expert_reward"].astype(np.float32), rtol=1e-6)

    seen = []

    def reward(e):
        seen.append(e.state_record["episode_step"].copy())
        return np.array([1.0, np.nan, np.inf, 2.0])

    wrapped.reward = reward
    env.step_faults[:] = False
    _, rew, _, _ = wrapped.step(actions)
    assert rew.tolist() == [1.0, 0.0, 0.0, 2.0] and seen[0].tolist() == env.episode_length.tolist()
    assert np.isfinite(env.metrics["expert_reward"]).all()  # still computed (and logged) by the env

    wrapped.episode_length_buf = torch.full((4,), 7)  # RSL-RL sets this on its env: it reaches the env
    assert env.episode_length.tolist() == [7, 7, 7, 7] and wrapped.num_envs == 4
    env.close()
