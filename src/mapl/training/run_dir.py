"""The run folder: one per run, holding the resolved config, logs, metrics and checkpoints.

Layout::

    RUN/config.yaml          resolved env + PPO + method settings (what --resume reads back)
    RUN/metrics.csv          one row per PPO iteration (tracking metrics, env steps, wall time)
    RUN/train.log            RSL-RL's per-iteration console report
    RUN/events.out.tfevents* TensorBoard logs
    RUN/checkpoints/latest.pt  rewritten atomically after every iteration
    RUN/checkpoints/continuation.pt  when a run stopped at an iteration's end: the rest of its state, so that
                             --resume goes on exactly (``mapl.continuation``)
    RUN/model_N.pt           RSL-RL's own saves, every save_interval iterations and at the end
    RUN/summary.json         final metrics
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from mapl.config.run import RunConfig, env_config_from_dict, env_config_to_dict
from mapl.errors import MaplError
from mapl.files import read_yaml
from mapl.run_folder import RunFolder, write_atomic

CONFIG_FILE = RunFolder.CONFIG
CHECKPOINT_DIR = RunFolder.CHECKPOINTS
LATEST = RunFolder.LATEST
__all__ = [
    "CONFIG_FILE",
    "CHECKPOINT_DIR",
    "LATEST",
    "RunFolder",
    "env_config_from_dict",
    "env_config_to_dict",
    "write_atomic",
]


def save_config(run_dir: Path, config: RunConfig) -> None:
    """Write the resolved run config (atomically)."""
    write_atomic(run_dir / CONFIG_FILE, yaml.safe_dump(config.to_dict(), sort_keys=False))


def load_config(run_dir: Path) -> RunConfig:
    """Read a run's config.yaml with a clear error when it is missing or malformed."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        raise MaplError(f"{run_dir} is not a mapl run folder (no {CONFIG_FILE})")
    return RunConfig.from_dict(read_yaml(path, "run config"), str(path))


def latest_checkpoint(run_dir: Path) -> Path | None:
    path = RunFolder(run_dir).latest
    return path if path.is_file() else None


def write_summary(run_dir: Path, summary: dict[str, Any]) -> None:
    write_atomic(RunFolder(run_dir).summary, json.dumps(summary, indent=2))
