"""The physics step on MuJoCo Warp: every env is a world of one ``mujoco_warp`` batch (float32).

The same MjModel as the C backend; each world gets its env's ground friction through Warp's batched
``geom_friction`` field. Warp never resets a world itself (C MuJoCo does on a bad acceleration), so the env's
fault check sees the NaN or huge state and a faulted world's warm start is cleared here. On CUDA the
``decimation`` sub-steps are captured once in a CUDA graph. The env's state and sensors are float64 torch tensors
on the same device (``sim/arrays.py``), copied into and out of Warp's float32 arrays through zero-copy torch
views (``wp.to_torch``): nothing crosses to the host.
"""

from __future__ import annotations

import numpy as np
import torch

from mapl.continuation import restored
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
        self.device = wp.get_device(device)  # "cpu" or "cuda:N" (the env resolves a bare "cuda" to torch's index)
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
            if self.device.is_cuda:  # the solver's loops as conditional graph nodes need CUDA 12.4+ (driver, toolkit)
                self.m.opt.graph_conditional = bool(wp.is_conditional_graph_supported())
            self.d = mjw.make_data(model, nworld=n, nconmax=NCONMAX, njmax=NJMAX)
        names = ("qpos", "qvel", "time", "ctrl", "sensordata", "qacc_warmstart")
        self.view = {name: wp.to_torch(getattr(self.d, name)) for name in names}
        self.torch_device = self.view["qpos"].device
        self._graph = self._capture() if self.device.is_cuda else None
        self._stream_pair: tuple[int, object] | None = None  # (torch stream handle, its Warp wrapper)

    def _substeps(self) -> None:
        for _ in range(self.decimation):
            self.mjw.step(self.m, self.d)

    def step(self, state: torch.Tensor, ctrl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Advance the (n, nstate) float64 ``state`` tensor on Warp's device; device-to-device copies only."""
        wp, view = self.wp, self.view
        view["qpos"].copy_(state[:, ST_QPOS])
        view["qvel"].copy_(state[:, ST_QVEL])
        view["time"].copy_(state[:, ST_TIME])
        view["ctrl"].copy_(ctrl[:, 0])  # the env holds one target over the sub-steps
        with wp.ScopedDevice(self.device):
            if self._graph is not None:
                self._launch_graph()
            else:
                self._substeps()
        out = torch.empty_like(state)
        out[:, ST_TIME] = state[:, ST_TIME] + self.decimation * self.dt  # float64: the env checks the clock
        out[:, ST_QPOS] = view["qpos"]
        out[:, ST_QVEL] = view["qvel"]
        sensor = view["sensordata"].to(torch.float64)
        bad = ~(torch.isfinite(out).all(dim=1) & torch.isfinite(sensor).all(dim=1))
        view["qacc_warmstart"].masked_fill_(bad[:, None], 0.0)  # the env resets these; clear what Warp carries on
        return out, sensor

    def _capture(self):
        """The sub-steps as one CUDA graph. A capture records kernels without running them, so they are compiled
        and run once first; that warm-up moves the initial worlds, which no step sees (each step copies the env's
        state in first), and the warm start it leaves behind is cleared."""
        wp = self.wp
        if not wp.is_mempool_enabled(self.device):  # MuJoCo Warp allocates scratch arrays inside the captured step
            raise ConfigError(f"the warp backend captures a CUDA graph, which needs Warp's memory pool on "
                              f"{self.device}: leave WARP_ENABLE_MEMPOOLS_AT_INIT unset")  # fmt: skip
        with wp.ScopedDevice(self.device):
            self._substeps()
            with wp.ScopedCapture() as capture:
                self._substeps()
            self.d.qacc_warmstart.zero_()
            wp.synchronize_device(self.device)
        return capture.graph

    def _launch_graph(self) -> None:
        """The captured sub-steps, ordered after torch's work and before torch's next (Warp and torch each keep
        their own stream)."""
        wp, torch_stream = self.wp, self._current_torch_stream()
        warp_stream = wp.get_stream(self.device)
        warp_stream.wait_stream(torch_stream)
        wp.capture_launch(self._graph)
        torch_stream.wait_stream(warp_stream)

    def _current_torch_stream(self):
        """Torch's current stream on this device as a Warp stream, wrapped again only when the caller switched
        streams (a Warp wrapper per step would register a new event each time)."""
        stream = torch.cuda.current_stream(self.torch_device)
        if self._stream_pair is None or self._stream_pair[0] != stream.cuda_stream:
            self._stream_pair = (stream.cuda_stream, self.wp.stream_from_torch(stream))
        return self._stream_pair[1]

    def continuation(self) -> dict:
        """The solver's warm start, which Warp carries from one step to the next (``mapl.continuation``)."""
        return {"qacc_warmstart": self.view["qacc_warmstart"].to("cpu", copy=True)}

    def continue_from(self, part: dict) -> None:
        restored(self.view["qacc_warmstart"], part["qacc_warmstart"], "qacc_warmstart")

    def close(self) -> None:
        self._graph = None
