"""Cutting the env's per-step state records into fixed-length trajectories, vectorised across envs.

Default horizon: H = 60 control steps = 1.2 s at 50 Hz, downsampled to M = 6 states 0.2 s apart. The paper does
not give H; 1.2 s spans two to three trot cycles of a Go2 (0.4-0.5 s each), so a mean tracking error over the
window is not dominated by the velocity swing within one stride, yet it is short against the 10 s between
command changes and the 20 s episode, so an episode yields many windows and one window rarely mixes commands.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from mapl.continuation import ContinuationMismatch, carried, check_range, restore
from mapl.sim.arrays import Array, ArraySpace, host
from mapl.sim.device_record import DeviceRecord, host_flag
from mapl.sim.features import SOURCE_FIELDS, downsample
from mapl.sim.state_record import FIELDS, REPLAY_FIELDS

DEFAULT_HORIZON = 60
DEFAULT_STATES = 6
#: Joint states are kept every REPLAY_STRIDE control steps (25 Hz): enough for a clip, half the bytes.
REPLAY_STRIDE = 2

#: Per-trajectory metadata columns: name -> dtype.
META_FIELDS: dict[str, type] = {
    "env": np.int32,  # env index it came from
    "start_step": np.int32,  # episode_step of its first step
    "terminal": np.uint8,  # 1 when its last state is an episode's terminal state
    "time_out": np.uint8,  # 1 when that episode end was a time-out
    "terrain_type": np.int16,  # at its last step
    "terrain_level": np.int16,
    "tag": np.int64,  # free label set by the caller (e.g. the PPO iteration)
}


@dataclass
class TrajectoryBatch:
    """n trajectories: ids, downsampled features (n, M, width), metadata (n,) and optionally raw windows and
    joint states ``qpos`` (n, horizon // REPLAY_STRIDE, 19), every REPLAY_STRIDE-th step ending on the last."""

    ids: np.ndarray
    features: dict[str, np.ndarray]
    meta: dict[str, np.ndarray]
    horizon: int
    steps: dict[str, np.ndarray] | None = None
    qpos: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def states(self) -> int:
        return next(iter(self.features.values())).shape[1]

    def take(self, index: np.ndarray) -> TrajectoryBatch:
        """The trajectories at positions ``index`` (not ids)."""
        steps = None if self.steps is None else {k: v[index] for k, v in self.steps.items()}
        return TrajectoryBatch(
            ids=self.ids[index],
            features={k: v[index] for k, v in self.features.items()},
            meta={k: v[index] for k, v in self.meta.items()},
            horizon=self.horizon,
            steps=steps,
            qpos=None if self.qpos is None else self.qpos[index],
        )


class TrajectorySink(Protocol):
    def extend(
        self, features: dict[str, np.ndarray], meta: dict[str, np.ndarray], horizon: int, steps=None, qpos=None
    ) -> np.ndarray: ...


@dataclass
class TrajectoryRecorder:
    """Feed it ``env.state_record`` after every step; finished trajectories go to ``sink`` (e.g. a buffer).

    Per env, a trajectory is emitted every ``horizon`` steps of an episode. A trajectory never spans a reset:
    steps recorded before a ``done`` row that do not fill a window are dropped. With ``terminal_windows`` an
    episode that ends with at least ``horizon`` steps behind it also emits its last ``horizon`` steps (which
    overlap the previous window), so falls and time-outs appear in the buffer with their terminal state. With
    ``short_falls`` an episode that ends sooner (a fall in its first ``horizon`` steps, at least ``states``
    steps long) emits its steps followed by copies of its terminal state up to ``horizon`` (the fall as an
    absorbing state), so the teacher also sees falls that happen right after a reset.
    When the record carries ``qpos`` (``REPLAY_FIELDS``), each trajectory keeps its joint states for replay.

    The record may be numpy arrays or torch tensors on a device (the Warp backend's ``env.record``): the ring
    of the last ``horizon`` steps then lives on that device, and only the windows that finish, and the done
    flags, are copied to the host.
    """

    num_envs: int
    sink: TrajectorySink
    horizon: int = DEFAULT_HORIZON
    states: int = DEFAULT_STATES
    terminal_windows: bool = True
    short_falls: bool = False
    keep_steps: bool = True
    tag: int = 0
    _ring: dict[str, Array] = field(default_factory=dict, init=False, repr=False)
    _packed: torch.Tensor | None = field(default=None, init=False, repr=False)  # (N, H, K) beside a DeviceRecord
    _fields: dict[str, tuple] = field(default_factory=dict, init=False, repr=False)  # recorded: name -> FIELDS spec
    _t: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if self.horizon < self.states:
            raise ValueError(f"horizon {self.horizon} is shorter than the {self.states} downsampled states")
        self._count = np.zeros(self.num_envs, np.int64)  # steps since the last window or episode start
        self._episode = np.zeros(self.num_envs, np.int64)  # steps recorded in the current episode
        self.emitted = 0

    def _allocate(self, record: Mapping[str, Array]) -> None:
        first = record.get("done") if isinstance(record, dict) else record["done"]
        device = first.device if isinstance(first, torch.Tensor) else None
        self._space = ArraySpace("torch", device) if device is not None else ArraySpace("numpy")
        fields = {}
        for name in (*SOURCE_FIELDS, "episode_step"):
            if name not in record:
                raise ValueError(f"state record lacks field {name!r}")
            if np.shape(record[name]) != (self.num_envs, *FIELDS[name][0]):
                raise ValueError(
                    f"state record field {name!r} has shape {np.shape(record[name])}, "
                    f"expected {(self.num_envs, *FIELDS[name][0])}"
                )
            fields[name] = FIELDS[name]
        for name, spec in REPLAY_FIELDS.items():
            if name in record and np.shape(record[name]) == (self.num_envs, *spec[0]):
                fields[name] = spec
        self._fields = fields
        if isinstance(record, DeviceRecord):  # one packed ring: a step is one copy, a finished window one gather
            self._packed = record.packed.new_zeros((self.num_envs, self.horizon, record.packed.shape[1]))
        else:
            for name, (shape, dtype, _) in fields.items():
                self._ring[name] = self._space.zeros((self.num_envs, self.horizon, *shape), dtype)

    def add(self, record: Mapping[str, Array]) -> int:
        """Record one env step for all envs; returns how many trajectories finished on it."""
        if not self._fields:
            self._allocate(record)
        slot = self._t % self.horizon
        if self._packed is not None:
            self._packed[:, slot] = record.packed
        else:
            for name, ring in self._ring.items():
                ring[:, slot] = record[name]
        self._t += 1
        self._count += 1
        self._episode += 1
        done = host_flag(record, "done")
        full = self._count >= self.horizon
        emit = full
        if self.terminal_windows:
            emit = full | (done & (self._episode >= self.horizon))
        n = int(emit.sum())
        if n:
            self._emit(np.flatnonzero(emit), slot, record, self._window(np.flatnonzero(emit), slot))
        if self.short_falls:
            short = done & (self._episode < self.horizon) & (self._episode >= self.states) & ~emit
            short &= ~host_flag(record, "time_out")
            if short.any():
                envs = np.flatnonzero(short)
                self._emit(envs, slot, record, self._padded_window(envs, slot))
                n += len(envs)
        self._count[full | done] = 0
        self._episode[done] = 0
        return n

    _CARRIED = ("_ring", "_packed", "_count", "_episode", "_t", "emitted")

    def continuation(self) -> dict:
        """The envs' partly recorded windows and counters (``mapl.continuation``)."""
        return {"fields": sorted(self._fields), **carried(self, self._CARRIED)}

    def continue_from(self, part: dict, record: Mapping[str, Array]) -> None:
        """Put back what ``continuation`` returned; ``record``: the env's record, which fixes the ring's layout."""
        if part["fields"]:
            if not self._fields:
                self._allocate(record)
            if sorted(self._fields) != part["fields"]:
                raise ContinuationMismatch("the recorder's continuation records other fields than this env")
        restore(self, part, self._CARRIED)
        for name in ("_count", "_episode", "_t", "emitted"):
            check_range(f"the recorder's {name.strip('_')}", getattr(self, name), 0)

    def _window(self, envs: np.ndarray, slot: int) -> np.ndarray:
        """Ring slots (len(envs), horizon) of the last ``horizon`` steps, oldest first."""
        order = (slot + 1 + np.arange(self.horizon)) % self.horizon
        return np.broadcast_to(order, (len(envs), self.horizon))

    def _padded_window(self, envs: np.ndarray, slot: int) -> np.ndarray:
        """Ring slots of each env's short episode, oldest first, then its last (terminal) slot repeated."""
        length = self._episode[envs][:, None]
        k = np.minimum(np.arange(self.horizon)[None, :], length - 1)
        return (slot - length + 1 + k) % self.horizon

    def _emit(self, envs: np.ndarray, slot: int, record: Mapping[str, Array], cols: np.ndarray) -> None:
        steps, now = self._gather(envs, cols, record)
        meta = {
            "env": envs.astype(np.int32),
            "start_step": steps.pop("episode_step")[:, 0].astype(np.int32),
            "terminal": now["done"].astype(np.uint8),
            "time_out": now["time_out"].astype(np.uint8),
            "terrain_type": now["terrain_type"].astype(np.int16),
            "terrain_level": now["terrain_level"].astype(np.int16),
            "tag": np.full(len(envs), self.tag, np.int64),
        }
        qpos = steps.pop("qpos")[:, REPLAY_STRIDE - 1 :: REPLAY_STRIDE] if "qpos" in steps else None
        features = downsample(steps, self.states)
        self.sink.extend(features, meta, self.horizon, steps if self.keep_steps else None, qpos)
        self.emitted += len(envs)

    def _gather(
        self, envs: np.ndarray, cols: np.ndarray, record: Mapping[str, Array]
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """On the host: the ring's windows of ``envs`` (ring slots ``cols``) per recorded field, in its dtype, and
        the fields of this step the metadata reads."""
        index, at = self._space.index(envs), self._space.index(np.ascontiguousarray(cols))
        rows, names = index[:, None], ("done", "time_out", "terrain_type", "terrain_level")
        if self._packed is None:
            return {name: host(ring[rows, at]) for name, ring in self._ring.items()}, {
                name: _rows(record[name], index) for name in names
            }
        windows, now = host(self._packed[rows, at]), host(record.packed[index])  # two copies for all fields
        steps = {}
        for name, (shape, dtype, _) in self._fields.items():
            steps[name] = windows[:, :, record.columns[name]].reshape(len(envs), self.horizon, *shape).astype(dtype)
        return steps, {name: now[:, record.columns[name].start] for name in names}


def _rows(x: Array, index: Array) -> np.ndarray:
    """Rows ``index`` of a record field, on the host."""
    return host(x[index]) if isinstance(x, torch.Tensor) else np.asarray(x)[index]
