"""The paper's metrics on hand-built data with known answers."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch

from mapl.eval.metrics import POSTURE_TARGET_HEIGHT, posture_samples, terrain_level_success, velocity_error_sweep
from mapl.eval.plots import moving_average
from mapl.report.figures import mean_se, smoothing_window
from mapl.rewards.expert import tracking_ang_vel, tracking_lin_vel
from mapl.training.trainer import IterationMetrics


def test_tracking_kernels_are_exp_of_the_squared_error_over_sigma():
    env = types.SimpleNamespace(
        commands=np.array([[1.0, 0.0, 0.5], [0.0, 0.0, 0.0]]),
        base_lin_vel=np.array([[0.5, 0.5, 9.0], [0.0, 0.0, 0.0]]),
        base_ang_vel=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
        cfg=types.SimpleNamespace(rewards=types.SimpleNamespace(tracking_sigma=0.25)),
    )
    np.testing.assert_allclose(tracking_lin_vel(env), [np.exp(-0.5 / 0.25), 1.0])  # z velocity is ignored
    np.testing.assert_allclose(tracking_ang_vel(env), [np.exp(-0.25 / 0.25), np.exp(-1 / 0.25)])


def test_difficulty_weighting_is_r_times_level_plus_one_over_rows():
    metrics = IterationMetrics(num_rows=10, weighted=True)
    env = types.SimpleNamespace(
        metrics={"lin_vel_tracking": np.array([1.0, 0.5]), "ang_vel_tracking": np.array([0.2, 0.2]),
                 "expert_reward": np.array([0.1, 0.3]), "fell": np.array([True, False])},
        terrain_levels=np.array([0, 9]), level_mirror=np.array([0, 9]), base_height=np.array([0.3, 0.3]),
        cfg=types.SimpleNamespace(policy_dt=0.02),
    )  # fmt: skip
    metrics.update(env)
    out = metrics.means()
    assert out["lin_vel_tracking"] == pytest.approx(0.75)
    assert out["lin_vel_tracking_weighted"] == pytest.approx((1.0 * 1 / 10 + 0.5 * 10 / 10) / 2)
    assert out["expert_reward"] == pytest.approx(0.2)
    assert out["falls_per_min"] == pytest.approx(0.5 * 60 / 0.02)  # one of two robots fell in this step


class ScriptedEnv:
    """Forward velocity = a fixed fraction of the command, plus a known wobble; known posture values."""

    def __init__(self, num_envs=3, gain=0.8):
        self.num_envs, self.gain, self.t = num_envs, gain, 0
        self.command = 0.0
        self.state_record = {}

    def fix_commands(self, vx, vy, yaw):
        self.command = vx

    def reset(self):
        self.t = 0
        return None

    def step(self, actions):
        self.t += 1
        wobble = 0.1 * (1 if self.t % 2 else -1)  # averages out over any even window
        vx = np.full(self.num_envs, self.gain * self.command + wobble)
        self.state_record = {
            "base_lin_vel": np.stack([vx, np.zeros(self.num_envs), np.zeros(self.num_envs)], axis=1),
            "base_height": np.full(self.num_envs, 0.30 + 0.001 * self.t),
            "roll": np.full(self.num_envs, 0.01 * self.t),
            "pitch": np.arange(self.num_envs, dtype=float),
        }
        return None, None, None, None


def test_velocity_error_averages_20_step_windows_of_a_500_step_rollout():
    env = ScriptedEnv(gain=0.8)
    rows = velocity_error_sweep(env, lambda obs: None, [0.4, 1.0], steps=500, interval=20)
    assert [r["command"] for r in rows] == [0.4, 1.0]
    assert rows[0]["abs_error_mean"] == pytest.approx(0.2 * 0.4) and rows[1]["abs_error_mean"] == pytest.approx(0.2)
    assert rows[1]["mean_vx"] == pytest.approx(0.8)
    assert env.t == 500


def test_posture_samples_are_taken_at_the_chosen_random_steps():
    env = ScriptedEnv(num_envs=16)
    out = posture_samples(env, lambda obs: None, samples=20, steps=200, seed=3)
    assert len(out["height_offset"]) == len(out["roll"]) == len(out["pitch"]) == 20 * 16
    steps = np.round(np.array(out["roll"][::16]) / 0.01).astype(int)  # roll = 0.01 t identifies the step
    assert len(set(steps)) == 20 and steps.min() >= 1 and steps.max() <= 200
    np.testing.assert_allclose(out["height_offset"][::16], 0.30 + 0.001 * steps - POSTURE_TARGET_HEIGHT, atol=1e-5)
    assert out["pitch"][:16] == list(range(16))


class LevelEnv:
    """Env k falls at step ``fall_at[k]`` (0: never) once its level is at least k; tracking 1 on level 0, else
    0.5; every episode times out after ``length`` steps, and a fallen env stands up again at once."""

    def __init__(self, fall_at=(0, 5, 0), length=10):
        self.num_envs, self.fall_at, self.length = len(fall_at), np.array(fall_at), length
        self.levels_seen, self.metrics = [], {}

    def reset_to_level(self, level):
        self.level, self.t = level, np.zeros(self.num_envs, dtype=int)
        self.levels_seen.append(level)

    def step(self, actions):
        self.t += 1
        kernel = np.full(self.num_envs, 1.0 if self.level == 0 else 0.5)
        self.metrics = {"lin_vel_tracking": kernel, "ang_vel_tracking": kernel / 2}
        hard = np.arange(self.num_envs) <= self.level
        fell = hard & (self.fall_at > 0) & (self.t % np.maximum(self.fall_at, 1) == 0)
        time_out = self.t >= self.length
        self.t[fell | time_out] = 0
        done = torch.from_numpy(fell | time_out)
        return None, None, done, {"time_outs": torch.from_numpy(time_out & ~fell)}


def test_level_success_counts_first_episode_falls_and_tracking_while_up():
    env = LevelEnv(fall_at=(0, 4, 0, 20), length=10)
    rows = terrain_level_success(env, lambda obs: None, [0, 1, 3], steps=10)
    assert env.levels_seen == [0, 1, 3]
    assert [r["level"] for r in rows] == [0, 1, 3]
    assert rows[0]["success"] == 1.0 and rows[0]["lin_vel_tracking"] == pytest.approx(1.0)
    # level 1: env 1 falls at step 4 (its re-fall at step 8 after the reset is not counted again)
    assert rows[1]["success"] == pytest.approx(3 / 4)
    assert rows[1]["lin_vel_tracking"] == pytest.approx(0.5) and rows[1]["ang_vel_tracking"] == pytest.approx(0.25)
    # level 3: env 3 would fall at step 20, after the 10-step episode timed out: success
    assert rows[2]["success"] == pytest.approx(3 / 4)


def test_learning_curve_smoothing_and_standard_error():
    np.testing.assert_allclose(moving_average(np.array([0.0, 3.0, 6.0, 9.0]), 3), [0.0, 1.0, 3.0, 6.0])
    assert smoothing_window(1000) == 100 and smoothing_window(40) == 8 and smoothing_window(3) == 1
    mean, se = mean_se([np.array([1.0, 2.0, 3.0]), np.array([3.0, 4.0])])
    np.testing.assert_allclose(mean, [2.0, 3.0])
    np.testing.assert_allclose(se, [np.std([1, 3], ddof=1) / np.sqrt(2)] * 2)
