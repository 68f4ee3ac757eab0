"""The fast height scan and observation building give exactly the old results (fixed seeds)."""

from __future__ import annotations

import numpy as np
import torch

import mapl
from mapl.sim.terrain import Terrain, TerrainConfig, scan_points


def reference_heights_xy(t: Terrain, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The original three-gather lookup (before the precomputed neighbour minimum)."""
    inv, b = 1.0 / t.cfg.horizontal_scale, t.cfg.border_size
    nx, ny = t.heights.shape
    f = t.heights.ravel()
    px = np.clip(np.floor((x + b) * inv), 0, nx - 2).astype(np.intp)
    py = np.clip(np.floor((y + b) * inv), 0, ny - 2).astype(np.intp)
    idx = px * ny + py
    return np.minimum(np.minimum(f[idx], f[idx + ny]), f[idx + 1])


def reference_sample_heights(t: Terrain, base_xy: np.ndarray, yaw: np.ndarray, points: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    px, py = points[None, :, 0], points[None, :, 1]
    x = c * px - s * py + base_xy[:, 0:1]
    y = s * px + c * py + base_xy[:, 1:2]
    return reference_heights_xy(t, x, y)


def test_sample_heights_bit_identical_to_reference():
    rng = np.random.default_rng(3)
    for kind in ("stairs", "obstacles", "waves"):
        t = Terrain(TerrainConfig(kind=kind, num_rows=4, num_cols=4), seed=1)
        pts = scan_points()
        for n in (1024, 7, 1024, 1):  # shrinking and growing batches reuse the buffers
            xy = rng.uniform(-30.0, 60.0, size=(n, 2))  # inside, on the border and outside the field
            xy[: n // 2] = np.round(xy[: n // 2], 1)  # exactly on cell edges
            yaw = rng.uniform(-np.pi, np.pi, size=n)
            yaw[: n // 3] = rng.choice([0.0, np.pi / 2, -np.pi, np.pi], size=n // 3)
            got = t.sample_heights(xy, yaw, pts)
            want = reference_sample_heights(t, xy, yaw, pts)
            assert got.dtype == want.dtype and got.shape == (n, len(pts))
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(t.height_at(xy), reference_heights_xy(t, xy[:, 0], xy[:, 1]))


def test_heights_edited_in_place_are_seen():
    t = Terrain(TerrainConfig(kind="stairs", num_rows=2, num_cols=2), seed=0)
    p = np.array([[4.05, 4.05]])
    before = t.height_at(p)[0]
    t.heights[290, 290] = before - 1.0  # cell under p: (4.05 + 25) / 0.1 = 290.5
    assert t.height_at(p)[0] == before - 1.0


def test_env_observations_match_reference_on_stairs():
    env = mapl.make_vec_env("stairs", 64, seed=5)
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        obs, *_ = env.step(torch.rand(64, 12, generator=gen) * 4 - 2)
        heights = reference_sample_heights(env.terrain, env.base_pos[:, :2], env.yaw, env.scan_points)
        want = np.clip(env.base_pos[:, 2:3] - 0.5 - heights, -1.0, 1.0) * 5.0
        np.testing.assert_array_equal(obs["critic"][:, 48:].numpy(), want.astype(np.float32))


def reference_observations(env, ids, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The original observation code (concatenate, scale, clip, noise), as (clean, noisy) float32."""
    sel = slice(None) if ids is None else ids
    vectors = [getattr(env, name)[sel] for name in ("base_lin_vel", "base_ang_vel", "projected_gravity")]
    parts = [*vectors, env.commands[sel, :3], env.dof_pos[sel] - env.default_dof_pos, env.dof_vel[sel]]
    obs = [np.concatenate(parts, axis=1) * env.obs_scale, env.actions[sel]]
    if len(env.scan_points):
        heights = reference_sample_heights(env.terrain, env.base_pos[sel, :2], env.yaw[sel], env.scan_points)
        obs.append(np.clip(env.base_pos[sel, 2:3] - 0.5 - heights, -1.0, 1.0) * 5.0)
    clean = np.clip(np.concatenate(obs, axis=1), -100.0, 100.0)
    noisy = clean + rng.uniform(-1.0, 1.0, size=clean.shape) * env.noise_vec
    return clean.astype(np.float32), noisy.astype(np.float32)


def test_observations_bit_identical_to_reference():
    import copy

    for terrain in ("plane", "stairs"):
        env = mapl.make_vec_env(terrain, 48, seed=2)
        gen = torch.Generator().manual_seed(1)
        for step in range(25):
            env.step(torch.rand(48, 12, generator=gen) * 4 - 2)
            ids = None if step % 2 else np.array([3, 0, 17, 40])
            rng = copy.deepcopy(env.rng)
            got = env._compute_observations(ids)
            clean, noisy = reference_observations(env, ids, rng)
            np.testing.assert_array_equal(got["critic"].numpy(), clean)
            np.testing.assert_array_equal(got["policy"].numpy(), noisy)
