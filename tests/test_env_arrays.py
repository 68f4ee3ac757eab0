"""The env's arithmetic on torch tensors (the Warp backend's path, here beside C MuJoCo on CPU tensors) gives the
numpy env's numbers exactly; the device record mirrors to numpy with the documented dtypes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mapl.errors import ConfigError
from mapl.sim.arrays import host
from mapl.sim.locomotion import make_vec_env
from mapl.sim.state_record import FIELDS, REPLAY_FIELDS
from mapl.sim.terrain import Terrain, TerrainConfig, scan_points

SMALL_GRID = {"terrain_grid.num_cols": 2, "terrain_grid.border_size": 5.0}


@pytest.mark.parametrize("terrain", ["plane", "stairs"])
def test_torch_arithmetic_gives_the_numpy_envs_numbers(terrain):
    grid = SMALL_GRID if terrain != "plane" else {}
    kw = {"physics.num_threads": 1, "domain_rand.push_interval_s": 1.0, "episode_length_s": 1.5, **grid}
    a = make_vec_env(terrain, 16, seed=1, **kw)
    b = make_vec_env(terrain, 16, seed=1, arrays="torch", **kw)
    assert isinstance(b.state, torch.Tensor) and isinstance(a.state, np.ndarray)
    gen = torch.Generator().manual_seed(0)
    start = torch.randint(0, 75, (16,), generator=gen)  # RSL-RL's init_at_random_ep_len writes these
    a.episode_length_buf, b.episode_length_buf = start, start.clone()
    resets = 0
    for i in range(200):  # random actions: falls, resets, curriculum moves, command resamples, pushes, faults
        if i in (50, 120):
            for env in (a, b):
                env.inject_fault([3, 7])
        actions = torch.randn(16, 12, generator=gen) * 0.5
        obs_a, rew_a, done_a, extras_a = a.step(actions)
        obs_b, rew_b, done_b, extras_b = b.step(actions)
        assert torch.equal(obs_a["critic"], obs_b["critic"]) and torch.equal(rew_a, rew_b)
        assert torch.equal(done_a, done_b) and torch.equal(extras_a["time_outs"], extras_b["time_outs"])
        assert extras_a["log"] == pytest.approx(extras_b["log"], rel=1e-12)  # torch's mean sums in its order
        for name, value in a.state_record.items():
            np.testing.assert_array_equal(value, b.state_record[name], err_msg=name)
        record = a.state_record  # a fall: an episode that ended but not by its time limit
        np.testing.assert_array_equal(a.metrics["fell"], (record["done"] == 1) & (record["time_out"] == 0))
        np.testing.assert_array_equal(a.metrics["fell"], host(b.metrics["fell"]))
        np.testing.assert_array_equal(a.step_faults, b.step_faults)
        resets += int(done_a.sum())
    assert resets >= 32  # time-outs at least
    assert a.fault_count == b.fault_count == 4
    np.testing.assert_array_equal(a.commands, host(b.commands))  # numpy's draws stay aligned past the noise
    np.testing.assert_array_equal(a.terrain_levels, b.terrain_levels)
    # the observation noise is drawn on the torch side: other draws, the same bounds
    noise = (obs_b["policy"] - obs_b["critic"]).abs()
    assert bool((noise <= torch.as_tensor(host(b.noise_vec), dtype=torch.float32) + 1e-5).all())
    assert not torch.equal(obs_a["policy"], obs_b["policy"])


def test_device_record_mirrors_with_the_documented_dtypes_in_the_same_arrays():
    env = make_vec_env("plane", 4, seed=0, arrays="torch", **{"physics.num_threads": 1})
    env.step(torch.zeros(4, 12))
    first = env.state_record
    assert set(first) == set(FIELDS) | set(REPLAY_FIELDS)
    for name, (shape, dtype, _) in (FIELDS | REPLAY_FIELDS).items():
        assert first[name].dtype == dtype and first[name].shape == (4, *shape), name
    before = first["episode_step"].copy()
    env.step(torch.zeros(4, 12))
    assert env.state_record is first and (first["episode_step"] == before + 1).all()
    np.testing.assert_allclose(first["qpos"], host(env.state[:, 1:20]).astype(np.float32))


def test_torch_height_scan_equals_numpy():
    rng = np.random.default_rng(0)
    t = Terrain(TerrainConfig(kind="stairs", num_rows=4, num_cols=4), seed=1)
    xy, yaw = rng.uniform(-30.0, 60.0, size=(257, 2)), rng.uniform(-np.pi, np.pi, size=257)
    xy[:100] = np.round(xy[:100], 1)  # on cell edges
    points = scan_points()
    expect = t.sample_heights(xy, yaw, points)
    got = t.sample_heights(torch.from_numpy(xy), torch.from_numpy(yaw), points)
    np.testing.assert_array_equal(expect, got.numpy())
    np.testing.assert_array_equal(t.height_at(xy), t.height_at(torch.from_numpy(xy)).numpy())


def test_unknown_array_kind_is_refused():
    with pytest.raises(ConfigError, match="unknown env arrays"):
        make_vec_env("plane", 2, arrays="cupy")
