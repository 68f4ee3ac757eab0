"""The run folder: one per run, holding the resolved config, logs, metrics and checkpoints.

Layout::

    RUN/config.yaml          resolved env + PPO + method settings (what --resume reads back)
    RUN/metrics.csv          one row per PPO iteration (tracking metrics, env steps, wall time)
    RUN/train.log            RSL-RL's per-iteration console report
    RUN/events.out.tfevents* TensorBoard logs
    RUN/checkpoints/latest.pt  rewritten atomically after every iteration
    RUN/model_N.pt           RSL-RL's own saves, every save_interval iterations and at the end
    RUN/summary.json         final metrics
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import yaml

from mapl.errors import ConfigError, MaplError
from mapl.files import read_yaml
from mapl.run_folder import RunFolder, write_atomic
from mapl.sim.config import EnvConfig, make_env_config
from mapl.training.ppo_config import check_class_names

CONFIG_FILE = RunFolder.CONFIG
CHECKPOINT_DIR = RunFolder.CHECKPOINTS
LATEST = RunFolder.LATEST
__all__ = ["CONFIG_FILE", "CHECKPOINT_DIR", "LATEST", "RunFolder", "write_atomic"]


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def env_config_to_dict(cfg: EnvConfig) -> dict[str, Any]:
    return _plain(dataclasses.asdict(cfg))


def env_config_from_dict(data: dict[str, Any]) -> EnvConfig:
    data = dict(data)
    try:
        terrain, num_envs = data.pop("terrain"), data.pop("num_envs")
    except KeyError as exc:
        raise ConfigError(f"env config lacks {exc.args[0]!r}") from None
    return make_env_config(terrain, num_envs, **data)


def save_config(run_dir: Path, config: dict[str, Any]) -> None:
    """Write the resolved run config (atomically)."""
    write_atomic(run_dir / CONFIG_FILE, yaml.safe_dump(_plain(config), sort_keys=False))


def load_config(run_dir: Path) -> dict[str, Any]:
    """Read a run's config.yaml with a clear error when it is missing or malformed."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        raise MaplError(f"{run_dir} is not a mapl run folder (no {CONFIG_FILE})")
    data = read_yaml(path, "run config")
    if not isinstance(data, dict) or "env" not in data or "train" not in data:
        raise ConfigError(f"{path} lacks the 'env' and 'train' sections of a mapl run config")
    check_class_names(data["train"], f"{path}: train")
    return data


def latest_checkpoint(run_dir: Path) -> Path | None:
    path = RunFolder(run_dir).latest
    return path if path.is_file() else None


def write_summary(run_dir: Path, summary: dict[str, Any]) -> None:
    write_atomic(RunFolder(run_dir).summary, json.dumps(summary, indent=2))
