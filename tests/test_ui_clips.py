"""Joint states kept per trajectory and the pair view's clips: recorded, stored, replayed on the right scene."""

from __future__ import annotations

import dataclasses
import json
import threading
import time

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from mapl.errors import ConfigError
from mapl.sim.config import make_env_config
from mapl.sim.locomotion import LocomotionEnv
from mapl.store.label_store import LabelStore
from mapl.trajectories.buffer import TrajectoryBuffer
from mapl.trajectories.recorder import REPLAY_STRIDE, TrajectoryRecorder
from mapl.ui.server import make_server

from .preferences.helpers import batch
from .test_ui import make_run, request
from .test_video import require_gl


def rollout(terrain: str, seed: int, steps: int = 130, num_envs: int = 4) -> tuple[LocomotionEnv, TrajectoryBuffer]:
    env = LocomotionEnv(make_env_config(terrain, num_envs, **{"physics": {"num_threads": 1}}), seed=seed)
    buffer = TrajectoryBuffer(100)
    recorder = TrajectoryRecorder(num_envs, buffer)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        env.step(0.3 * torch.randn(num_envs, 12, generator=gen))
        recorder.add(env.state_record)
    return env, buffer


def test_trajectories_keep_the_joint_states_of_every_other_step_ending_on_the_last():
    env, buffer = rollout("plane", seed=1)
    got = buffer.all()
    assert got.qpos.shape == (len(got), 60 // REPLAY_STRIDE, 19)
    # on the plane the base z is the recorded base height, step for step (the record is written before resets)
    np.testing.assert_allclose(
        got.qpos[:, :, 2], got.steps["base_height"][:, REPLAY_STRIDE - 1 :: REPLAY_STRIDE], atol=1e-6
    )
    assert np.allclose(np.linalg.norm(got.qpos[:, :, 3:7], axis=2), 1.0, atol=1e-5)  # unit quaternions
    env.close()


def test_a_run_config_rebuilds_the_terrain_the_trajectories_were_recorded_on(tmp_path):
    from mapl.config.run import RunConfig
    from mapl.video.replay import run_terrain

    env, buffer = rollout("stairs", seed=7)
    got = buffer.all()
    terrain = run_terrain(RunConfig("expert", 7, "cpu", "cpu", env.cfg, {}))
    ground = got.qpos[:, :, 2] - got.steps["base_height"][:, REPLAY_STRIDE - 1 :: REPLAY_STRIDE]
    np.testing.assert_allclose(terrain.height_at(got.qpos[:, :, :2]), ground, atol=1e-5)
    assert np.abs(ground).max() > 0.2  # the robots stood on steps, not only on flat ground
    obstacles = RunConfig("expert", 7, "cpu", "cpu", make_env_config("obstacles", 4), {})
    same, other = run_terrain(obstacles).heights, run_terrain(dataclasses.replace(obstacles, seed=8)).heights
    assert np.array_equal(same, run_terrain(obstacles).heights) and not np.array_equal(same, other)  # seeded
    env.close()


def test_joint_states_survive_the_buffer_file_and_the_store(tmp_path):
    _, buffer = rollout("plane", seed=2, steps=70)
    buffer.save(tmp_path / "t.npz")
    loaded = TrajectoryBuffer.load(tmp_path / "t.npz").all()
    np.testing.assert_array_equal(loaded.qpos, buffer.all().qpos)
    with LabelStore.open(tmp_path / "labels.sqlite") as store:
        store.add_trajectories(loaded)
        qpos, stride = store.joint_states(int(loaded.ids[0]))
        np.testing.assert_array_equal(qpos, loaded.qpos[0])
        assert stride == REPLAY_STRIDE
        store.add_trajectories(batch(2, first_id=1000))  # without joint states: none kept, no error
        assert store.joint_states(1000) is None
        store._con.execute("UPDATE trajectory_qpos SET qpos = x'00' WHERE traj_id = ?", (int(loaded.ids[0]),))
        with pytest.raises(ConfigError, match="damaged"):
            store.joint_states(int(loaded.ids[0]))


def test_a_trajectory_file_with_mismatched_joint_states_is_refused(tmp_path):
    _, buffer = rollout("plane", seed=3, steps=70)
    buffer.save(tmp_path / "t.npz")
    with np.load(tmp_path / "t.npz") as f:
        arrays = {k: f[k] for k in f.files}
    arrays["qpos"] = arrays["qpos"][:, :, :5]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ConfigError, match="joint states"):
        TrajectoryBuffer.load(tmp_path / "bad.npz")


def test_the_server_renders_each_trajectorys_clip_once(tmp_path):
    """/api/clip: an H.264 MP4 of the stored motion (the base moves across the frames), kept after the first."""
    require_gl()
    info = make_run(tmp_path)
    with LabelStore.open(tmp_path / "labels.sqlite") as store:
        store.add_trajectories(batch(1, first_id=500))  # no joint states
        store._con.execute("UPDATE trajectories SET terrain_type = 2 WHERE traj_id = 1")  # stairs, no config
    server = make_server(tmp_path / "labels.sqlite", tmp_path, port=0, who="tester")
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        status, _, body = request(server, "GET", f"/api/pair?id={int(info['pair_ids'][0])}")
        pair = json.loads(body)
        assert status == 200 and pair["clips"] == {"a": True, "b": True}
        traj = pair["traj_a"] if pair["traj_a"] != 1 else pair["traj_b"]
        start = time.perf_counter()
        status, headers, clip = request(server, "GET", f"/api/clip?traj={traj}")
        first = time.perf_counter() - start
        assert status == 200 and headers["Content-Type"] == "video/mp4" and clip[4:8] == b"ftyp"
        (tmp_path / "clip.mp4").write_bytes(clip)
        frames = imageio.mimread(tmp_path / "clip.mp4", format="FFMPEG")
        assert len(frames) == 30 and frames[0].shape == (240, 320, 3)
        assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0  # it moved
        start = time.perf_counter()
        assert request(server, "GET", f"/api/clip?traj={traj}")[2] == clip
        assert time.perf_counter() - start < first / 3
        for path, code, reason in (
            ("/api/clip?traj=500", 404, "without its joint states"),
            ("/api/clip?traj=1", 404, "config.yaml is needed"),
            ("/api/clip?traj=x", 400, "numeric"),
            ("/api/clip?traj=1&traj=2", 400, "numeric"),
        ):
            status, _, body = request(server, "GET", path)
            assert status == code and reason in body.decode(), (path, body)
    finally:
        server.shutdown()
        server.server_close()
        server.store.close()
