"""The per-step state record: what the preference pipeline (and an LLM) reads about each env step.

After every ``env.step()`` the batched env exposes ``env.state_record``: a ``dict[str, np.ndarray]`` with
one row per env, describing the state reached by that step. For envs that finished on this step the row
describes the terminal state, captured *before* the auto-reset, and ``done`` is 1.

All quantities are SI units, expressed as documented below. ``FIELDS`` is the single source of truth
(name -> (per-env shape, dtype, description)); ``empty_record`` allocates a record for N envs.
"""

from __future__ import annotations

import numpy as np

FOOT_ORDER = ("FL", "FR", "RL", "RR")

#: name -> (per-env shape, numpy dtype, description)
FIELDS: dict[str, tuple[tuple[int, ...], type, str]] = {
    "base_lin_vel": (
        (3,),
        np.float32,
        "base linear velocity (x, y, z) in the base (yaw-pitch-roll) frame, m/s",
    ),
    "base_ang_vel": (
        (3,),
        np.float32,
        "base angular velocity (roll, pitch, yaw rates) in the base frame, rad/s",
    ),
    "commands": ((3,), np.float32, "commanded (vx m/s, vy m/s, yaw rate rad/s) active during this step"),
    "foot_contacts": (
        (4,),
        np.uint8,
        "foot contact flags FL, FR, RL, RR: 1 when the foot's normal force > 1 N",
    ),
    "base_height": ((), np.float32, "base z minus the terrain height under the base, m"),
    "roll": ((), np.float32, "base roll angle, rad"),
    "pitch": ((), np.float32, "base pitch angle, rad"),
    "action_change": (
        (),
        np.float32,
        "sum over the 12 joints of |a_t - a_{t-1}| (clipped actions), unitless",
    ),
    "stumble": (
        (),
        np.uint8,
        "feet stumbling this step: horizontal contact force > 5 x vertical (Legged Gym)",
    ),
    "collision": ((), np.uint8, "thigh and calf bodies in contact (force > 0.1 N) this step"),
    "terrain_type": (
        (),
        np.int16,
        "terrain column index (0 plane, 1 waves, 2 stairs up, 3 stairs down, 4 obstacles)",
    ),
    "terrain_level": ((), np.int16, "terrain difficulty row, 0..9"),
    "done": ((), np.uint8, "1 when the episode ended on this step (termination or timeout)"),
    "time_out": ((), np.uint8, "1 when the episode ended by reaching the time limit (truncation)"),
    "episode_step": (
        (),
        np.int32,
        "policy step index within the episode, 1 for the first step after a reset",
    ),
}


#: Kept beside the record to replay the motion (the clips of ``mapl ui``); not part of what a teacher, the scorer
#: or LLM-written reward code reads, so not in ``FIELDS``.
REPLAY_FIELDS: dict[str, tuple[tuple[int, ...], type, str]] = {
    "qpos": (
        (19,),
        np.float32,
        "MuJoCo generalized positions: base position (world frame, m), base quaternion (w, x, y, z), "
        "12 joint angles in the model's joint order (rad)",
    ),
}


def empty_record(num_envs: int) -> dict[str, np.ndarray]:
    """Allocate a zeroed state record (``FIELDS`` and ``REPLAY_FIELDS``) for ``num_envs`` envs."""
    fields = FIELDS | REPLAY_FIELDS
    return {name: np.zeros((num_envs, *shape), dtype=dtype) for name, (shape, dtype, _) in fields.items()}


def describe() -> str:
    """Markdown table of the fields, for docs and ``--help``."""
    rows = ["| field | shape per env | dtype | meaning |", "|---|---|---|---|"]
    for name, (shape, dtype, text) in FIELDS.items():
        rows.append(f"| `{name}` | {shape or '()'} | {np.dtype(dtype).name} | {text} |")
    return "\n".join(rows)
