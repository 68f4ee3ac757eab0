"""``mapl report``: one Markdown file with every figure and table of a sweep, beside the paper's claims.

Each section names the figure or table of the paper it reproduces, the exact commands that produced it
(the sweep, then this report), the runs it used, and what the paper reports there. The teacher behind the
runs is stated at the top: numbers from the offline rule teacher are a pipeline check, not LLM results.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mapl.errors import ConfigError
from mapl.files import check_output_folder, read_json, read_yaml
from mapl.report import figures as F
from mapl.run_folder import RunFolder
from mapl.sweep.grid import format_budgets
from mapl.sweep.runner import SWEEP_FILE

REPORT_FILE = "report.md"
RUN_KEYS = frozenset({"run_id", "method", "terrain", "seed"})  # what the figures read of each manifest entry

#: What the paper reports for each figure (it gives curves, not numbers, except Table II).
PAPER_CLAIMS = {
    "fig3": "MAPL reaches the converged returns of the well-tuned expert reward on all four terrains and beats "
    "it on some; LLM Reward plateaus lower; LAPP without an environment reward fails to learn (5 seeds).",
    "fig4": "Every objective subset is worse than the full reward (about 2x the best pair); velocity alone stays "
    "near zero; 1000 trajectories beat 500 slightly; K = 1 vote learns almost as well as K >= 3 (3 seeds).",
    "fig5": "MAPL has the lowest forward-velocity error on every terrain from 0.4 to 1.0 m/s; LAPP's grows with "
    "the command.",
    "fig6": "Removing the potential difference degrades MAPL on every terrain; adding it to LAPP or LLM Reward "
    "plateaus early or destabilises them (5 seeds).",
    "fig7": "Expert rewards cluster near the origin; MAPL clusters closer still; LLM Reward has more variance; "
    "LAPP is biased away from the origin.",
    "fig8": "Large velocity and stability weights give high, similar returns; large smoothness weights give "
    "low returns (3 seeds).",
    "levels": "The paper shows no curriculum curves; it trains on the same terrain curriculum for every method.",
}

FIGURES: tuple[tuple[str, str, str, Callable], ...] = (
    ("fig3", "Fig. 3: training curves", "fig3_training_curves.png", F.training_curves),
    ("fig4", "Fig. 4: ablations", "fig4_ablations.png", F.ablations),
    ("fig5", "Fig. 5: forward-velocity error", "fig5_velocity_error.png", F.velocity_error),
    ("fig6", "Fig. 6: with and without the potential difference", "fig6_potential.png", F.potential_difference),
    ("fig7", "Fig. 7: height, roll and pitch", "fig7_posture.png", F.posture),
    ("fig8", "Fig. 8: lambda sensitivity", "fig8_lambda.png", F.lambda_sensitivity),
    ("levels", "Terrain curriculum: mean terrain level during training", "terrain_levels.png", F.terrain_levels),
)


def load_manifest(runs_dir: Path) -> dict[str, Any]:
    path = Path(runs_dir) / SWEEP_FILE
    if not path.exists():
        raise ConfigError(f"{runs_dir} has no {SWEEP_FILE}: run `mapl sweep GRID --runs-dir {runs_dir}` first")
    manifest = read_json(path, "sweep manifest")
    runs = manifest.get("runs") if isinstance(manifest, dict) else None
    if not isinstance(runs, list) or not all(_manifest_entry(r) for r in runs):
        raise ConfigError(f"sweep manifest {path} lacks a 'runs' list with {', '.join(sorted(RUN_KEYS))} of each run")
    return manifest


def _manifest_entry(entry: Any) -> bool:
    if not isinstance(entry, dict) or not isinstance(entry.get("run_id"), str):
        return False
    return entry["run_id"].startswith("job:") or RUN_KEYS <= set(entry)


def teachers(sweep: F.SweepRuns) -> dict[str, int]:
    """Teacher kinds behind the preference and code runs (from each run's config.yaml)."""
    kinds: dict[str, int] = {}
    for run in sweep.runs:
        cfg = read_yaml(RunFolder(run.path).config, "run config")
        if not isinstance(cfg, dict):
            raise ConfigError(f"run config {run.path / 'config.yaml'} is not a mapping")
        section = cfg.get("mapl") or cfg.get("llm_reward")
        if section is None:
            continue
        kind = section.get("teacher", {}).get("kind", "rule")
        if cfg.get("llm_reward", {}).get("code_file"):
            kind = "hand-written reward code"
        kinds[kind] = kinds.get(kind, 0) + 1
    return kinds


def final_table(sweep: F.SweepRuns, fraction: float = 0.1) -> list[str]:
    """Mean +- s.e. over seeds of the last 10% of iterations' tracking and the evaluated velocity error."""
    terrains = sweep.terrains()
    lines = ["| method | " + " | ".join(terrains) + " |", "|---|" + "---|" * len(terrains)]
    for method in F.METHOD_ORDER:
        cells = []
        for terrain in terrains:
            runs = sweep.select(method, terrain)
            finals = []
            errors = []
            for r in runs:
                m = sweep.metrics(r).get(F.tracking_metric(terrain))
                if m is not None and len(m):
                    finals.append(float(m[-max(1, int(len(m) * fraction)) :].mean()))
                ev = sweep.evaluation(r)
                if ev:
                    errors.append(float(np.mean([row["abs_error_mean"] for row in ev["velocity_error"]])))
            if not finals:
                cells.append("-")
                continue
            cell = f"{np.mean(finals):.3f}" + (f" ± {_se(finals):.3f}" if len(finals) > 1 else "")
            if errors:
                cell += f" (err {np.mean(errors):.2f} m/s)"
            cells.append(cell + f", n={len(finals)}")
        if any(c != "-" for c in cells):
            lines.append(f"| {F.METHOD_LABEL[method]} | " + " | ".join(cells) + " |")
    return lines


def level_table(sweep: F.SweepRuns) -> list[str]:
    """``mapl eval``'s fixed-level rollouts: success (no fall) and linear tracking per level, mean over seeds;
    the columns are the levels every evaluated run has."""
    groups = {}
    for terrain in [t for t in sweep.terrains() if t != "plane"]:
        for method in F.METHOD_ORDER:
            evals = [ev for r in sweep.select(method, terrain) if (ev := sweep.evaluation(r)) and ev.get("levels")]
            if evals:
                groups[terrain, method] = evals
    if not groups:
        return []
    levels = sorted(set.intersection(*[{row["level"] for row in ev["levels"]} for g in groups.values() for ev in g]))
    lines = ["| terrain | method | seeds | " + " | ".join(f"level {v}" for v in levels) + " |",
             "|---|---|---|" + "---|" * len(levels)]  # fmt: skip
    for (terrain, method), evals in groups.items():
        cells = []
        for level in levels:
            rows = [row for ev in evals for row in ev["levels"] if row["level"] == level]
            success = np.mean([row["success"] for row in rows])
            cells.append(f"{success:.0%} ({np.mean([row['lin_vel_tracking'] for row in rows]):.2f})")
        lines.append(f"| {terrain} | {F.METHOD_LABEL[method]} | {len(evals)} | " + " | ".join(cells) + " |")
    return lines


def _se(values: list[float]) -> float:
    return float(np.std(values, ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


def accuracy_table(runs_dir: Path) -> tuple[list[str], dict[str, Any] | None]:
    path = Path(runs_dir) / "accuracy" / "accuracy.json"
    if not path.is_file():
        return [], None
    data = read_json(path, "accuracy result")
    columns = ("overall", "velocity", "stability", "smoothness")
    lines = ["| strategy | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for strategy, cells in data["results"].items():
        row = []
        for col in columns:
            cell = cells.get(col)
            if not cell or cell.get("accuracy") is None:
                row.append("×")
                continue
            paper = cell.get("paper")
            row.append(f"{cell['accuracy']:.0%}" + (f" (paper {paper:.0%})" if paper is not None else ""))
        lines.append(f"| {strategy.upper()} | " + " | ".join(row) + " |")
    return lines, data


def unfinished(sweep: F.SweepRuns, manifest: dict[str, Any]) -> list[tuple[str, int, int]]:
    """(run id, iterations done, budget) of the runs with results that have not reached their budget."""
    budget = {e["run_id"]: e.get("iterations", manifest.get("iterations")) for e in manifest["runs"]}
    out = []
    for run in sweep.runs:
        done = len(sweep.metrics(run).get("iteration", []))
        if isinstance(budget.get(run.run_id), int) and done < budget[run.run_id]:
            out.append((run.run_id, done, budget[run.run_id]))
    return out


def budgets(manifest: dict[str, Any]) -> str:
    """The runs' PPO budgets ('400', or '400/800' when experiments set their own)."""
    default = manifest.get("iterations")
    found = [e.get("iterations", default) for e in manifest["runs"] if not e["run_id"].startswith("job:")]
    return format_budgets(v for v in found if isinstance(v, int)) or str(default)


def write_report(runs_dir: Path, out_dir: Path | None = None) -> Path:
    """Build every figure and table of the sweep in ``runs_dir``; returns the report's path."""
    runs_dir = Path(runs_dir)
    out_dir = check_output_folder(out_dir or runs_dir / "report", "--out")
    manifest = load_manifest(runs_dir)
    sweep = F.SweepRuns(runs_dir, manifest)
    if not sweep.runs:
        raise ConfigError(f"{runs_dir} holds no finished runs yet")
    kinds = teachers(sweep)  # reads every run's config.yaml: a damaged one is refused before writing
    out_dir.mkdir(parents=True, exist_ok=True)
    sweep_cmd = manifest.get("command") or f"mapl sweep {manifest.get('grid_file', 'GRID')}"
    report_cmd = f"mapl report {runs_dir}" + (f" --out {out_dir}" if out_dir != runs_dir / "report" else "")
    lines = [
        f"# Reproduction report: grid `{manifest.get('grid')}`",
        "",
        f"Produced by `{sweep_cmd}` then `{report_cmd}`, on {platform.node() or 'this machine'} "
        f"({os.cpu_count()} CPU cores, {platform.machine()}, {platform.python_implementation()} "
        f"{platform.python_version()}), {time.strftime('%Y-%m-%d %H:%M')}.",
        f"{len(sweep.runs)} runs with results, budgets of {budgets(manifest)} PPO iterations; teachers: "
        + ", ".join(f"{k} ({v} run{'' if v == 1 else 's'})" for k, v in sorted(kinds.items()))
        + ".",
        "",
    ]
    short = unfinished(sweep, manifest)
    if short:
        listed = ", ".join(f"`{run_id}` ({done} of {budget})" for run_id, done, budget in short)
        lines += [f"Not yet at their budget (their curves and numbers stop where they are): {listed}.", ""]
    if "rule" in kinds or "hand-written reward code" in kinds:
        lines += [
            "> The offline rule teacher is a scripted stand-in for an LLM and the LLM Reward runs here use a",
            "> hand-written function: these numbers check the pipeline and are **not** LLM results.",
            "",
        ]
    lines += ["## Final tracking (Fig. 3's end points)", "",
              "Linear tracking reward (difficulty-weighted on uneven terrains), mean ± standard error over seeds of "
              "the last 10% of iterations; in brackets the forward-velocity error of `mapl eval` averaged over the "
              "commands.", "", *final_table(sweep), "", f"Paper: {PAPER_CLAIMS['fig3']}", ""]  # fmt: skip
    for key, title, filename, make in FIGURES:
        used = make(sweep, out_dir / filename)
        lines += [f"## {title}", ""]
        if not used:
            lines += ["Not produced: the sweep has no runs for it.", ""]
            continue
        lines += [f"![{title}]({filename})", "", f"Paper: {PAPER_CLAIMS[key]}", "",
                  f"Runs ({len(used)}): " + ", ".join(f"`{u}`" for u in sorted(set(used))), ""]  # fmt: skip
    levels = level_table(sweep)
    if levels:
        lines += ["## Fixed terrain levels (`mapl eval`)", "",
                  "Share of robots that do not fall in one episode (20 s unless `--level-seconds` says otherwise) "
                  "started on the given difficulty row under random commands, curriculum off; in brackets their "
                  "linear tracking while up (not difficulty-weighted); mean over seeds.", "", *levels,
                  ""]  # fmt: skip
    table, acc = accuracy_table(runs_dir)
    lines += ["## Table II: ranking accuracy", ""]
    if acc is None:
        lines += ["Not produced: no `accuracy/accuracy.json` (the grid's `accuracy` job).", ""]
    else:
        lines += [f"{acc['pairs']} pairs, teacher `{acc.get('teacher_description', acc.get('teacher'))}`, "
                  f"K = {acc.get('votes')}; agreement with the expert reward (split: "
                  + "; ".join(f"{k} = {' + '.join(v)}" for k, v in acc.get("expert_split", {}).items()) + ").",
                  "", *table, "", "Command: `" + _job_command(manifest, "accuracy") + "`", ""]  # fmt: skip
    path = out_dir / REPORT_FILE
    path.write_text("\n".join(lines) + "\n")
    return path


def _job_command(manifest: dict[str, Any], name: str) -> str:
    for entry in manifest.get("runs", []):
        if entry.get("run_id") == f"job:{name}" and entry.get("commands"):
            return entry["commands"][0]
    return f"mapl {name}"
