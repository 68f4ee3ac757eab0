"""The pair view's clips: each trajectory's joint states replayed on its run's scene, rendered on one thread.

The GL context belongs to the thread that made it, so one worker owns the renderer; finished clips are kept (a
few hundred kB each) so that the page can loop and revisit them. The scene comes from the run's config.yaml;
without one, only trajectories recorded on the plane can be shown.
"""

from __future__ import annotations

from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from mapl.errors import MaplError
from mapl.sim.config import CONTROL_RATE_HZ  # a clip frame is REPLAY_STRIDE control steps

PLANE_TYPE = 0  # the state record's terrain_type of the plane
KEPT_CLIPS = 64


class ClipUnavailable(Exception):
    """Why one trajectory has no clip (shown to the user as is)."""


def _load_scene(run_dir: Path | None) -> tuple[bool, Any]:
    """(whether the run's config was found, its terrain or None for the plane)."""
    from mapl.training import run_dir as rd

    if run_dir is None or not (run_dir / rd.CONFIG_FILE).is_file():
        return False, None
    from mapl.video.replay import run_terrain

    return True, run_terrain(rd.load_config(run_dir))


class ClipThread:
    """Renders and keeps MP4 clips of stored trajectories; ``clip`` may be called from any thread."""

    def __init__(self, run_dir: Path | None) -> None:
        self.run_dir = run_dir
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mapl-ui-clips")
        self._clips: Any = None
        self._scene: tuple[bool, Any] | None = None
        self._kept: OrderedDict[int, bytes] = OrderedDict()

    def clip(self, traj_id: int, qpos: np.ndarray, stride: int, terrain_type: int) -> bytes:
        """The MP4 of one trajectory; ClipUnavailable with the reason when it cannot be drawn."""
        return self._pool.submit(self._clip, traj_id, qpos, stride, terrain_type).result()

    def _clip(self, traj_id: int, qpos: np.ndarray, stride: int, terrain_type: int) -> bytes:
        if traj_id in self._kept:
            self._kept.move_to_end(traj_id)
            return self._kept[traj_id]
        if self._scene is None:
            try:
                self._scene = _load_scene(self.run_dir)
            except MaplError as exc:  # a damaged config.yaml: the rest of the page still works
                raise ClipUnavailable(f"no clip: {exc}") from None
        has_config, terrain = self._scene
        if not has_config and terrain_type != PLANE_TYPE:
            raise ClipUnavailable("no clip: the run's config.yaml is needed to rebuild its terrain")
        if self._clips is None:
            from mapl.video.replay import TrajectoryClips

            self._clips = TrajectoryClips(terrain)
        try:
            data = self._clips.mp4(qpos, CONTROL_RATE_HZ / stride)
        except MaplError as exc:  # no headless OpenGL, no MP4 writer
            raise ClipUnavailable(f"no clip: {exc}") from None
        self._kept[traj_id] = data
        while len(self._kept) > KEPT_CLIPS:
            self._kept.popitem(last=False)
        return data

    def close(self) -> None:
        def free() -> None:
            if self._clips is not None:
                self._clips.close()

        self._pool.submit(free).result()
        self._pool.shutdown()
