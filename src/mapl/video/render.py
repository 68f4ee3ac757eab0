"""Render a policy rollout offscreen to MP4: a tracking camera on env 0, the command and velocity overlaid.

Headless only. The OpenGL context comes from ``MUJOCO_GL``: ``egl`` (the default when unset) or ``osmesa``;
a windowing backend (glfw, glx) is refused. The env is stepped exactly as in training and ``mapl eval``
(``mujoco.rollout``, one call per policy step); after every ``steps_per_frame`` steps env 0's state is copied
into an ``MjData`` (``mj_setState`` + ``mj_forward``) and drawn with ``mjr_render``.
"""

from __future__ import annotations

import copy
import ctypes.util
import functools
import importlib
import math
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch
from tensordict import TensorDict

from mapl.config.run import RunConfig
from mapl.errors import ConfigError, MaplError
from mapl.sim.arrays import host
from mapl.sim.locomotion import ST_QPOS, ST_QVEL, LocomotionEnv
from mapl.sim.scene import robot_xml
from mapl.sim.terrain import Terrain

HEADLESS_BACKENDS = {"egl": "EGL", "osmesa": "OSMesa"}  # MUJOCO_GL -> the system library it loads
SYSTEM_PACKAGES = (
    "install the system packages for headless OpenGL: Debian/Ubuntu 'apt-get install libegl1 libgl1-mesa-dri' "
    "for EGL (scripts/install_system_deps.sh does this), or 'apt-get install libosmesa6' and set MUJOCO_GL=osmesa"
)
MAX_SIZE = 4096
GROUND_RGBA = "0.5 0.55 0.5 1"  # as mapl.sim.scene
TERRAIN_WINDOW_M = 32.0
TERRAIN_LIGHT_DIR = (0.4, 0.6, -1.0)  # slanted on uneven terrain, so that stair treads and risers shade apart
LIGHT_HEIGHT = 4.0  # lights follow the base, this high above it, aimed at it (MuJoCo's shadow map is centred
# on the light's axis and sized by the model's extent)
MEASURE_WINDOW_S = 0.2  # the measured velocity on the overlay is a trailing mean over this window
MAX_SHADOW_SIZE = 2048  # MuJoCo's default 4096 costs software OpenGL (Mesa llvmpipe) a third of its frame rate

Policy = Callable[[TensorDict], torch.Tensor]


# ---------------------------------------------------------------------------------------------- GL context
def gl_backend() -> str:
    """The headless GL backend to use: ``MUJOCO_GL`` (set to ``egl`` when unset), which must be egl or osmesa."""
    name = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not name:
        name = os.environ["MUJOCO_GL"] = "egl"
    if name not in HEADLESS_BACKENDS:
        raise ConfigError(
            f"mapl render draws offscreen without a window: MUJOCO_GL must be egl or osmesa (or unset), got {name!r}"
        )
    return name


class OffscreenRenderer:
    """A headless OpenGL context and a MuJoCo render context for one model and one image size."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, max_geom: int = 2000) -> None:
        self._gl: Any = None
        self._mjr: mujoco.MjrContext | None = None
        backend = gl_backend()
        vis = model.vis.global_
        vis.offwidth, vis.offheight = max(vis.offwidth, width), max(vis.offheight, height)
        self.model, self.width, self.height = model, width, height
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.option = mujoco.MjvOption()
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        if ctypes.util.find_library(HEADLESS_BACKENDS[backend]) is None:  # before PyOpenGL fails noisily
            raise MaplError(f"lib{HEADLESS_BACKENDS[backend]} not found (MUJOCO_GL={backend}); {SYSTEM_PACKAGES}")
        try:
            context_cls = importlib.import_module(f"mujoco.{backend}").GLContext
            self._gl = context_cls(width, height)
            self._gl.make_current()
            self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr)
        except Exception as exc:  # any failure here means: no usable headless OpenGL on this machine
            self.close()
            reason = " ".join(f"{type(exc).__name__}: {exc}".split())
            raise MaplError(
                f"cannot create an offscreen OpenGL context (MUJOCO_GL={backend}; {reason}); {SYSTEM_PACKAGES}"
            ) from None

    def render(
        self,
        data: mujoco.MjData,
        camera: mujoco.MjvCamera,
        decorate: Callable[[mujoco.MjvScene], None] | None = None,
    ) -> np.ndarray:
        """The RGB image (height, width, 3) of ``data`` seen by ``camera``; ``decorate`` may add scene geoms."""
        if self._mjr is None:
            raise MaplError("the renderer is closed")
        self._gl.make_current()
        catmask = mujoco.mjtCatBit.mjCAT_ALL.value
        mujoco.mjv_updateScene(self.model, data, self.option, None, camera, catmask, self.scene)
        if decorate is not None:
            decorate(self.scene)
        mujoco.mjr_render(self.rect, self.scene, self._mjr)
        mujoco.mjr_readPixels(self._rgb, None, self.rect, self._mjr)
        return np.flipud(self._rgb).copy()  # OpenGL's rows run bottom-up

    def upload_hfield(self, hfield_id: int) -> None:
        """Send changed ``model.hfield_data`` to the GL context."""
        self._gl.make_current()
        mujoco.mjr_uploadHField(self.model, self._mjr, hfield_id)

    def close(self) -> None:
        """Free the render and GL contexts (idempotent)."""
        if self._mjr is not None:
            if self._gl is not None:
                self._gl.make_current()
            self._mjr.free()
            self._mjr = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------- camera, grid, text
@dataclass
class CameraSettings:
    """The tracking camera: looks at the base from a fixed azimuth, elevation (degrees) and distance (m)."""

    distance: float = 2.2
    azimuth: float = 135.0
    elevation: float = -20.0
    smoothing: float = 0.3  # per-frame blend of the look-at point towards the base (1: rigid)


class TrackingCamera:
    """A free ``MjvCamera`` whose look-at point follows the base (smoothed, snapped after a reset)."""

    def __init__(self, settings: CameraSettings) -> None:
        self.settings = settings
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE.value
        self.camera.distance = settings.distance
        self.camera.azimuth = settings.azimuth
        self.camera.elevation = settings.elevation
        self._lookat: np.ndarray | None = None

    def follow(self, base_pos: np.ndarray) -> mujoco.MjvCamera:
        target = np.asarray(base_pos, dtype=np.float64)
        if self._lookat is None or np.linalg.norm(target - self._lookat) > 1.0:
            self._lookat = target.copy()
        else:
            self._lookat += self.settings.smoothing * (target - self._lookat)
        self.camera.lookat[:] = self._lookat
        return self.camera


def add_ground_grid(
    scene: mujoco.MjvScene, center: np.ndarray, half_extent: float = 10.0, spacing: float = 1.0
) -> None:
    """Thin dark lines every ``spacing`` m on the ground plane around ``center`` (the plane is one flat colour)."""
    n = int(half_extent / spacing)
    x0, y0 = (round(float(c) / spacing) * spacing for c in center[:2])
    rgba = np.array([0.32, 0.36, 0.32, 1.0], dtype=np.float32)
    eye = np.eye(3).ravel()
    for k in range(-n, n + 1):
        for pos, size in (
            ((x0 + k * spacing, y0, 0.0005), (0.012, half_extent, 0.0005)),
            ((x0, y0 + k * spacing, 0.0005), (half_extent, 0.012, 0.0005)),
        ):
            if scene.ngeom >= scene.maxgeom:
                return
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_BOX.value, np.array(size), np.array(pos), eye, rgba)
            scene.ngeom += 1


class TerrainWindow:
    """A square window of a terrain's heightfield that moves with the robot, for a render-only model.

    The env's field (130 m square by default, 1.7 million samples) costs software OpenGL over a second per
    frame; a 32 m window, aligned to the terrain's samples (same heights as the physics), is re-centred and
    re-uploaded when the base is more than a quarter of its side from its centre. A flat plane at the lowest
    height fills the view beyond it.
    """

    def __init__(self, terrain: Terrain, size_m: float = TERRAIN_WINDOW_M) -> None:
        self.terrain = terrain
        cfg = terrain.cfg
        self.hs, self.vs, self.border = cfg.horizontal_scale, cfg.vertical_scale, cfg.border_size
        raw = terrain.height_raw  # (x samples, y samples)
        n = int(round(size_m / self.hs)) + 1
        self.nx, self.ny = min(n, raw.shape[0]), min(n, raw.shape[1])
        self.lo = int(raw.min())
        self.span = max(int(raw.max()) - self.lo, 1)
        self.reach = size_m / 4
        self.start: tuple[int, int] | None = None  # sample index of the window's corner

    def model(self) -> mujoco.MjModel:
        """The robot on this window (no sensors; the same qpos / qvel layout as the env's model)."""
        rx, ry = (self.nx - 1) * self.hs / 2, (self.ny - 1) * self.hs / 2
        size = f"{rx:.9g} {ry:.9g} {self.span * self.vs:.9g} 1"
        low = self.lo * self.vs
        asset = f'<asset><hfield name="window" nrow="{self.ny}" ncol="{self.nx}" size="{size}"/></asset>'
        ground = (
            f'<geom name="far_ground" type="plane" size="0 0 0.05" pos="0 0 {low - 0.002:.9g}" '
            f'rgba="{GROUND_RGBA}" contype="0" conaffinity="0"/>'
            f'<body name="window" mocap="true"><geom name="ground" type="hfield" hfield="window" '
            f'rgba="{GROUND_RGBA}" contype="0" conaffinity="0"/></body>'
        )
        xml = robot_xml().replace("<worldbody>", asset + "<worldbody>", 1)
        return mujoco.MjModel.from_xml_string(xml.replace("</worldbody>", ground + "</worldbody>", 1))

    def follow(self, model: mujoco.MjModel, data: mujoco.MjData, base_xy: np.ndarray) -> bool:
        """Re-centre on ``base_xy`` if needed (writes ``hfield_data`` and the mocap position); True if moved."""
        if self.start is not None:
            cx = (self.start[0] + (self.nx - 1) / 2) * self.hs - self.border
            cy = (self.start[1] + (self.ny - 1) / 2) * self.hs - self.border
            if abs(base_xy[0] - cx) <= self.reach and abs(base_xy[1] - cy) <= self.reach:
                return False
        raw = self.terrain.height_raw
        px = int(np.clip(round((base_xy[0] + self.border) / self.hs) - (self.nx - 1) // 2, 0, raw.shape[0] - self.nx))
        py = int(np.clip(round((base_xy[1] + self.border) / self.hs) - (self.ny - 1) // 2, 0, raw.shape[1] - self.ny))
        self.start = (px, py)
        block = raw[px : px + self.nx, py : py + self.ny].T  # MuJoCo rows run along y
        hfield = model.hfield("window")
        adr = int(model.hfield_adr[hfield.id])
        model.hfield_data[adr : adr + self.nx * self.ny] = ((block - self.lo) / self.span).astype(np.float32).ravel()
        data.mocap_pos[0, 0] = (px + (self.nx - 1) / 2) * self.hs - self.border
        data.mocap_pos[0, 1] = (py + (self.ny - 1) / 2) * self.hs - self.border
        data.mocap_pos[0, 2] = self.lo * self.vs
        return True


@functools.lru_cache(maxsize=8)
def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)  # scalable with FreeType (Pillow >= 10.1)
    except TypeError:
        return ImageFont.load_default()


def draw_overlay(frame: np.ndarray, lines: list[str]) -> np.ndarray:
    """``lines`` of white text on a translucent box in the top-left corner of an RGB frame."""
    from PIL import Image, ImageDraw

    height = frame.shape[0]
    font = _font(max(8, round(height / 28)))
    pad = max(2, height // 80)
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image, "RGBA")
    text = "\n".join(lines)
    left, top, right, bottom = draw.multiline_textbbox((2 * pad, 2 * pad), text, font=font, spacing=pad)
    draw.rectangle((pad, pad, right + pad, bottom + pad), fill=(0, 0, 0, 150))
    draw.multiline_text((2 * pad, 2 * pad), text, font=font, fill=(255, 255, 255, 255), spacing=pad)
    return np.asarray(image)


def overlay_lines(command: np.ndarray, measured: np.ndarray, t: float, place: str) -> list[str]:
    """The overlay text: command and measured (vx, vy m/s in the base frame; yaw rate rad/s), time, terrain."""
    return [
        f"command   vx {command[0]:+.2f}  vy {command[1]:+.2f}  wz {command[2]:+.2f}",
        f"measured  vx {measured[0]:+.2f}  vy {measured[1]:+.2f}  wz {measured[2]:+.2f}",
        f"t {t:5.2f} s   {place}",
    ]


# ---------------------------------------------------------------------------------------------- env setup
def parse_command(text: str) -> tuple[float, float, float]:
    """``"VX,VY,YAW"`` (m/s, m/s, rad/s) as three floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--command must be VX,VY,YAW (three numbers: m/s, m/s, rad/s), got {text!r}")
    return values  # type: ignore[return-value]


def make_render_env(
    config: RunConfig,
    seed: int = 0,
    command: tuple[float, float, float] | None = None,
    terrain_level: int | None = None,
) -> LocomotionEnv:
    """One robot of a run's env (pushes and curriculum off, one physics thread), optionally on a fixed
    terrain level and with a fixed command."""
    from mapl.training import run_dir as rd

    env_dict = dict(rd.env_config_to_dict(config.env), num_envs=1, curriculum=False)
    env_dict["domain_rand"] = dict(env_dict.get("domain_rand", {}), push_robots=False)
    env_dict["physics"] = dict(env_dict.get("physics", {}), num_threads=1)
    if command is not None:  # the yaw rate is commanded directly, not derived from a heading
        env_dict["commands"] = dict(env_dict.get("commands", {}), heading_command=False)
    env = LocomotionEnv(rd.env_config_from_dict(env_dict), seed=seed, device="cpu")
    if terrain_level is not None:
        place_on_level(env, terrain_level)
    if command is not None:
        env.fix_commands(command[0], command[1], 0.0)
        hold_yaw_rate(env, command[2])
    return env


def place_on_level(env: LocomotionEnv, level: int) -> None:
    """Reset every env onto terrain difficulty row ``level`` (its column is kept), with the CLI's wording."""
    if env.terrain is None:
        raise ConfigError("--terrain-level needs a run on an uneven terrain; this run is on the plane")
    rows = env.cfg.terrain_grid.num_rows
    if not 0 <= level < rows:
        raise ConfigError(f"--terrain-level must be in 0..{rows - 1}, got {level}")
    env.reset_to_level(level)


def hold_yaw_rate(env: LocomotionEnv, yaw_rate: float) -> TensorDict:
    """Keep a fixed yaw-rate command: without heading mode the env's fixed commands zero it at every resample."""
    return env.hold_yaw_rate(yaw_rate)


def steps_per_frame(fps: int, policy_dt: float) -> int:
    """Policy steps between frames; ``fps`` must divide the policy rate ``1 / policy_dt``."""
    rate = 1.0 / policy_dt
    k = round(rate / fps) if fps > 0 else 0
    if k < 1 or abs(k * fps * policy_dt - 1.0) > 1e-6:
        valid = [f for f in range(1, int(rate) + 1) if abs(rate / f - round(rate / f)) < 1e-6]
        raise ConfigError(
            f"--fps {fps} must divide the policy rate of {rate:g} Hz (one frame every N steps): "
            f"choose one of {', '.join(map(str, valid))}"
        )
    return k


# ---------------------------------------------------------------------------------------------- the video
def open_mp4_writer(path: str | os.PathLike, fps: float, name: str | os.PathLike | None = None) -> Any:
    """An imageio writer of H.264 / yuv420p MP4 (imageio-ffmpeg bundles its own ffmpeg); ``name`` for errors."""
    import imageio.v2 as imageio

    try:
        return imageio.get_writer(
            path,
            format="FFMPEG",
            mode="I",
            fps=fps,
            codec="libx264",
            pixelformat="yuv420p",
            quality=6,
            macro_block_size=2,
            ffmpeg_log_level="error",
        )
    except (OSError, RuntimeError, ValueError) as exc:
        raise MaplError(f"cannot start the MP4 writer (imageio-ffmpeg) for {name or path}: {exc}") from None


def shadow_map_size(width: int, height: int) -> int:
    """A shadow map about twice the frame's larger side (a power of two in 512..MAX_SHADOW_SIZE)."""
    return int(min(MAX_SHADOW_SIZE, max(512, 2 ** math.ceil(math.log2(2 * max(width, height))))))


@dataclass
class VideoSettings:
    """What to render: duration, frame rate, size, anti-aliasing, camera, progress bar."""

    seconds: float = 10.0
    fps: int = 50
    width: int = 640
    height: int = 480
    msaa: int = 0  # multisamples: 4 is free on a GPU, but halves software OpenGL's frame rate or worse
    camera: CameraSettings = field(default_factory=CameraSettings)
    progress: bool = True

    def validate(self) -> None:
        for name, value in (("width", self.width), ("height", self.height)):
            if value < 16 or value > MAX_SIZE or value % 2:
                raise ConfigError(f"--{name} must be even and in 16..{MAX_SIZE} (H.264 yuv420p), got {value}")
        if not 0 <= self.msaa <= 16:
            raise ConfigError(f"--msaa must be in 0..16, got {self.msaa}")
        if not (self.seconds > 0 and math.isfinite(self.seconds)):
            raise ConfigError(f"--seconds must be > 0, got {self.seconds}")
        if round(self.seconds * self.fps) < 1:
            raise ConfigError(f"--seconds {self.seconds} at --fps {self.fps} gives no frame")


@dataclass
class RenderResult:
    """What was written, with the per-frame command and measured velocity shown on the overlay."""

    path: Path
    frames: int
    steps: int
    wall_s: float
    render_s: float  # OpenGL drawing, pixel read-back and overlay (no physics, policy or encoding)
    commands: np.ndarray  # (frames, 3): vx, vy, yaw rate
    measured: np.ndarray  # (frames, 3): mean vx, vy (base frame) and yaw rate over the last MEASURE_WINDOW_S

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else float("inf")


def render_video(
    env: LocomotionEnv,
    policy: Policy,
    out: Path,
    settings: VideoSettings,
    yaw_rate: float | None = None,
) -> RenderResult:
    """Roll ``policy`` out on ``env`` and write env 0 to the MP4 ``out`` (H.264, yuv420p).

    ``yaw_rate`` holds a fixed yaw-rate command (see ``hold_yaw_rate``). The file appears only when complete.
    """
    from tqdm import tqdm

    settings.validate()
    k = steps_per_frame(settings.fps, env.dt)
    num_frames = round(settings.seconds * settings.fps)
    average = max(k, round(MEASURE_WINDOW_S / env.dt))
    # A render-only model (offscreen buffer, shadows, samples, terrain window); the env's models are untouched.
    window = TerrainWindow(env.terrain) if env.terrain is not None else None
    model = window.model() if window is not None else copy.copy(env.models[0])
    model.vis.quality.shadowsize = shadow_map_size(settings.width, settings.height)
    model.vis.quality.offsamples = settings.msaa
    if window is not None:
        model.light_dir[:] = np.asarray(TERRAIN_LIGHT_DIR) / np.linalg.norm(TERRAIN_LIGHT_DIR)
    light_offset = -model.light_dir * (LIGHT_HEIGHT / np.maximum(-model.light_dir[:, 2:3], 1e-3))
    data = mujoco.MjData(model)
    if window is not None:
        window.follow(model, data, host(env.state[0, ST_QPOS])[:2])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.stem + ".partial" + out.suffix)
    camera = TrackingCamera(settings.camera)
    history: deque[tuple[float, float, float]] = deque(maxlen=average)
    commands, measured = np.zeros((num_frames, 3)), np.zeros((num_frames, 3))
    decorate = (lambda scene: add_ground_grid(scene, data.qpos[:2])) if env.terrain is None else None
    render_s, start = 0.0, time.perf_counter()
    with OffscreenRenderer(model, settings.width, settings.height) as renderer:
        writer = open_mp4_writer(partial, settings.fps, name=out)
        try:
            obs = env.get_observations()
            bar = tqdm(range(num_frames), unit="frame", disable=not settings.progress, dynamic_ncols=True)
            for i in bar:
                for _ in range(k):
                    obs = env.step(policy(obs))[0]
                    if yaw_rate is not None:
                        obs = hold_yaw_rate(env, yaw_rate)
                    rec = env.state_record
                    history.append((rec["base_lin_vel"][0, 0], rec["base_lin_vel"][0, 1], rec["base_ang_vel"][0, 2]))
                commands[i] = env.state_record["commands"][0]
                measured[i] = np.mean(history, axis=0)
                t0 = time.perf_counter()
                data.qpos[:], data.qvel[:] = host(env.state[0, ST_QPOS]), host(env.state[0, ST_QVEL])
                if window is not None and window.follow(model, data, data.qpos[:2]):
                    renderer.upload_hfield(model.hfield("window").id)
                model.light_pos[:] = data.qpos[:3] + light_offset
                mujoco.mj_forward(model, data)
                cam = camera.follow(data.qpos[:3])
                frame = renderer.render(data, cam, decorate)
                place = "plane" if env.terrain is None else f"{env.cfg.terrain} level {int(env.terrain_levels[0])}"
                frame = draw_overlay(frame, overlay_lines(commands[i], measured[i], (i + 1) * k * env.dt, place))
                render_s += time.perf_counter() - t0
                writer.append_data(frame)
            bar.close()
        except BaseException:
            writer.close()
            partial.unlink(missing_ok=True)
            raise
        writer.close()
    os.replace(partial, out)
    wall = time.perf_counter() - start
    return RenderResult(out, num_frames, num_frames * k, wall, render_s, commands, measured)


def render_run(
    run_or_checkpoint: Path,
    out: Path | None,
    settings: VideoSettings,
    checkpoint: Path | None = None,
    command: tuple[float, float, float] | None = None,
    terrain_level: int | None = None,
    seed: int = 0,
) -> RenderResult:
    """Render a run folder's latest (or a given) checkpoint; ``out`` defaults to ``RUN_DIR/walk.mp4``."""
    from mapl.files import check_output_file
    from mapl.training import run_dir as rd
    from mapl.training.checkpoints import load_inference_policy, read_checkpoint, resolve_checkpoint

    settings.validate()
    gl_backend()  # refuse a windowing backend before any work
    ckpt, run = resolve_checkpoint(checkpoint or run_or_checkpoint)
    run = run or (run_or_checkpoint if Path(run_or_checkpoint).is_dir() else None)
    if run is None:
        raise ConfigError(f"cannot find the run folder (config.yaml) for {checkpoint or run_or_checkpoint}")
    out = Path(out) if out is not None else Path(run) / "walk.mp4"
    if out.suffix.lower() != ".mp4":
        raise ConfigError(f"--out must be an .mp4 file, got {out}")
    check_output_file(out, "--out")
    config = rd.load_config(run)
    read_checkpoint(ckpt)
    env = make_render_env(config, seed=seed, command=command, terrain_level=terrain_level)
    try:
        steps_per_frame(settings.fps, env.dt)  # before loading the networks
        torch.manual_seed(seed)
        policy = load_inference_policy(ckpt, env)
        return render_video(env, policy, out, settings, yaw_rate=None if command is None else command[2])
    finally:
        env.close()
