"""Per-state features of the state record: what a prompt shows about a trajectory and what the scorer reads.

One definition for both uses, offline and online. A trajectory of H control steps is cut into M equal
intervals (M = 6 in the paper). Each interval gives one row of every feature: instantaneous quantities are
sampled at the interval's last step (so the last row is the trajectory's final state, the terminal state when
the episode ended there), and per-step event quantities (action change, stumbles, collisions) are summed over
the interval's steps. At policy time (``LiveStateFeatures``) the same rule runs on the live record: sampled
features are the step's own values, summed ones a trailing window of H / M steps inside the current episode.

The scorer's state vector is every feature in ``FEATURES`` order followed by three derived numbers, the
tracking errors (commanded minus actual vx, vy and yaw rate). The teacher sees commands and velocities
separately; giving the scorer their difference as well lets a small network express "close to the command"
without first learning a subtraction from a few hundred noisy pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mapl.continuation import carried, check_range, restore
from mapl.sim.arrays import Array, ArraySpace, cast, namespace
from mapl.sim.state_record import FIELDS


@dataclass(frozen=True)
class Feature:
    """One feature: ``width`` columns taken from state-record ``sources``, sampled or summed per interval."""

    name: str
    sources: tuple[tuple[str, int | None], ...]  # (state-record field, component index or None for scalars)
    reduce: str  # "sample" (value at the interval's last step) or "sum" (over the interval's steps)
    unit: str
    meaning: str

    @property
    def width(self) -> int:
        return len(self.sources)

    @property
    def integral(self) -> bool:
        """True for counts and flags (shown to the teacher as integers)."""
        return all(np.issubdtype(FIELDS[src][1], np.integer) for src, _ in self.sources)

    def columns(self, arrays: Mapping[str, Array]) -> Array:
        """This feature's columns (..., width) float32 from state-record fields shaped (..., *field shape),
        numpy arrays or torch tensors."""
        cols = [arrays[field] if comp is None else arrays[field][..., comp] for field, comp in self.sources]
        return cast(namespace(cols[0]).stack(cols, axis=-1), np.float32)


def _vec(field: str, *components: int) -> tuple[tuple[str, int | None], ...]:
    return tuple((field, c) for c in components)


FEATURES: dict[str, Feature] = {
    f.name: f
    for f in (
        Feature("lin_vel_xy", _vec("base_lin_vel", 0, 1), "sample", "m/s", "base linear velocity x, y"),
        Feature("lin_vel_z", _vec("base_lin_vel", 2), "sample", "m/s", "base vertical velocity"),
        Feature("roll_pitch_rate", _vec("base_ang_vel", 0, 1), "sample", "rad/s", "base roll and pitch rates"),
        Feature("yaw_rate", _vec("base_ang_vel", 2), "sample", "rad/s", "base yaw rate"),
        Feature("commands", _vec("commands", 0, 1, 2), "sample", "m/s, m/s, rad/s", "commanded vx, vy, yaw rate"),
        Feature("foot_contacts", _vec("foot_contacts", 0, 1, 2, 3), "sample", "0/1", "contacts FL, FR, RL, RR"),
        Feature("base_height", (("base_height", None),), "sample", "m", "base height above the terrain"),
        Feature("roll_pitch", (("roll", None), ("pitch", None)), "sample", "rad", "base roll and pitch angles"),
        Feature("action_change", (("action_change", None),), "sum", "unitless", "summed |a_t - a_{t-1}|"),
        Feature("stumble", (("stumble", None),), "sum", "count", "stumbling steps"),
        Feature("collision", (("collision", None),), "sum", "count", "steps with thigh/calf contact"),
    )
}

#: State-record fields kept per step while a trajectory is being recorded (everything a feature reads).
SOURCE_FIELDS: tuple[str, ...] = tuple(dict.fromkeys(src for f in FEATURES.values() for src, _ in f.sources))
assert all(name in FIELDS for name in SOURCE_FIELDS)

DERIVED = ("err_vx", "err_vy", "err_yaw")  # commands - (lin_vel_xy, yaw_rate)
BASE_DIM = sum(f.width for f in FEATURES.values())
STATE_DIM = BASE_DIM + len(DERIVED)
SUMMED = tuple(name for name, f in FEATURES.items() if f.reduce == "sum")


def feature_columns(names: Sequence[str]) -> list[int]:
    """The state-vector columns of features ``names``, with each DERIVED error whose two sides are among them
    (err_vx and err_vy: commands and lin_vel_xy; err_yaw: commands and yaw_rate). Unknown names are refused."""
    unknown = sorted(set(names) - set(FEATURES))
    if unknown:
        raise ValueError(f"unknown features {unknown}; known: {sorted(FEATURES)}")
    columns, start = [], 0
    for name, feat in FEATURES.items():
        if name in names:
            columns += range(start, start + feat.width)
        start += feat.width
    if "commands" in names:
        columns += [BASE_DIM, BASE_DIM + 1] if "lin_vel_xy" in names else []
        columns += [BASE_DIM + 2] if "yaw_rate" in names else []
    return columns


assert all(FEATURES[name].width == 1 for name in SUMMED), "summed features are scalars"


# ---------------------------------------------------------------------------------------------- offline
def interval_edges(steps: int, states: int) -> np.ndarray:
    """Boundaries of the ``states`` intervals of a ``steps``-long trajectory: ``states + 1`` increasing ints."""
    if states < 1 or steps < states:
        raise ValueError(f"cannot cut {steps} steps into {states} intervals")
    return np.round(np.linspace(0, steps, states + 1)).astype(np.int64)


def downsample(steps: Mapping[str, np.ndarray], states: int) -> dict[str, np.ndarray]:
    """Features (n, M, width) float32 from raw windows ``steps[field]`` of shape (n, H, *field shape)."""
    horizon = next(iter(steps.values())).shape[1]
    edges = interval_edges(horizon, states)
    out: dict[str, np.ndarray] = {}
    for feat in FEATURES.values():
        x = feat.columns(steps)  # (n, H, width)
        if feat.reduce == "sample":
            out[feat.name] = x[:, edges[1:] - 1]
        else:
            out[feat.name] = np.add.reduceat(x, edges[:-1], axis=1)
    return out


def feature_shape(name: str, states: int) -> tuple[int, int]:
    """The per-trajectory shape (M, width) of feature ``name``."""
    return (states, FEATURES[name].width)


def stack_features(features: Mapping[str, Array], out: Array | None = None) -> Array:
    """Per-feature arrays (..., width), numpy or torch, -> state vectors (..., STATE_DIM) float32: features,
    then DERIVED (written into ``out`` when given)."""
    parts = {name: cast(features[name], np.float32) for name in FEATURES}
    xp = namespace(parts["commands"])
    vel = xp.concatenate([parts["lin_vel_xy"], parts["yaw_rate"]], axis=-1)
    return xp.concatenate([*parts.values(), parts["commands"] - vel], axis=-1, out=out)


# ---------------------------------------------------------------------------------------------- online
class LiveStateFeatures:
    """State vectors (N, STATE_DIM) from the env's per-step state record, with trailing interval sums, in the
    record's array space (numpy, or torch on the physics device)."""

    def __init__(self, num_envs: int, interval: int, space: ArraySpace | None = None):
        if interval < 1:
            raise ValueError("interval must be >= 1")
        space = space or ArraySpace("numpy")
        self.interval = interval
        self.ring = {name: space.zeros((num_envs, interval), np.float32) for name in SUMMED}
        self.ptr = 0
        self.out = space.zeros((num_envs, STATE_DIM), np.float32)  # reused: this runs at every env step

    def continuation(self) -> dict:
        return carried(self, ("ring", "ptr"))

    def continue_from(self, part: dict) -> None:
        restore(self, part, ("ring", "ptr"))
        check_range("the interval sums' position", self.ptr, 0, self.interval - 1)

    def __call__(self, record: Mapping[str, Array]) -> Array:
        fresh = record["episode_step"] == 1  # first step of an episode: forget the previous episode's steps
        row = {}
        for name, feat in FEATURES.items():
            value = feat.columns(record)  # (N, width)
            if feat.reduce == "sum":
                ring = self.ring[name]
                ring[fresh] = 0.0
                ring[:, self.ptr] = value[:, 0]
                value = ring.sum(axis=1, keepdims=True)  # (N, 1)
            row[name] = value
        self.ptr = (self.ptr + 1) % self.interval
        return stack_features(row, out=self.out)
