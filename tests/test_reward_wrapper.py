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


def test_a_privileged_critic_sees_what_the_reward_is_computed_from_and_the_actor_does_not():
    from mapl.rewards.learned import LearnedReward, critic_width
    from mapl.scoring.model import PreferenceScorer, ScorerConfig
    from mapl.sim.features import STATE_DIM

    env = LocomotionEnv(make_env_config("plane", 4, physics={"num_threads": 1}), seed=0)
    width = critic_width(3)
    wrapped = RewardWrapper(env, critic_width=width)
    first = wrapped.get_observations()
    assert first["critic"].shape == (4, env.get_observations()["critic"].shape[1] + width)
    assert torch.equal(first["policy"], env.get_observations()["policy"])
    assert not first["critic"][:, -width:].any()  # nothing installed yet: zeros

    scorer = PreferenceScorer(ScorerConfig(input_dim=STATE_DIM, objectives=["a", "b", "c"], embed_dim=16, ff_dim=32))
    reward = LearnedReward(scorer, np.array([1.5, 1.0, 0.1], np.float32), 4, interval=10)
    wrapped.reward, wrapped.critic_inputs = reward, reward.critic_inputs
    obs, _, dones, _ = wrapped.step(torch.zeros(4, 12))
    extra = obs["critic"][:, -width:].numpy()
    live = ~dones.numpy().astype(bool)
    np.testing.assert_allclose(extra[live, STATE_DIM : STATE_DIM + 3], reward.last_heads[live], rtol=1e-6)
    np.testing.assert_allclose(extra[live, -2], reward.last_sigma[live], rtol=1e-5)
    assert (extra[live, -1] == 0).all()
    np.testing.assert_array_equal(obs["policy"].shape, (4, env.get_observations()["policy"].shape[1]))

    flag = reward.critic_inputs(np.array([True, False, False, False]))
    assert (flag[0, :-1] == 0).all() and flag[0, -1] == 1.0  # a reset env: its scores describe the old episode
    env.close()


def test_the_learned_reward_scores_on_its_own_threads_and_gives_the_same_potential():
    from mapl.rewards.learned import LearnedReward
    from mapl.scoring.model import PreferenceScorer, ScorerConfig
    from mapl.sim.features import STATE_DIM

    scorer = PreferenceScorer(ScorerConfig(input_dim=STATE_DIM, embed_dim=16, ff_dim=32))
    lambdas = np.array([1.0, 0.5, 0.1], np.float32)
    states = np.random.default_rng(0).normal(size=(64, STATE_DIM)).astype(np.float32)
    seen = []
    original = torch.set_num_threads

    def record(n):
        seen.append(n)
        original(n)

    before = torch.get_num_threads()
    try:
        torch.set_num_threads = record
        one, two = (LearnedReward(scorer, lambdas, 64, interval=10, threads=n).potential(states) for n in (1, 2))
    finally:
        torch.set_num_threads = original
    assert seen == [1, before, 2, before]  # each call on its threads, then back to the caller's setting
    np.testing.assert_allclose(one, two, rtol=1e-5, atol=1e-6)
