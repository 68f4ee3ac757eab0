"""The typed run config: what one run trains with, and its ``config.yaml`` form (what ``--resume`` reads back)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from mapl.config.methods import (
    METHOD_DEFAULTS,
    LLMRewardConfig,
    MaplConfig,
    llm_reward_config_from_dict,
    stored_mapl_config,
)
from mapl.config.ppo import check_class_names
from mapl.errors import ConfigError
from mapl.sim.config import EnvConfig, make_env_config


@dataclass
class RunConfig:
    """One run's settings: the method, the env, RSL-RL's runner config and the method's own section."""

    method: str
    seed: int
    preset: str
    device: str
    env: EnvConfig
    train: dict[str, Any]  # RSL-RL's runner config, in RSL-RL's own schema (it writes into it: copy before use)
    mapl: MaplConfig | None = None  # mapl and lapp
    llm_reward: LLMRewardConfig | None = None

    def env_config(self, **changes: Any) -> EnvConfig:
        """A fresh env config of this run, e.g. ``env_config(num_envs=1, curriculum=False)`` for a render."""
        return env_config_from_dict({**env_config_to_dict(self.env), **changes})

    def to_dict(self) -> dict[str, Any]:
        """The ``config.yaml`` layout: plain YAML types only."""
        out: dict[str, Any] = {"method": self.method, "seed": self.seed, "preset": self.preset, "device": self.device}
        out.update(env=env_config_to_dict(self.env), train=self.train)
        for name in ("mapl", "llm_reward"):
            section = getattr(self, name)
            if section is not None:
                out[name] = _plain(dataclasses.asdict(section))
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "run config") -> RunConfig:
        """A config read back from ``config.yaml`` (validated; a key an older run lacks gets what it ran with)."""
        if not isinstance(data, dict) or "env" not in data or "train" not in data:
            raise ConfigError(f"{where} lacks the 'env' and 'train' sections of a mapl run config")
        method = data.get("method", "expert")
        if method not in METHOD_DEFAULTS:
            raise ConfigError(f"{where}: unknown method {method!r}; known: {', '.join(METHOD_DEFAULTS)}")
        if not isinstance(data["train"], dict):
            raise ConfigError(f"{where}: 'train' must be a mapping")
        check_class_names(data["train"], f"{where}: train")
        section = METHOD_DEFAULTS[method].section
        return cls(
            method=method,
            seed=int(data.get("seed", 0)),
            preset=str(data.get("preset", "cpu")),
            device=str(data.get("device", "cpu")),
            env=env_config_from_dict(data["env"]),
            train=data["train"],
            mapl=stored_mapl_config(data.get("mapl")) if section == "mapl" else None,
            llm_reward=llm_reward_config_from_dict(data.get("llm_reward")) if section == "llm_reward" else None,
        )


def env_config_to_dict(cfg: EnvConfig) -> dict[str, Any]:
    return _plain(dataclasses.asdict(cfg))


def env_config_from_dict(data: dict[str, Any]) -> EnvConfig:
    if not isinstance(data, dict):
        raise ConfigError("the env section of a run config must be a mapping")
    data = dict(data)
    try:
        terrain, num_envs = data.pop("terrain"), data.pop("num_envs")
    except KeyError as exc:
        raise ConfigError(f"env config lacks {exc.args[0]!r}") from None
    return make_env_config(terrain, num_envs, **data)


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value
