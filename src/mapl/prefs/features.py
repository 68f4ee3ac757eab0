"""Trajectory features: what a prompt shows about a trajectory, derived from the per-step state record.

A trajectory of H control steps is cut into M equal intervals (M = 6 in the paper). Each interval gives one
row of every feature: instantaneous quantities are sampled at the interval's last step (so the last row is
the trajectory's final state, the terminal state when the episode ended there), and per-step event
quantities (action change, stumbles, collisions) are summed over the interval's steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def interval_edges(steps: int, states: int) -> np.ndarray:
    """Boundaries of the ``states`` intervals of a ``steps``-long trajectory: ``states + 1`` increasing ints."""
    if states < 1 or steps < states:
        raise ValueError(f"cannot cut {steps} steps into {states} intervals")
    return np.round(np.linspace(0, steps, states + 1)).astype(np.int64)


def downsample(steps: dict[str, np.ndarray], states: int) -> dict[str, np.ndarray]:
    """Features (n, M, width) float32 from raw windows ``steps[field]`` of shape (n, H, *field shape)."""
    horizon = next(iter(steps.values())).shape[1]
    edges = interval_edges(horizon, states)
    last = edges[1:] - 1
    out: dict[str, np.ndarray] = {}
    for feat in FEATURES.values():
        cols = []
        for field, comp in feat.sources:
            x = steps[field] if comp is None else steps[field][..., comp]
            if feat.reduce == "sample":
                cols.append(x[:, last].astype(np.float32))
            else:
                cols.append(np.add.reduceat(x.astype(np.float32), edges[:-1], axis=1))
        out[feat.name] = np.stack(cols, axis=-1)
    return out


def feature_shape(name: str, states: int) -> tuple[int, int]:
    """The per-trajectory shape (M, width) of feature ``name``."""
    return (states, FEATURES[name].width)
