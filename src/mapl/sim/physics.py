"""The physics step of the batched env: N robots advanced ``decimation`` sim steps under a held PD target.

Two backends behind one interface (``Physics``), chosen by ``PhysicsConfig.backend``:

- ``RolloutPhysics`` ("mujoco", the default): C MuJoCo through ``mujoco.rollout`` on a thread pool, float64;
  friction randomisation by a pool of model copies;
- ``WarpPhysics`` ("warp"): MuJoCo Warp (``sim/warp_physics.py``, the ``warp`` extra) on all worlds at once,
  float32, on the CPU device (tests) or CUDA; per-world friction.

Both read and write the env's full physics state rows ``[time, qpos, qvel]`` and return the sensors after the
last sub-step, so everything above the physics is shared: numpy arrays for the C rollout (``TorchOnHost`` hands
it CPU tensors as their numpy views), torch tensors on Warp's device for Warp (``sim/arrays.py``).
"""

from __future__ import annotations

from typing import Protocol

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout

from mapl.errors import ConfigError
from mapl.sim.config import BACKENDS

ST_TIME, ST_QPOS, ST_QVEL = 0, slice(1, 20), slice(20, 38)


class Physics(Protocol):
    def step(self, state: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance ``state`` (n, nstate) under ``ctrl`` (n, decimation, nu); the state and sensors after it."""
        ...

    def continuation(self) -> dict:
        """What the backend carries from one step to the next beyond the env's state rows (``mapl.continuation``)."""
        ...

    def continue_from(self, part: dict) -> None: ...

    def close(self) -> None: ...


class RolloutPhysics:
    """C MuJoCo: ``mujoco.rollout`` over one model per env (copies differing in ground friction)."""

    def __init__(self, models: list[mujoco.MjModel], num_threads: int, decimation: int):
        base = models[0]
        nthread = max(1, num_threads)
        self.models = models
        self.datas = [mujoco.MjData(base) for _ in range(nthread)]
        self.rollout = mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0)
        nstate = mujoco.mj_stateSize(base, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.out_state = np.zeros((len(models), decimation, nstate))
        self.out_sensor = np.zeros((len(models), decimation, base.nsensordata))
        self.decimation = decimation

    def step(self, state: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.rollout.rollout(self.models, self.datas, state, ctrl, nstep=self.decimation, state=self.out_state,
                             sensordata=self.out_sensor, skip_checks=True)  # fmt: skip
        return self.out_state[:, -1], self.out_sensor[:, -1]

    def continuation(self) -> dict:
        return {}  # each rollout starts from the state rows alone

    def continue_from(self, part: dict) -> None:
        pass

    def close(self) -> None:
        self.rollout.close()


class TorchOnHost:
    """The C rollout for an env whose arrays are CPU torch tensors: numpy views in, tensor views out."""

    def __init__(self, physics: RolloutPhysics):
        self.physics = physics

    def step(self, state: torch.Tensor, ctrl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out_state, out_sensor = self.physics.step(state.numpy(), ctrl.numpy())
        return torch.from_numpy(out_state), torch.from_numpy(out_sensor)

    def continuation(self) -> dict:
        return self.physics.continuation()

    def continue_from(self, part: dict) -> None:
        self.physics.continue_from(part)

    def close(self) -> None:
        self.physics.close()


def require_backend(backend: str) -> None:
    """Fail early, in one line, when ``backend`` cannot run here (its extra is not installed)."""
    if backend == "warp":
        from mapl.sim.warp_physics import import_warp

        import_warp()


def make_physics(
    backend: str, model: mujoco.MjModel, models: list[mujoco.MjModel], env_friction: np.ndarray, num_threads: int,
    decimation: int, device: str, torch_arrays: bool = False,
) -> Physics:  # fmt: skip
    """The backend named by ``backend`` for these envs (``models``: one per env, for the C rollout;
    ``env_friction``: each env's ground friction, for Warp's per-world model field). The C rollout takes numpy
    arrays, or CPU torch tensors with ``torch_arrays``; Warp takes torch tensors on ``device``."""
    if backend == "mujoco":
        physics = RolloutPhysics(models, num_threads, decimation)
        return TorchOnHost(physics) if torch_arrays else physics
    if backend == "warp":
        from mapl.sim.warp_physics import WarpPhysics

        return WarpPhysics(model, env_friction, decimation, device)
    raise ConfigError(f"unknown physics backend {backend!r}: choose one of {', '.join(BACKENDS)}")
