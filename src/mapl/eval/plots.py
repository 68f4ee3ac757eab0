"""Learning curves from run folders' metrics.csv: mean and standard error across seeds per group."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from mapl.errors import ConfigError
from mapl.files import read_text
from mapl.run_folder import RunFolder


def read_metrics(run_dir: Path) -> dict[str, np.ndarray]:
    """Columns of RUN/metrics.csv as float arrays."""
    path = RunFolder(run_dir).metrics
    rows = list(csv.DictReader(read_text(path, "metrics file").splitlines()))
    if not rows:
        return {}
    try:  # an empty cell is a column the run's version did not write yet (NaN); text or a cut row is damage
        return {key: np.array([np.nan if r[key] == "" else float(r[key]) for r in rows]) for key in rows[0]}
    except (TypeError, ValueError):  # a short row gives None, a damaged one text
        raise ConfigError(f"metrics file {path} is damaged: not a number in every column of every row") from None


def group_runs(run_dirs: list[Path]) -> dict[str, list[Path]]:
    """Group run folders by name with the seed suffix removed (``expert-plane-s0`` -> ``expert-plane``)."""
    groups: dict[str, list[Path]] = defaultdict(list)
    for run in run_dirs:
        name = Path(run).name
        base, sep, tail = name.rpartition("-s")
        groups[base if sep and tail.isdigit() else name].append(Path(run))
    return dict(groups)


def plot_learning_curves(
    run_dirs: list[Path], out: Path, metric: str = "lin_vel_tracking", x: str = "env_steps", smooth: int = 5
) -> Path:
    """Plot ``metric`` against ``x`` (env_steps, wall_time_s or iteration): one line per group, mean +- s.e."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {label: _curves(runs, metric) for label, runs in sorted(group_runs(run_dirs).items())}
    if not any(groups.values()):
        raise ConfigError(f"nothing to plot: the metrics.csv of {', '.join(map(str, run_dirs))} hold no rows")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, curves in groups.items():
        if not curves:
            continue
        n = min(len(c[metric]) for c in curves)
        ys = np.stack([moving_average(c[metric][:n], smooth) for c in curves])
        xs = curves[0][x][:n]
        if x == "wall_time_s":
            xs = np.mean([c[x][:n] for c in curves], axis=0) / 60.0
        mean = ys.mean(axis=0)
        (line,) = ax.plot(xs, mean, label=f"{label} (n={len(curves)})")
        if len(curves) > 1:
            se = ys.std(axis=0, ddof=1) / np.sqrt(len(curves))
            ax.fill_between(xs, mean - se, mean + se, alpha=0.25, color=line.get_color())
    ax.set_xlabel({"env_steps": "env steps", "wall_time_s": "wall-clock minutes", "iteration": "PPO iteration"}[x])
    ax.set_ylabel(metric.replace("_", " "))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def _curves(runs: list[Path], metric: str) -> list[dict[str, np.ndarray]]:
    """The runs' metrics that have rows (a run just started has none yet)."""
    curves = [(run, read_metrics(run)) for run in runs]
    for run, c in curves:
        if c and metric not in c:
            raise ConfigError(f"{Path(run) / 'metrics.csv'} has no column {metric!r}; columns: {', '.join(c)}")
    return [c for _, c in curves if c]


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over `window` points (the first points average over what exists, padded with the first value)."""
    if window <= 1 or len(values) < window:
        return values
    kernel = np.ones(window) / window
    padded = np.concatenate([np.full(window - 1, values[0]), values])
    return np.convolve(padded, kernel, mode="valid")
