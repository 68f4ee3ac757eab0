"""The MuJoCo Warp backend against C MuJoCo, on Warp's CPU device (the `warp` extra; skipped without it).

The first run compiles Warp's kernels (about 1 min for the plane, 35 s more for heightfields; cached in
~/.cache/warp afterwards)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mapl.cli import main
from mapl.sim.arrays import host
from mapl.sim.locomotion import make_vec_env
from mapl.sim.physics import ST_QPOS

from .tiny_runs import TINY_PPO

pytest.importorskip("mujoco_warp", reason="needs the warp extra: pip install 'mapl[warp]'")
pytestmark = pytest.mark.warp

QUIET = {"physics.num_threads": 1, "noise.enabled": False, "domain_rand.push_robots": False}
SMALL_GRID = {"terrain_grid.num_cols": 2, "terrain_grid.border_size": 5.0}


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (a CUDA build of torch and a GPU)")
DEVICES = ["cpu", pytest.param("cuda", marks=CUDA)]


@pytest.mark.parametrize("device", DEVICES)
def test_plane_parity_with_c_mujoco_from_the_same_state(device):
    c = make_vec_env("plane", 8, seed=0, **QUIET)
    w = make_vec_env("plane", 8, seed=0, device=device, **QUIET, **{"physics.backend": "warp"})
    assert w.state.device.type == device
    np.testing.assert_array_equal(c.state, host(w.state))  # same seed: same initial states and commands
    np.testing.assert_array_equal(c.commands, host(w.commands))
    c.ctrl[:] = c.default_dof_pos
    for _ in range(100):  # let the robots settle on their feet, then start both from that state
        c._simulate()
    start = c.state.copy()
    rng = np.random.default_rng(0)
    for env in (c, w):
        env.state[:] = env.arr.asarray(start)
    for _ in range(25):  # 100 physics steps under random PD targets, feet in contact throughout
        a = rng.normal(size=(8, 12)) * 0.2
        for env in (c, w):
            env.ctrl[:] = (env.default_dof_pos + 0.25 * env.arr.asarray(a))[:, None, :]
            env._simulate()
            env._refresh_state()
        assert (c.foot_contact == host(w.foot_contact)).all()
    assert np.abs(c.state[:, ST_QPOS] - host(w.state[:, ST_QPOS])).max() < 1e-4
    assert np.abs(c.sensor - host(w.sensor)).max() < 0.05  # N and N m, float32 against float64
    assert c.foot_contact.sum() >= 8  # the comparison did include contacts


def test_identical_worlds_give_identical_results_and_friction_is_per_world():
    w = make_vec_env("plane", 4, seed=3, **QUIET, **{"physics.backend": "warp", "domain_rand.num_friction_models": 4})
    w.state[:] = w.state[0].clone()
    for _ in range(10):
        w.step(torch.full((4, 12), 0.3))
    ground = w.model.geom("ground").id
    friction = w.physics.m.geom_friction.numpy()[:, ground, 0]
    np.testing.assert_allclose(friction, w.pool_friction[w.env_model], rtol=1e-6)
    same = np.flatnonzero(np.isclose(friction, friction[0]))
    qpos = host(w.state[:, ST_QPOS])
    assert all(np.array_equal(qpos[i], qpos[same[0]]) for i in same)


def test_heightfield_worlds_stay_finite_and_a_fault_is_reset():
    w = make_vec_env("stairs", 8, seed=0, **QUIET, **SMALL_GRID, **{"physics.backend": "warp"})
    for _ in range(50):
        w.step(torch.zeros(8, 12))
    assert np.isfinite(host(w.state)).all() and w.fault_count == 0
    height = host(w.base_height)
    assert ((height > 0.1) & (height < 0.5)).all()  # standing on the terrain, not through it
    w.inject_fault([2])
    w.step(torch.zeros(8, 12))
    assert w.fault_count == 1 and w.step_faults[2]
    for _ in range(5):
        w.step(torch.zeros(8, 12))
    assert np.isfinite(host(w.state)).all() and w.fault_count == 1


@pytest.mark.parametrize("device", DEVICES)
def test_mapl_train_and_eval_on_the_warp_backend(tmp_path, device):
    run = tmp_path / "warp"
    assert main(["train", "--backend", "warp", "--device", device, "--num-envs", "16", "--iterations", "2",
                 "--out", str(run), *TINY_PPO[2:]]) == 0  # fmt: skip
    assert "backend: warp" in (run / "config.yaml").read_text()
    assert main(["eval", str(run), "--num-envs", "4", "--steps", "20", "--commands", "0.5", "--posture-envs", "0"]) == 0
    assert json.loads((run / "eval.json").read_text())["tracking"]["lin_vel_tracking"] >= 0.0


def test_warp_worlds_continued_from_a_continuation_step_as_the_worlds_it_was_taken_from():
    g = torch.Generator().manual_seed(0)
    actions = [2.0 * torch.randn(4, 12, generator=g) for _ in range(40)]
    make = lambda: make_vec_env("plane", 4, seed=3, **{"physics.backend": "warp"})  # noqa: E731
    source = make()
    for a in actions[:10]:
        source.step(a)
    part = source.continuation()
    target = make()
    target.step(actions[0])  # another history, the solver's warm start among it
    target.continue_from(part)
    for a in actions[10:]:
        (obs_a, rew_a, _, _), (obs_b, rew_b, _, _) = source.step(a), target.step(a)
        assert torch.equal(obs_a["critic"], obs_b["critic"]) and torch.equal(rew_a, rew_b)
