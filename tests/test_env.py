"""The batched Go2 env: physics sanity, observations, resets, faults, determinism, Gymnasium."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

import mapl
from mapl.errors import ConfigError
from mapl.sim import state_record as sr
from mapl.sim.config import DEFAULT_JOINT_ANGLES, PhysicsConfig
from mapl.sim.locomotion import ST_QPOS, make_vec_env
from mapl.sim.scene import build_model

QUIET = {
    "noise": {"enabled": False},
    "domain_rand": {"push_robots": False, "randomize_friction": False},
    "reset_base_vel_range": 0.0,
    "physics": {"num_threads": 1},
}


def quiet_env(terrain="plane", n=4, seed=0, **extra):
    over = {**QUIET, **extra}
    return mapl.make_vec_env(terrain, n, seed=seed, **over)


def default_pose_env(n=2):
    env = quiet_env(n=n)
    env.state[:, ST_QPOS][:, 7:] = DEFAULT_JOINT_ANGLES  # exact default pose, not the randomised reset
    env._refresh_state()
    return env


def kinematic_standing_height() -> float:
    """Base height with the default joint angles and the lowest foot sphere touching z = 0."""
    model = build_model(PhysicsConfig())
    data = mujoco.MjData(model)
    data.qpos[:] = model.key("default").qpos
    data.qpos[2] = 1.0
    mujoco.mj_forward(model, data)
    feet = [model.body(f"{f}_foot").id for f in ("FL", "FR", "RL", "RR")]
    lowest = data.xpos[feet, 2].min() - 0.022
    return 1.0 - lowest


def test_model_masses_and_joints():
    model = build_model(PhysicsConfig())
    assert model.nu == 12 and model.nq == 19
    assert 15.0 < model.body_mass.sum() < 15.6  # Go2 is about 15 kg
    assert np.all(model.dof_damping == 0.0) and np.all(model.dof_frictionloss == 0.0)
    assert np.allclose(model.actuator_gainprm[:, 0], 20.0) and np.allclose(model.actuator_biasprm[:, 2], -0.5)
    for name in ("base", "FL_thigh", "RR_calf", "RL_foot"):
        assert model.body(name).id > 0


def test_stands_at_nominal_height_under_a_stiff_hold():
    """The model itself (masses, contacts, solver) holds the default pose at its kinematic standing height for
    2 s when the joints are held stiffly: no sinking into the ground, no drift, no explosion."""
    env = quiet_env(n=2, physics={"num_threads": 1, "kp": 200.0, "kd": 4.0})
    env.state[:, ST_QPOS][:, 7:] = DEFAULT_JOINT_ANGLES
    env._refresh_state()
    nominal = kinematic_standing_height()
    heights, penetration = [], []
    for _ in range(150):  # 3 s: 1 s to land and settle, then 2 s measured
        env.step(torch.zeros(2, 12))
        heights.append(env.base_height.copy())
        penetration.append(_foot_penetration(env))
    held = np.array(heights[50:])
    assert np.all(np.abs(held - nominal) < 0.02), (held.min(), held.max(), nominal)
    assert np.ptp(held, axis=0).max() < 0.003
    assert max(penetration[50:]) < 0.004
    assert env.fault_count == 0 and np.all(env.foot_contact)


def _foot_penetration(env) -> float:
    """Deepest foot-sphere penetration into the plane z = 0 over the envs (forward kinematics)."""
    data = mujoco.MjData(env.model)
    feet = [env.model.body(f"{f}_foot").id for f in ("FL", "FR", "RL", "RR")]
    deepest = 0.0
    for row in env.state:
        data.qpos[:] = row[ST_QPOS]
        mujoco.mj_kinematics(env.model, data)
        deepest = max(deepest, float(0.022 - data.xpos[feet, 2].min()))
    return deepest


def test_zero_action_settles_into_a_stable_crouch():
    """Kp 20 cannot hold 15 kg without an offset: with zero actions the robot sags into a crouch, then stays."""
    env = default_pose_env()
    heights = []
    for _ in range(250):
        env.step(torch.zeros(2, 12))
        heights.append(env.base_height.copy())
    last = np.array(heights[200:])
    assert np.all(last > 0.18) and np.ptp(last, axis=0).max() < 0.01  # a slow, damped sway of a few mm
    assert _foot_penetration(env) < 0.004
    assert np.all(env.foot_contact)  # standing on four feet, not lying on the base
    assert not env.base_contact.any()
    assert np.abs(env.dof_pos[:, [0, 3, 6, 9]]).max() < 0.2  # feet do not creep outward (noslip)


def test_pd_step_moves_joints_toward_targets():
    env = default_pose_env(n=1)
    before = env.dof_pos.copy()
    action = np.zeros((1, 12))
    action[0, 1] = 2.0  # FL thigh target +0.5 rad
    env.step(torch.as_tensor(action, dtype=torch.float32))
    assert env.dof_pos[0, 1] - before[0, 1] > 0.05
    assert env.torques[0, 1] > 0


def test_observation_layout_and_scales():
    env = quiet_env(n=3)
    env.step(torch.zeros(3, 12))
    obs = env.get_observations()["policy"].numpy()
    assert obs.shape == (3, 48)
    np.testing.assert_allclose(obs[:, 0:3], env.base_lin_vel * 2.0, atol=1e-5)
    np.testing.assert_allclose(obs[:, 3:6], env.base_ang_vel * 0.25, atol=1e-5)
    np.testing.assert_allclose(obs[:, 6:9], env.projected_gravity, atol=1e-5)
    np.testing.assert_allclose(obs[:, 9:12], env.commands[:, :3] * [2.0, 2.0, 0.25], atol=1e-5)
    np.testing.assert_allclose(obs[:, 12:24], env.dof_pos - np.asarray(DEFAULT_JOINT_ANGLES), atol=1e-5)
    np.testing.assert_allclose(obs[:, 24:36], env.dof_vel * 0.05, atol=1e-5)
    np.testing.assert_allclose(obs[:, 36:48], 0.0)
    assert abs(obs[0, 8] + 1.0) < 0.1  # gravity points down in the base frame


def test_height_scan_on_uneven_terrain():
    env = quiet_env("stairs", n=2, terrain_grid={"num_cols": 2, "border_size": 5.0})
    obs = env.get_observations()
    assert obs["policy"].shape == (2, 48 + 187) and obs["critic"].shape == (2, 48 + 187)
    heights = obs["critic"][:, 48:].numpy()
    expected = (
        np.clip(
            env.base_pos[:, 2:3] - 0.5 - env.terrain.sample_heights(env.base_pos[:, :2], env.yaw, env.scan_points),
            -1,
            1,
        )
        * 5
    )
    np.testing.assert_allclose(heights, expected, atol=1e-5)
    assert mapl.make_vec_env("plane", 1, physics={"num_threads": 1}).num_obs == 48


def test_noise_only_on_policy_group():
    env = mapl.make_vec_env("plane", 8, seed=1, physics={"num_threads": 1})
    obs = env.get_observations()
    diff = (obs["policy"] - obs["critic"]).abs()
    assert diff[:, 0:3].max() <= 0.2 + 1e-6 and diff[:, 0:3].max() > 0
    assert diff[:, 9:12].max() == 0 and diff[:, 36:48].max() == 0


def test_time_out_auto_reset_and_terminal_observation():
    env = quiet_env(n=3, episode_length_s=0.2)  # 10 policy steps
    for _ in range(9):
        _, _, dones, extras = env.step(torch.zeros(3, 12))
        assert not dones.any()
    before = env.base_pos.copy()
    obs, _, dones, extras = env.step(torch.zeros(3, 12))
    assert dones.all() and extras["time_outs"].all()
    assert env.state_record["done"].all() and env.state_record["time_out"].all()
    assert env.state_record["episode_step"].tolist() == [10, 10, 10]
    terminal = env.terminal_obs["critic"].numpy()
    assert terminal.shape == (3, 48)
    # terminal obs describe the pre-reset state; the returned obs the fresh episode
    assert np.allclose(env.base_pos[:, 2], 0.42) and not np.allclose(before[:, 2], 0.42)
    assert not np.allclose(terminal, obs["critic"].numpy())
    assert env.episode_length.tolist() == [0, 0, 0]


def test_fall_terminates_without_time_out():
    env = quiet_env(n=2)
    env.state[0, ST_QPOS.start + 3 : ST_QPOS.start + 7] = [np.cos(0.6), np.sin(0.6), 0, 0]  # rolled 1.2 rad
    _, _, dones, extras = env.step(torch.zeros(2, 12))
    assert dones.tolist() == [True, False] and not extras["time_outs"].any()


def test_nan_in_one_env_resets_that_env_only():
    env = quiet_env(n=4)
    for _ in range(5):
        env.step(torch.zeros(4, 12))
    others = env.state[[0, 1, 3]].copy()
    ref = quiet_env(n=4)
    for _ in range(5):
        ref.step(torch.zeros(4, 12))
    env.inject_fault([2])
    obs, rew, dones, extras = env.step(torch.zeros(4, 12))
    ref.step(torch.zeros(4, 12))
    assert dones.tolist() == [False, False, True, False]
    assert bool(extras["time_outs"][2]) and extras["log"]["Sim/faults"] == 1.0 and env.fault_count == 1
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    np.testing.assert_allclose(env.state[[0, 1, 3]], ref.state[[0, 1, 3]])
    assert not np.allclose(env.state[[0, 1, 3]], others)
    assert env.episode_length[2] == 0 and np.isfinite(env.state).all()


def test_same_seed_same_rollout():
    def run(seed):
        env = mapl.make_vec_env("plane", 6, seed=seed, physics={"num_threads": 2})
        gen = torch.Generator().manual_seed(0)
        out = []
        for _ in range(20):
            obs, rew, _, _ = env.step(torch.randn(6, 12, generator=gen))
            out.append(obs["policy"].numpy().copy())
        return np.stack(out)

    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_state_record_fields_and_shapes():
    env = quiet_env(n=5)
    env.step(torch.randn(5, 12))
    rec = env.state_record
    assert set(rec) == set(sr.FIELDS) | set(sr.REPLAY_FIELDS)
    for name, (shape, dtype, _) in (sr.FIELDS | sr.REPLAY_FIELDS).items():
        assert rec[name].shape == (5, *shape) and rec[name].dtype == dtype
    np.testing.assert_array_equal(rec["qpos"], env.state[:, 1:20].astype(np.float32))
    np.testing.assert_allclose(rec["action_change"], np.abs(env.actions).sum(axis=1), rtol=1e-5)
    np.testing.assert_allclose(rec["base_height"], env.base_pos[:, 2], rtol=1e-6)


def test_expert_terms_logged_per_episode():
    env = quiet_env(n=2, episode_length_s=0.1)
    logs = {}
    for _ in range(5):
        _, _, _, extras = env.step(torch.zeros(2, 12))
        logs.update(extras["log"])
    for term in ("tracking_lin_vel", "tracking_ang_vel", "lin_vel_z", "torques", "feet_air_time", "action_rate"):
        assert f"Episode_Reward/{term}" in logs


def test_curriculum_moves_levels_in_env():
    env = quiet_env("obstacles", n=4, terrain_grid={"num_cols": 2, "border_size": 5.0})
    env.terrain_levels[:] = 3
    env.env_origins[:] = env.terrain.env_origins(env.terrain_levels, env.terrain_cols)
    env.commands[:, :2] = [1.0, 0.0]
    moved = env.env_origins.copy()
    moved[0, 0] += 5.0  # walked 5 m: up
    env.state[:, ST_QPOS.start : ST_QPOS.start + 2] = moved[:, :2]  # others stayed put with a 1 m/s command: down
    env._refresh_state()
    env._reset_envs(np.arange(4), curriculum=True)
    assert env.terrain_levels.tolist() == [4, 2, 2, 2]


@pytest.mark.parametrize("terrain", ["plane", "waves", "stairs", "obstacles"])
def test_gymnasium_check_env(terrain):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(f"mapl/Go2-{terrain.capitalize()}-v0", terrain_grid={"num_cols": 2, "border_size": 5.0})
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    obs2, *_ = env.step(env.action_space.sample())
    assert obs2.shape == env.observation_space.shape
    env.close()


def test_bad_input_errors():
    from mapl.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown terrain"):
        mapl.make_vec_env("lava", 2)
    with pytest.raises(ConfigError, match="unknown config key"):
        mapl.make_vec_env("plane", 2, nosie={"enabled": False})
    with pytest.raises(ConfigError, match="CUDA is not available|invalid device|unsupported"):
        mapl.make_vec_env("plane", 2, device="cuda:0" if not torch.cuda.is_available() else "tpu")


def test_the_warp_backend_without_its_extra_is_one_clear_line(monkeypatch, tmp_path, capsys):
    import sys

    from mapl.cli import main

    monkeypatch.setitem(sys.modules, "mujoco_warp", None)  # import fails as if not installed
    with pytest.raises(ConfigError, match=r"pip install 'mapl\[warp\]'"):
        make_vec_env("plane", 2, **{"physics.backend": "warp"})
    with pytest.raises(ConfigError, match="unknown physics backend"):
        make_vec_env("plane", 2, **{"physics.backend": "physx"})
    assert main(["train", "--backend", "warp", "--iterations", "1", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mapl[warp]" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "r").exists()  # refused before anything was written
