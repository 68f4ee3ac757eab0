"""MAPL's per-step work on a torch env (the Warp backend's path, here beside C MuJoCo on CPU tensors): the learned
reward, the privileged critic's columns and the recorded trajectories are computed from the device record, with
the numpy env's numbers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mapl.config.methods import MaplConfig
from mapl.methods.mapl import head_inputs, queries_of
from mapl.rewards.learned import LearnedReward, critic_width
from mapl.rewards.wrapper import RewardWrapper
from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.sim.arrays import host
from mapl.sim.features import STATE_DIM
from mapl.sim.locomotion import make_vec_env
from mapl.trajectories.buffer import TrajectoryBuffer
from mapl.trajectories.recorder import TrajectoryRecorder

N = 16


def _scorer() -> PreferenceScorer:
    torch.manual_seed(0)
    cfg = ScorerConfig(input_dim=STATE_DIM, embed_dim=32, ff_dim=64, head_inputs=head_inputs(queries_of(MaplConfig())))
    scorer = PreferenceScorer(cfg).eval()
    scorer.set_feature_normalisation(torch.rand(STATE_DIM), torch.rand(STATE_DIM) + 0.5)
    return scorer


def _run(arrays: str, mode: str, terminal: str, boundary: str):
    kw = {"physics.num_threads": 1, "domain_rand.push_interval_s": 1.0, "episode_length_s": 1.5}
    env = make_vec_env("plane", N, seed=3, arrays=arrays, **kw)
    wrapped = RewardWrapper(env, critic_width=critic_width(3))
    reward = LearnedReward(_scorer(), np.array([1.5, 1.0, 0.1], np.float32), N, interval=10, mode=mode,
                           terminal_potential=terminal, boundary=boundary, space=env.arr)  # fmt: skip
    reward.fall_potential = -0.7
    wrapped.reward, wrapped.critic_inputs = reward, reward.critic_inputs
    buffer = TrajectoryBuffer(400)
    recorder = TrajectoryRecorder(N, buffer, horizon=20, states=4, short_falls=True)
    env.step_hooks.append(lambda e: recorder.add(e.record if e.arr.is_torch else e.state_record))
    gen = torch.Generator().manual_seed(0)
    rewards, critics, heads = [], [], []
    for step in range(120):  # random actions: falls, time-outs, resets
        if step == 60:
            reward.swap_scorer(_scorer())  # a new potential: the paper's boundary zeroes the next step
        obs, rew, _, _ = wrapped.step(torch.randn(N, 12, generator=gen) * 0.6)
        rewards.append(rew.clone())
        critics.append(obs["critic"].clone())
        heads.append(torch.as_tensor(host(reward.last_heads)))
    env.close()
    return torch.stack(rewards), torch.stack(critics), torch.stack(heads), buffer.all(), env.arr, reward


CASES = [("potential", "zero", "paper"), ("potential", "state", "critic"), ("score", "state", "paper")]


@pytest.mark.parametrize("mode, terminal, boundary", CASES)
def test_the_learned_reward_on_torch_arrays_gives_the_numpy_envs_numbers(mode, terminal, boundary):
    rew_a, critic_a, heads_a, traj_a, _, _ = _run("numpy", mode, terminal, boundary)
    rew_b, critic_b, heads_b, traj_b, space, reward = _run("torch", mode, terminal, boundary)
    assert space.is_torch and isinstance(reward.last_sigma, torch.Tensor)  # computed where the record lives
    assert rew_a.abs().sum() > 0
    if (mode, boundary) == ("potential", "paper"):
        assert (rew_a == 0).any()  # episode boundaries and the swap zeroed
    # the scorer's arithmetic is the same torch code on the same inputs; the trailing interval sums (action
    # change) may add in another order, which moves the last bits of a few scores
    torch.testing.assert_close(rew_b, rew_a, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(heads_b, heads_a, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(critic_b, critic_a, rtol=1e-5, atol=1e-6)
    assert len(traj_a) == len(traj_b) > 50
    np.testing.assert_array_equal(traj_a.ids, traj_b.ids)
    for got, expect in ((traj_b.meta, traj_a.meta), (traj_b.features, traj_a.features)):
        for name in expect:  # the device's packed ring gives back each field's own dtype
            np.testing.assert_array_equal(got[name], expect[name], err_msg=name, strict=True)
    np.testing.assert_array_equal(traj_b.qpos, traj_a.qpos, strict=True)
    assert traj_a.meta["terminal"].any() and traj_a.meta["time_out"].any()
