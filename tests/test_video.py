"""``mapl render``: a tiny run rendered offscreen to MP4 and read back; fixed commands; the terrain window."""

from __future__ import annotations

import imageio.v2 as imageio
import mujoco
import numpy as np
import pytest
import torch

from mapl.cli import main
from mapl.errors import MaplError

from .tiny_runs import TINY_PPO


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("video") / "run"
    assert main(["train", "--iterations", "1", "--out", str(run), *TINY_PPO, "--seed", "2"]) == 0
    return run


def require_gl() -> None:
    """Skip when this machine cannot create a headless OpenGL context (no libEGL / OSMesa)."""
    from mapl.video.render import OffscreenRenderer

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
    try:
        OffscreenRenderer(model, 16, 16).close()
    except MaplError as exc:
        pytest.skip(f"no headless OpenGL here: {exc}")


def test_render_writes_readable_mp4(tiny_run, tmp_path, capsys):
    require_gl()
    out = tmp_path / "clip.mp4"
    args = ["render", str(tiny_run), "--out", str(out), "--seconds", "1", "--fps", "25"]
    assert main([*args, "--width", "160", "--height", "120", "--no-progress"]) == 0
    assert "frames/s" in capsys.readouterr().out
    reader = imageio.get_reader(out)
    assert reader.get_meta_data()["fps"] == 25
    frames = np.stack([frame for frame in reader.iter_data()]).astype(np.int16)
    reader.close()
    assert frames.shape == (25, 120, 160, 3)
    assert frames.mean() > 30  # the lit ground, not a black frame
    assert np.abs(np.diff(frames, axis=0)).max() > 50  # frames differ (the robot, the clock on the overlay)
    assert frames[:, :25, :80].max() > 200  # the white overlay text in the top-left corner
    assert not list(tmp_path.glob("*.partial.mp4"))


def test_fixed_command_is_held_and_default_out(tiny_run):
    require_gl()
    from mapl.video.render import VideoSettings, render_run

    settings = VideoSettings(seconds=0.2, fps=50, width=64, height=48, progress=False)
    result = render_run(tiny_run, None, settings, command=(0.5, 0.0, 0.3))
    assert result.path == tiny_run / "walk.mp4" and result.path.stat().st_size > 0
    assert (result.frames, result.steps) == (10, 10)
    np.testing.assert_allclose(result.commands, np.tile([0.5, 0.0, 0.3], (10, 1)))
    assert result.frames_per_s > 0


def test_yaw_rate_survives_a_reset(tiny_run):
    from mapl.training.run_dir import load_config
    from mapl.video.render import hold_yaw_rate, make_render_env

    env = make_render_env(load_config(tiny_run), command=(0.5, -0.2, 0.3))
    try:
        assert env.num_envs == 1 and not env.cfg.commands.heading_command and not env.cfg.domain_rand.push_robots
        np.testing.assert_allclose(env.commands[0, :3], [0.5, -0.2, 0.3])
        env.inject_fault([0])  # the env resets env 0 in this step; fixed commands zero the yaw rate then
        env.step(torch.zeros(1, 12))
        assert env.commands[0, 2] == 0.0
        obs = hold_yaw_rate(env, 0.3)
        np.testing.assert_allclose(env.commands[0, :3], [0.5, -0.2, 0.3])
        np.testing.assert_allclose(obs["critic"][0, 9:12].numpy(), [1.0, -0.4, 0.075], rtol=1e-6)  # scaled
    finally:
        env.close()


def test_terrain_window_matches_the_physics_heightfield():
    from mapl.sim.config import PhysicsConfig
    from mapl.sim.scene import build_model
    from mapl.sim.terrain import Terrain, TerrainConfig
    from mapl.video.render import TerrainWindow

    terrain = Terrain(TerrainConfig(kind="stairs", num_rows=3, num_cols=2, border_size=4.0), seed=0)
    physics = build_model(PhysicsConfig(), terrain)
    window = TerrainWindow(terrain, size_m=8.0)
    model = window.model()
    assert model.nq == physics.nq and model.nv == physics.nv
    data, pdata = mujoco.MjData(model), mujoco.MjData(physics)
    data.qpos[:3] = pdata.qpos[:3] = (-50.0, -50.0, 0.0)  # the robot out of the rays' way
    rng = np.random.default_rng(0)
    geom = np.zeros(1, np.int32)
    for center in ((4.0, 4.0), (20.0, 12.0)):  # the second is outside the first window: it moves
        assert window.follow(model, data, np.array(center))
        assert not window.follow(model, data, np.array(center) + 0.5)  # small moves keep the window
        mujoco.mj_kinematics(model, data)
        mujoco.mj_kinematics(physics, pdata)
        for xy in np.array(center) + rng.uniform(-3.5, 3.5, size=(20, 2)):
            start, down = np.array([xy[0], xy[1], 10.0]), np.array([0.0, 0.0, -1.0])
            ours = mujoco.mj_ray(model, data, start, down, None, 1, -1, geom)
            assert model.geom(int(geom[0])).name == "ground"
            theirs = mujoco.mj_ray(physics, pdata, start, down, None, 1, -1, geom)
            assert ours == pytest.approx(theirs, abs=1e-5)


def test_bad_input_is_one_line(tiny_run, capsys, monkeypatch):
    run = str(tiny_run)
    cases = [
        (["--width", "161"], "--width must be even"),
        (["--fps", "7"], "choose one of 1, 2, 5, 10, 25, 50"),
        (["--command", "1,2"], "VX,VY,YAW"),
        (["--terrain-level", "2"], "uneven terrain"),
        (["--out", "clip.gif"], ".mp4"),
    ]
    for extra, message in cases:
        assert main(["render", run, "--no-progress", *extra]) == 2
        assert message in capsys.readouterr().err
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    assert main(["render", run, "--no-progress"]) == 2
    assert "egl or osmesa" in capsys.readouterr().err
