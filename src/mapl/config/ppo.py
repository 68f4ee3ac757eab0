"""RSL-RL's runner config: the paper's (Legged Gym's) PPO settings, a preset's sizes over them, and the checks a
config from elsewhere passes before RSL-RL reads it."""

from __future__ import annotations

import copy
from typing import Any

from mapl.config.presets import get_preset
from mapl.errors import ConfigError, typed_value

_BASE: dict[str, Any] = {
    "num_steps_per_env": 24,
    "save_interval": 50,
    "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
    "logger": "tensorboard",
    "check_for_nan": True,
    "algorithm": {
        "class_name": "PPO",
        "clip_param": 0.2,
        "entropy_coef": 0.01,
        "desired_kl": 0.01,
        "schedule": "adaptive",
        "num_learning_epochs": 5,
        "num_mini_batches": 4,
        "gamma": 0.99,
        "lam": 0.95,
        "learning_rate": 1e-3,
        "max_grad_norm": 1.0,
        "value_loss_coef": 1.0,
        "use_clipped_value_loss": True,
        # bfloat16 autocast over the update's forward pass and losses (RSL-RL's): 1.3x faster updates on CPUs with
        # native bf16, the same learning on the plane (docs/benchmarks.md, target 4); every default result is fp32
        "use_mixed_precision": False,
    },
    "actor": {
        "class_name": "MLPModel",
        "hidden_dims": [512, 256, 128],
        "activation": "elu",
        "obs_normalization": False,
        "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0},
    },
    "critic": {
        "class_name": "MLPModel",
        "hidden_dims": [512, 256, 128],
        "activation": "elu",
        "obs_normalization": False,
    },
}


def deep_merge(base: dict, extra: dict) -> dict:
    """Merge ``extra`` into ``base`` recursively (dicts merge, anything else replaces); returns ``base``."""
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            deep_merge(base[key], value)
        else:
            base[key] = value
    return base


#: Classes a run config may name beyond RSL-RL's own (which it names without a module path).
MAPL_CLASSES = frozenset({"mapl.rewards.value_baseline:PotentialBaselineCritic"})


def make_train_config(preset: str = "cpu", **overrides: Any) -> dict[str, Any]:
    """A fresh RSL-RL runner config (RSL-RL writes into it, so never share one between runners)."""
    cfg = copy.deepcopy(_BASE)
    deep_merge(cfg, copy.deepcopy(get_preset(preset).train))
    return check_class_names(deep_merge(cfg, _typed(cfg, copy.deepcopy(overrides), "train.")))


def check_class_names(cfg: Any, where: str = "train") -> Any:
    """Refuse a ``class_name`` with a module path that is not mapl's: RSL-RL imports whatever module it names,
    so a config file from elsewhere could otherwise run code on load."""
    if isinstance(cfg, dict):
        for key, value in cfg.items():
            if key == "class_name" and isinstance(value, str):
                if any(c in value for c in ".:") and value not in MAPL_CLASSES:
                    raise ConfigError(f"{where}.class_name {value!r}: only RSL-RL's classes (a plain name such as "
                                      f"MLPModel) or {', '.join(sorted(MAPL_CLASSES))}")  # fmt: skip
            else:
                check_class_names(value, f"{where}.{key}")
    return cfg


def _typed(base: dict, overrides: dict, prefix: str) -> dict:
    """``overrides`` with each value in the type of the setting it replaces (new keys and nulls pass: RSL-RL's)."""
    for key, value in overrides.items():
        current = base.get(key)
        if isinstance(current, dict) and isinstance(value, dict):
            _typed(current, value, f"{prefix}{key}.")
        elif value is not None:
            overrides[key] = typed_value(prefix + key, current, value)
    return overrides
