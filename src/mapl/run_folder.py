"""Every path of a run folder, named here once, and the atomic write its files are replaced with.

What each file holds is documented in ``mapl.training.run_dir`` (the training files) and in the methods that
write the others (``methods/mapl.py``, ``methods/llm_reward.py``, ``eval/accuracy.py``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class RunFolder:
    """The files of one run, as paths under ``root``."""

    CONFIG = "config.yaml"
    METRICS = "metrics.csv"
    TRAIN_LOG = "train.log"
    SUMMARY = "summary.json"
    EVAL = "eval.json"  # mapl eval's result
    CHECKPOINTS = "checkpoints"
    LATEST = "latest.pt"  # in CHECKPOINTS
    SCORER = "scorer.pt"  # in CHECKPOINTS
    CONTINUATION = "continuation.pt"  # in CHECKPOINTS: the latest checkpoint's envs, generators, method state
    INITIAL_MODEL = "model_0.pt"  # RSL-RL's save of the untrained policy
    STORE = "labels.sqlite"
    TRAJECTORIES = "trajectories.npz"
    MAPL_STATE = "mapl_state.json"
    ROUNDS = "rounds.jsonl"  # one line per finished scorer round: accuracy, loss, how far sigma moved
    REWARD_CODE = "reward_code.py"
    REWARD_CODE_SUMMARY = "reward_code.json"
    REWARD_CODE_ATTEMPTS = "reward_code"
    ROLLOUT = "rollout.npz"  # mapl accuracy: the expert reward terms of every pair

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.root)!r})"

    config = property(lambda self: self.root / self.CONFIG)
    metrics = property(lambda self: self.root / self.METRICS)
    train_log = property(lambda self: self.root / self.TRAIN_LOG)
    summary = property(lambda self: self.root / self.SUMMARY)
    evaluation = property(lambda self: self.root / self.EVAL)
    checkpoints = property(lambda self: self.root / self.CHECKPOINTS)
    latest = property(lambda self: self.root / self.CHECKPOINTS / self.LATEST)
    scorer = property(lambda self: self.root / self.CHECKPOINTS / self.SCORER)
    continuation = property(lambda self: self.root / self.CHECKPOINTS / self.CONTINUATION)
    initial_model = property(lambda self: self.root / self.INITIAL_MODEL)
    store = property(lambda self: self.root / self.STORE)
    trajectories = property(lambda self: self.root / self.TRAJECTORIES)
    mapl_state = property(lambda self: self.root / self.MAPL_STATE)
    rounds = property(lambda self: self.root / self.ROUNDS)
    reward_code = property(lambda self: self.root / self.REWARD_CODE)
    reward_code_summary = property(lambda self: self.root / self.REWARD_CODE_SUMMARY)
    reward_code_attempts = property(lambda self: self.root / self.REWARD_CODE_ATTEMPTS)
    rollout = property(lambda self: self.root / self.ROLLOUT)


def write_atomic(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` with ``text``: written beside it, then renamed over it (a crash leaves the old file)."""
    path = Path(path)
    # a name of its own, so that two processes replacing the same file never rename each other's half-written one
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
