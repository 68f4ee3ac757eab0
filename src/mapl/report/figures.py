"""The paper's figures (Fig. 3-8) from the run folders of a sweep, as PNG files.

Every function takes the sweep's runs (``SweepRuns``), writes one PNG and returns the run ids it used (an
empty list when the sweep has no runs for that figure, in which case no file is written).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mapl.eval.plots import moving_average, read_metrics
from mapl.files import read_json
from mapl.run_folder import RunFolder

TERRAIN_ORDER = ("plane", "waves", "stairs", "obstacles")
METHOD_ORDER = ("mapl", "expert", "llm-reward", "lapp")
METHOD_LABEL = {"mapl": "MAPL", "expert": "Expert", "llm-reward": "LLM Reward", "lapp": "LAPP"}
COLORS = {"mapl": "tab:blue", "expert": "tab:gray", "llm-reward": "tab:orange", "lapp": "tab:green"}


@dataclass
class Run:
    run_id: str
    method: str
    terrain: str
    seed: int
    variant: str
    path: Path
    budget: int | None = None  # PPO iterations its experiment runs to

    @property
    def group(self) -> str:
        return self.run_id.rsplit("/", 1)[0]


class SweepRuns:
    """The finished runs of a sweep folder (its ``sweep.json``), with cached metrics and evaluations."""

    def __init__(self, runs_dir: Path, manifest: dict[str, Any]):
        self.runs_dir = Path(runs_dir)
        self.manifest = manifest
        self.runs: list[Run] = []
        for entry in manifest.get("runs", []):
            if entry["run_id"].startswith("job:"):
                continue
            path = self.runs_dir / entry["run_id"]
            if RunFolder(path).metrics.is_file():
                budget = entry.get("iterations", manifest.get("iterations"))
                budget = budget if isinstance(budget, int) else None
                self.runs.append(Run(entry["run_id"], entry["method"], entry["terrain"], int(entry["seed"]),
                                     entry.get("variant", ""), path, budget))  # fmt: skip
        self._metrics: dict[str, dict[str, np.ndarray]] = {}
        last = [self.metrics(r)["env_steps"][-1] for r in self.runs if len(self.metrics(r).get("env_steps", []))]
        # env steps are plotted in millions, or in thousands for short runs
        self.step_unit = ("M", 1e6) if max(last, default=0) >= 1e6 else ("k", 1e3)

    def select(self, method: str | None = None, terrain: str | None = None, variant: str | None = "") -> list[Run]:
        def keep(r: Run) -> bool:
            return (
                (method is None or r.method == method)
                and (terrain is None or r.terrain == terrain)
                and (variant is None or r.variant == variant)
            )

        return [r for r in self.runs if keep(r)]

    def metrics(self, run: Run) -> dict[str, np.ndarray]:
        """The run's metrics up to its budget: a run resumed past it is compared at equal env steps."""
        if run.run_id not in self._metrics:
            metrics = read_metrics(run.path)
            if run.budget is not None and "iteration" in metrics:
                keep = metrics["iteration"] < run.budget
                metrics = {key: values[keep] for key, values in metrics.items()}
            self._metrics[run.run_id] = metrics
        return self._metrics[run.run_id]

    def evaluation(self, run: Run) -> dict[str, Any] | None:
        path = RunFolder(run.path).evaluation
        return read_json(path, "evaluation") if path.is_file() else None

    def terrains(self) -> list[str]:
        present = {r.terrain for r in self.runs}
        return [t for t in TERRAIN_ORDER if t in present]


def tracking_metric(terrain: str) -> str:
    """The paper's curve metric: linear tracking, difficulty-weighted on uneven terrains."""
    return "lin_vel_tracking" if terrain == "plane" else "lin_vel_tracking_weighted"


def smoothing_window(n: int) -> int:
    """The paper's moving average of 100 iterations, shrunk for short runs."""
    return max(1, min(100, n // 5))


def mean_se(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    n = min(len(c) for c in curves)
    ys = np.stack([c[:n] for c in curves])
    se = ys.std(axis=0, ddof=1) / np.sqrt(len(ys)) if len(ys) > 1 else np.zeros(n)
    return ys.mean(axis=0), se


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _curve(ax, sweep: SweepRuns, runs: list[Run], metric: str, label: str, **style) -> list[str]:
    curves = [sweep.metrics(r) for r in runs]
    curves = [c for c in curves if c and metric in c and len(c[metric])]
    if not curves:
        return []
    n = min(len(c[metric]) for c in curves)
    window = smoothing_window(n)
    mean, se = mean_se([moving_average(c[metric][:n], window) for c in curves])
    xs = curves[0]["env_steps"][:n] / sweep.step_unit[1]
    (line,) = ax.plot(xs, mean, label=f"{label} (n={len(curves)})", **style)
    if len(curves) > 1:
        ax.fill_between(xs, mean - se, mean + se, alpha=0.2, color=line.get_color())
    return [r.run_id for r in runs]


def _finish(fig, axes, out: Path, ylabel: str, unit: tuple[str, float] = ("M", 1e6)) -> None:
    from matplotlib.ticker import MaxNLocator

    for ax in np.atleast_1d(axes).ravel():
        if ax.has_data():
            ax.xaxis.set_major_locator(MaxNLocator(5))
            ax.set_xlabel(f"env steps ({unit[0]})")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        else:
            ax.set_visible(False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    _plt().close(fig)


def _per_terrain(
    sweep: SweepRuns,
    out: Path,
    terrains: list[str],
    draw: Callable[[Any, str], list[str]],
    ylabel: str = "linear velocity tracking",
) -> list[str]:
    """One curve panel per terrain; ``draw(ax, terrain)`` adds the lines and returns the runs used."""
    if not terrains:
        return []
    fig, axes = _plt().subplots(1, len(terrains), figsize=(4.2 * len(terrains), 3.4), squeeze=False)
    used: list[str] = []
    for ax, terrain in zip(axes[0], terrains, strict=True):
        used += draw(ax, terrain)
        ax.set_title(terrain)
    if not used:
        _plt().close(fig)
        return []
    _finish(fig, axes, out, ylabel, sweep.step_unit)
    return used


def training_curves(sweep: SweepRuns, out: Path) -> list[str]:
    """Fig. 3: velocity tracking during training, one panel per terrain, one line per method."""

    def draw(ax, terrain: str) -> list[str]:
        used: list[str] = []
        for method in METHOD_ORDER:
            used += _curve(ax, sweep, sweep.select(method, terrain), tracking_metric(terrain), METHOD_LABEL[method],
                           color=COLORS[method], linestyle="--" if method == "expert" else "-")  # fmt: skip
        return used

    return _per_terrain(sweep, out, sweep.terrains(), draw, "linear tracking (x (d+1)/10 off the plane)")


def terrain_levels(sweep: SweepRuns, out: Path) -> list[str]:
    """The curriculum: mean terrain level during training on each uneven terrain, one line per method."""

    def draw(ax, terrain: str) -> list[str]:
        used: list[str] = []
        for method in METHOD_ORDER:
            used += _curve(ax, sweep, sweep.select(method, terrain), "terrain_level", METHOD_LABEL[method],
                           color=COLORS[method], linestyle="--" if method == "expert" else "-")  # fmt: skip
        return used

    return _per_terrain(sweep, out, [t for t in sweep.terrains() if t != "plane"], draw, "mean terrain level")


ABLATION_PANELS = (
    ("objective subsets", lambda v: v == "" or set(v.split("-")) <= {"vel", "sta", "smo", "all", "2000"}),
    ("teacher (LLM backbone)", lambda v: v == "" or v.startswith(("teacher-", "llm-"))),
    ("trajectory buffer size", lambda v: v == "" or v.startswith("buffer-")),
    ("votes per ranking (K)", lambda v: v == "" or v.startswith("votes-")),
)


def ablations(sweep: SweepRuns, out: Path) -> list[str]:
    """Fig. 4: MAPL on the plane with parts changed; y is the expert ("eval") reward per step."""
    variants = sorted({r.variant for r in sweep.select("mapl", "plane", None)})
    if len(variants) < 2:
        return []
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), squeeze=False)
    used: list[str] = []
    for ax, (title, keep) in zip(axes.ravel(), ABLATION_PANELS, strict=True):
        chosen = [v for v in variants if keep(v)]
        if len(chosen) < 2:
            continue
        for v in chosen:
            used += _curve(ax, sweep, sweep.select("mapl", "plane", v), "expert_reward", v or "MAPL (full)")
        ax.set_title(title)
    if not used:
        return []
    _finish(fig, axes, out, "eval (expert) reward per step", sweep.step_unit)
    return sorted(set(used))


def velocity_error(sweep: SweepRuns, out: Path) -> list[str]:
    """Fig. 5: forward-velocity error at fixed forward commands, per terrain and method."""
    terrains = sweep.terrains()
    plt = _plt()
    fig, axes = plt.subplots(1, max(1, len(terrains)), figsize=(4 * max(1, len(terrains)), 3.2), squeeze=False)
    used: list[str] = []
    for ax, terrain in zip(axes[0], terrains, strict=False):
        for method in METHOD_ORDER:
            rows = []
            runs = [r for r in sweep.select(method, terrain) if sweep.evaluation(r)]
            for r in runs:
                rows.append({row["command"]: row["abs_error_mean"] for row in sweep.evaluation(r)["velocity_error"]})
            if not rows:
                continue
            commands = sorted(set.intersection(*[set(r) for r in rows]))
            mean, se = mean_se([np.array([r[c] for c in commands]) for r in rows])
            ax.errorbar(commands, mean, yerr=se, marker="o", capsize=3, label=f"{METHOD_LABEL[method]} (n={len(rows)})",
                        color=COLORS[method])  # fmt: skip
            used += [r.run_id for r in runs]
        ax.set_title(terrain)
        ax.set_xlabel("forward command (m/s)")
        ax.set_ylabel("|velocity error| (m/s)")
        ax.grid(alpha=0.3)
        if ax.has_data():
            ax.legend(fontsize=7)
    if not used:
        _plt().close(fig)
        return []
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return used


#: (method, the variant that flips the potential difference, whether the base run uses it): MAPL's default is the
#: potential difference, so its variant is the direct score; LAPP's and LLM Reward's variants add it.
POTENTIAL_PAIRS = (("mapl", "score", True), ("lapp", "potential", False), ("llm-reward", "potential", False))


def potential_difference(sweep: SweepRuns, out: Path) -> list[str]:
    """Fig. 6: each method with (solid) and without (dashed) the potential difference, per terrain."""

    def draw(ax, terrain: str) -> list[str]:
        used: list[str] = []
        for method, flipped, base_uses in POTENTIAL_PAIRS:
            for variant, uses in (("", base_uses), (flipped, not base_uses)):
                used += _curve(ax, sweep, sweep.select(method, terrain, variant), tracking_metric(terrain),
                               f"{METHOD_LABEL[method]} {'with' if uses else 'without'} PD", color=COLORS[method],
                               linestyle="-" if uses else "--")  # fmt: skip
        return used

    terrains = [t for t in sweep.terrains() if any(sweep.select(m, t, v) for m, v, _ in POTENTIAL_PAIRS)]
    return _per_terrain(sweep, out, terrains, draw)


def posture(sweep: SweepRuns, out: Path) -> list[str]:
    """Fig. 7: base height offset (from 0.34 m), roll and pitch at random steps in 16 plane envs."""
    data, used = {}, []
    for method in METHOD_ORDER:
        samples = defaultdict(list)
        for r in sweep.select(method, "plane"):
            ev = sweep.evaluation(r)
            if ev and "posture" in ev:
                used.append(r.run_id)
                for key, values in ev["posture"].items():
                    samples[key] += values
        if samples:
            data[method] = samples
    if not data:
        return []
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for ax, (key, title) in zip(axes, (("height_offset", "height offset (m)"), ("roll", "roll (rad)"),
                                        ("pitch", "pitch (rad)")), strict=True):  # fmt: skip
        methods = list(data)
        parts = ax.violinplot([data[m][key] for m in methods], showmedians=True)
        for body, m in zip(parts["bodies"], methods, strict=True):
            body.set_facecolor(COLORS[m])
        ax.set_xticks(range(1, len(methods) + 1), [METHOD_LABEL[m] for m in methods])
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return used


def lambda_sensitivity(sweep: SweepRuns, out: Path) -> list[str]:
    """Fig. 8: MAPL on the plane with one lambda changed at a time; y is the expert ("eval") reward."""
    variants = {r.variant for r in sweep.select("mapl", "plane", None) if r.variant.startswith("lam-")}
    if not variants:
        return []
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), squeeze=False)
    used: list[str] = []
    for ax, (short, name) in zip(axes[0], (("vel", "velocity"), ("sta", "stability"), ("smo", "smoothness")),
                                 strict=True):  # fmt: skip
        chosen = sorted(v for v in variants if v.startswith(f"lam-{short}-"))
        if not chosen:
            continue
        used += _curve(ax, sweep, sweep.select("mapl", "plane", ""), "expert_reward", "preset", color="k")
        for v in chosen:
            used += _curve(ax, sweep, sweep.select("mapl", "plane", v), "expert_reward", f"lambda = {v.split('-')[-1]}")
        ax.set_title(f"lambda of {name}")
    _finish(fig, axes, out, "eval (expert) reward per step", sweep.step_unit)
    return sorted(set(used))
