"""The one loader of a new run's config: preset, method defaults, then a file, then ``--set``, then named flags.

Each later source wins: a preset sizes the run (envs, networks, the scorer, the env off the plane), a method's
defaults change its section (``config/methods.py``), a YAML file and ``--set SECTION.KEY=VALUE`` items override
any setting, and the command's named flags (``--num-envs``, ``--votes``, ...) override those.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mapl.config.methods import (
    METHOD_DEFAULTS,
    LLMRewardConfig,
    MaplConfig,
    llm_reward_config_from_dict,
    mapl_config_from_dict,
    run_size_defaults,
)
from mapl.config.ppo import deep_merge, make_train_config
from mapl.config.presets import get_preset
from mapl.config.run import RunConfig
from mapl.errors import ConfigError, typed_value
from mapl.files import read_yaml
from mapl.objectives.prompts import build_queries
from mapl.objectives.spec import load_objectives
from mapl.rewards.lambdas import aggregation_weights, preset_weights
from mapl.sim.config import make_env_config

SECTIONS = ("env", "train", "mapl", "llm_reward")


@dataclass
class RunRequest:
    """What a user asks for; None in a flag means "not given" (the file, ``--set`` or the default decides)."""

    method: str = "expert"
    terrain: str = "plane"
    preset: str = "cpu"
    seed: int = 0
    device: str = "cpu"
    config_file: Path | None = None
    sets: list[str] = field(default_factory=list)
    num_envs: int | None = None
    backend: str | None = None
    method_flags: dict[str, Any] = field(default_factory=dict)  # fields of the method's section (others ignored)


def resolve_run_config(request: RunRequest) -> RunConfig:
    """The validated config of a new run."""
    if request.method not in METHOD_DEFAULTS:
        raise ConfigError(f"unknown method {request.method!r}; known: {', '.join(METHOD_DEFAULTS)}")
    preset = get_preset(request.preset)
    given = deep_merge(load_config_file(request.config_file), parse_overrides(request.sets))
    env_over = dict(given["env"])
    num_envs = env_over.pop("num_envs", None)  # a 0 from --config or --set is refused, not read as unset
    if request.num_envs is not None:
        num_envs = request.num_envs
    num_envs = typed_value("env.num_envs", 0, preset.num_envs if num_envs is None else num_envs)
    env_over.pop("terrain", None)
    env_over = deep_merge(preset.env_overrides(request.terrain), env_over)
    if request.backend is not None:
        env_over["physics"] = {**env_over.get("physics", {}), "backend": request.backend}
    env = make_env_config(request.terrain, num_envs, **env_over)
    config = RunConfig(request.method, request.seed, preset.name, request.device, env,
                       make_train_config(preset.name, **given["train"]))  # fmt: skip
    defaults = METHOD_DEFAULTS[request.method]
    if defaults.section == "mapl":
        data = deep_merge(run_size_defaults(env.num_envs), {"scorer": dict(preset.scorer)})
        data = _section(MaplConfig, defaults.overrides, given["mapl"], request.method_flags, data)
        config.mapl = mapl_config_from_dict(data)
        config.mapl.lambdas = run_lambdas(config.mapl, request.terrain)
        if config.mapl.value_baseline == "potential":
            from mapl.rewards.value_baseline import CLASS_NAME as POTENTIAL_CRITIC  # torch and RSL-RL: only here

            residual = round(1.0 - float(config.train["algorithm"]["gamma"]), 12)  # W at the direct score's scale
            config.train["critic"].update(class_name=POTENTIAL_CRITIC, potential_scale=float(config.mapl.reward_scale),
                                          residual_scale=residual)  # fmt: skip
    elif defaults.section == "llm_reward":
        data = _section(LLMRewardConfig, defaults.overrides, given["llm_reward"], request.method_flags)
        config.llm_reward = llm_reward_config_from_dict(data)
    return config


def run_lambdas(cfg: MaplConfig, terrain: str) -> dict[str, float] | str:
    """``cfg``'s weights checked against its heads (its objectives as its query asks them); none given: the shipped
    preset's, written out, so that the run keeps them if the preset changes."""
    objectives = load_objectives(cfg.objectives, cfg.objective_files, cfg.objective_params)
    heads = [name for q in build_queries(cfg.query, objectives) for name in q.outputs]
    weights = preset_weights(heads, terrain) if cfg.lambdas is None else cfg.lambdas
    aggregation_weights(heads, weights, terrain)  # a missing or unknown weight stops here
    return weights


def _section(cls: type, method: dict, given: dict, flags: dict, base: dict | None = None) -> dict[str, Any]:
    """A method section's values: ``base`` (run-size defaults), the method's, the file's and --set's, then the
    flags that are fields of ``cls``."""
    data = deep_merge(deep_merge(copy.deepcopy(base or {}), copy.deepcopy(method)), copy.deepcopy(given))
    names = {f.name for f in dataclasses.fields(cls)}
    data.update({k: v for k, v in flags.items() if v is not None and k in names})
    return data


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """``section.key.sub=value`` strings into {'env': {...}, 'train': {...}} (values parsed as YAML)."""
    out: dict[str, dict[str, Any]] = {name: {} for name in SECTIONS}
    for item in items:
        key, sep, raw = item.partition("=")
        section, _, rest = key.partition(".")
        if not sep or section not in out or not rest:
            raise ConfigError(
                f"bad --set {item!r}: expected SECTION.KEY=VALUE with SECTION one of {', '.join(SECTIONS)}"
            )
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        node = out[section]
        parts = rest.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def load_config_file(path: Path | None) -> dict[str, dict[str, Any]]:
    """A ``--config`` YAML file's sections (each a mapping; nothing but the four sections)."""
    if path is None:
        return {name: {} for name in SECTIONS}
    data = read_yaml(path, "config file") or {}
    if not isinstance(data, dict) or set(data) - set(SECTIONS):
        raise ConfigError(f"{path}: expected only the top-level sections {', '.join(SECTIONS)}")
    for name in SECTIONS:
        if not isinstance(data.get(name) or {}, dict):
            raise ConfigError(f"{path}: section {name!r} must be a mapping")
    return {name: data.get(name) or {} for name in SECTIONS}
