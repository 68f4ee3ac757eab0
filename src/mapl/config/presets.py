"""Named presets: what ``--preset`` sets before any file, ``--set`` or flag (docs/training.md)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

from mapl.errors import ConfigError


@dataclass(frozen=True)
class Preset:
    """Compute-sized defaults of a run: robots, network widths, the scorer's width, the env off the plane."""

    name: str
    num_envs: int
    train: dict[str, Any] = field(default_factory=dict)  # overrides of RSL-RL's base config (config/ppo.py)
    scorer: dict[str, Any] = field(default_factory=dict)  # ScorerConfig overrides for mapl and lapp
    rough_env: dict[str, Any] = field(default_factory=dict)  # env settings off the plane

    def env_overrides(self, terrain: str) -> dict[str, Any]:
        """The env settings this preset changes on ``terrain`` (a user's --set or --config wins over them)."""
        return {} if terrain == "plane" else copy.deepcopy(self.rough_env)


#: "paper": 4096 envs x 24 steps, minibatch 4096 x 6, 512-256-128 nets (the MAPL appendix / Legged Gym), the
#: paper's scorer, Legged Gym's height scan. "cpu": 1024 envs and 128x3 nets, about 1.6 s per iteration on 2 cores
#: (docs/benchmarks.md); the scorer at the paper's depth and heads, half its width; blind (proprioception only) on
#: uneven terrain: with the 187-point height scan MAPL did not learn on waves within 300 iterations at 1024 envs
#: and learned at once without it; and every robot starts on the curriculum's row 0, not rows 0-5: an untrained
#: policy otherwise spends a third of a CPU-sized run being sent down (docs/training.md, "Uneven terrain on two
#: cores").
PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", 4096),
    "cpu": Preset(
        "cpu",
        1024,
        train={"actor": {"hidden_dims": [128, 128, 128]}, "critic": {"hidden_dims": [128, 128, 128]}},
        scorer={"embed_dim": 128, "ff_dim": 256},
        rough_env={"height_scan": False, "max_init_level": 0},
    ),
}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
