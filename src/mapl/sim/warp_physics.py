"""The physics step on MuJoCo Warp: every env is a world of one ``mujoco_warp`` batch (float32).

The same MjModel as the C backend; each world gets its env's ground friction through Warp's batched
``geom_friction`` field. Warp never resets a world itself (C MuJoCo does on a bad acceleration), so the env's
fault check sees the NaN or huge state and a faulted world's warm start is cleared here. On CUDA the
``decimation`` sub-steps are captured once in a CUDA graph. States and sensors cross to numpy each policy step
(on CUDA a device-host copy): everything above the physics is shared with the C backend.
"""

from __future__ import annotations

import numpy as np

from mapl.errors import ConfigError
from mapl.sim.physics import ST_QPOS, ST_QVEL, ST_TIME

#: Contacts and constraint rows allocated per world: the Go2's 19 collision geoms against a heightfield, with
#: 4 pyramid rows per condim-3 contact, plus the joint limits.
NCONMAX = 64
NJMAX = 4 * NCONMAX + 32
INSTALL = "pip install 'mapl[warp]' (mujoco-warp and warp-lang)"


def import_warp():
    """``(warp, mujoco_warp)``, or a one-line error naming the extra."""
    try:
        import mujoco_warp
        import warp
    except ImportError as exc:
        raise ConfigError(f"the warp backend needs MuJoCo Warp ({exc.name} is missing): {INSTALL}") from None
    return warp, mujoco_warp


class WarpPhysics:
    """All envs as the worlds of one MuJoCo Warp model and data, on ``device`` ('cpu' or 'cuda[:N]')."""

    def __init__(self, model, env_friction: np.ndarray, decimation: int, device: str = "cpu"):
        wp, mjw = import_warp()
        self.wp, self.mjw = wp, mjw
        wp.config.quiet = True
        wp.init()
        self.device = wp.get_device("cuda" if device.startswith("cuda") and ":" not in device else device)
        self.decimation = decimation
        self.dt = float(model.opt.timestep)
        n = len(env_friction)
        ground = model.geom("ground").id
        friction = np.repeat(model.geom_friction[None].astype(np.float32), n, axis=0)
        friction[:, ground, 0] = env_friction
        with wp.ScopedDevice(self.device):
            self.m = mjw.put_model(model, batch_sizes={"geom_friction": n})
            self.m.geom_friction = wp.array(friction, dtype=wp.vec3)
            # the solver's iteration cap is reached by design (4 iterations): do not warn about that every step
            quiet = mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS
            self.m.opt.warn_overflow = int(sum(mjw.OverflowType)) & ~int(quiet)
            self.d = mjw.make_data(model, nworld=n, nconmax=NCONMAX, njmax=NJMAX)
        self._graph = None

    def _substeps(self) -> None:
        for _ in range(self.decimation):
            self.mjw.step(self.m, self.d)

    def step(self, state: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wp, d = self.wp, self.d
        d.qpos.assign(state[:, ST_QPOS].astype(np.float32))
        d.qvel.assign(state[:, ST_QVEL].astype(np.float32))
        d.time.assign(state[:, ST_TIME].astype(np.float32))
        if not (ctrl == ctrl[:, :1]).all():
            raise ConfigError("the warp backend holds one control over the decimation sub-steps")
        d.ctrl.assign(ctrl[:, 0].astype(np.float32))
        with wp.ScopedDevice(self.device):
            if self.device.is_cuda:
                if self._graph is None:
                    self._substeps()  # compile and warm up before the capture
                    with wp.ScopedCapture() as capture:
                        self._substeps()
                    self._graph = capture.graph
                wp.capture_launch(self._graph)
            else:
                self._substeps()
        out = np.empty_like(state)
        out[:, ST_TIME] = state[:, ST_TIME] + self.decimation * self.dt  # float64: the env checks the clock
        out[:, ST_QPOS] = d.qpos.numpy()
        out[:, ST_QVEL] = d.qvel.numpy()
        sensor = d.sensordata.numpy().astype(np.float64)
        bad = ~(np.isfinite(out).all(axis=1) & np.isfinite(sensor).all(axis=1))
        if bad.any():  # the env resets these envs; clear what Warp would carry into their next step
            warm = d.qacc_warmstart.numpy()
            warm[bad] = 0.0
            d.qacc_warmstart.assign(warm)
        return out, sensor

    def close(self) -> None:
        self._graph = None
