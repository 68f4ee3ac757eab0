"""Clips of recorded trajectories: their joint states set frame by frame (no physics) and drawn offscreen.

A trajectory keeps its MuJoCo ``qpos`` every ``REPLAY_STRIDE`` control steps (``mapl.trajectories.recorder``), in world
coordinates, so replaying it needs only the scene it was recorded on: the plane, or the run's terrain rebuilt from
its config and seed (the terrain is the first thing the env draws from its seeded generator). The camera is fixed
for the whole clip, aimed at the middle of the base's path, so the ground shows how far and how straight it went.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import mujoco
import numpy as np

from mapl.config.run import RunConfig
from mapl.errors import ConfigError
from mapl.sim.scene import build_model
from mapl.sim.state_record import REPLAY_FIELDS
from mapl.sim.terrain import Terrain
from mapl.video.render import (
    LIGHT_HEIGHT,
    TERRAIN_LIGHT_DIR,
    OffscreenRenderer,
    TerrainWindow,
    add_ground_grid,
    draw_overlay,
    open_mp4_writer,
)

QPOS_WIDTH = REPLAY_FIELDS["qpos"][0][0]
HEADLIGHT_AMBIENT = 0.45


@dataclass
class ClipSettings:
    """Frame size (even, for H.264) and the fixed camera's angles (degrees) and least distance (m)."""

    width: int = 320
    height: int = 240
    azimuth: float = 135.0
    elevation: float = -25.0
    distance: float = 1.6


def run_terrain(config: RunConfig) -> Terrain | None:
    """The terrain a run's envs were built on (None for the plane), from its config.yaml contents."""

    env_cfg = config.env_config(num_envs=1)
    if env_cfg.terrain == "plane":
        return None
    return Terrain(env_cfg.terrain_grid, seed=np.random.default_rng(config.seed))


class TrajectoryClips:
    """Draws trajectories on one scene. Holds a GL context: use it from the thread that made it, then close."""

    def __init__(self, terrain: Terrain | None, settings: ClipSettings | None = None) -> None:
        self.settings = settings or ClipSettings()
        self.window = TerrainWindow(terrain) if terrain is not None else None
        model = self.window.model() if self.window is not None else _plane_model()
        model.light_castshadow[:] = 0  # shadows were 2/3 of a frame in software OpenGL (docs/benchmarks.md)
        model.vis.headlight.ambient[:] = HEADLIGHT_AMBIENT  # small clips: a brighter robot reads better
        if self.window is not None:
            model.light_dir[:] = np.asarray(TERRAIN_LIGHT_DIR) / np.linalg.norm(TERRAIN_LIGHT_DIR)
        self.model, self.data = model, mujoco.MjData(model)
        # lights above the clip's centre, aimed along their direction at it (as mapl render does)
        self._light_offset = -model.light_dir * (LIGHT_HEIGHT / np.maximum(-model.light_dir[:, 2:3], 1e-3))
        self._renderer: OffscreenRenderer | None = None

    def frames(self, qpos: np.ndarray, seconds_per_frame: float | None = None) -> list[np.ndarray]:
        """RGB frames (height, width, 3), one per row of ``qpos`` (frames, 19); a clock when a frame time is given."""
        qpos = np.asarray(qpos, np.float64)
        if qpos.ndim != 2 or qpos.shape[1] != QPOS_WIDTH or not len(qpos) or not np.isfinite(qpos).all():
            raise ConfigError(f"joint states must be finite and (frames, {QPOS_WIDTH}), got {qpos.shape}")
        if self._renderer is None:
            self._renderer = OffscreenRenderer(self.model, self.settings.width, self.settings.height)
        centre = qpos[:, :3].mean(axis=0)
        if self.window is not None and self.window.follow(self.model, self.data, centre[:2]):
            self._renderer.upload_hfield(self.model.hfield("window").id)
        camera = self._camera(qpos[:, :3], centre)
        light = self.model.light_pos.copy()
        self.model.light_pos[:] = centre + self._light_offset
        decorate = (
            (lambda scene: add_ground_grid(scene, centre, half_extent=4.0, spacing=0.5)) if not self.window else None
        )
        out = []
        try:
            for i, q in enumerate(qpos):
                self.data.qpos[:] = q
                mujoco.mj_kinematics(self.model, self.data)
                frame = self._renderer.render(self.data, camera, decorate)
                if seconds_per_frame is not None:
                    frame = draw_overlay(frame, [f"t {(i + 1) * seconds_per_frame:4.2f} s"])
                out.append(frame)
        finally:
            self.model.light_pos[:] = light
        return out

    def mp4(self, qpos: np.ndarray, fps: float) -> bytes:
        """The clip as H.264 MP4 bytes, played at ``fps`` frames per second (real time: the recording rate)."""
        frames = self.frames(qpos, 1.0 / fps)
        with tempfile.TemporaryDirectory(prefix="mapl-clip-") as tmp:
            path = os.path.join(tmp, "clip.mp4")
            writer = open_mp4_writer(path, fps)
            try:
                for frame in frames:
                    writer.append_data(frame)
            finally:
                writer.close()
            with open(path, "rb") as fh:
                return fh.read()

    def _camera(self, path: np.ndarray, centre: np.ndarray) -> mujoco.MjvCamera:
        s = self.settings
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE.value
        camera.azimuth, camera.elevation = s.azimuth, s.elevation
        extent = float(np.linalg.norm(path.max(axis=0) - path.min(axis=0)))
        camera.distance = max(s.distance, 1.2 * extent + 0.8)
        camera.lookat[:] = centre
        return camera

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _plane_model() -> mujoco.MjModel:
    from mapl.sim.config import PhysicsConfig

    return build_model(PhysicsConfig())
