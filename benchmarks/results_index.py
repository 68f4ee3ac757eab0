"""Tables and curves from docs/results/index.csv: every quoted learning run, recomputable from its metrics copy.

    python benchmarks/results_index.py --terrain plane                       # every (method, setting) on the plane
    python benchmarks/results_index.py --terrain plane --rows mapl:default expert:default --plot out.png
    python benchmarks/results_index.py --terrain plane --fig6 docs/img/fig6_plane.png \
        --pairs mapl:default:score mapl:paper-plain-critic:score-tp100 lapp:potential:default
    python benchmarks/results_index.py --add runs/cpu/stairs/mapl/s0 --setting default   # list a run

Per (method, setting): seeds, env steps, linear tracking over the last ``--window`` iterations (the
difficulty-weighted one off the plane; for runs stopped early, the last ones they have: compare those with
``--at``) as mean +- standard error over seeds, its ratio to the expert's default,
the first env steps at which the smoothed tracking reaches 0.7, and, where the run logged them, the mean
explained variance of the critic and the mean value loss. ``--fig6`` draws each pair WITH:WITHOUT the potential
difference, solid and dashed.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from mapl.eval.plots import moving_average

ROOT = Path(__file__).resolve().parents[1]
INDEX = ROOT / "docs" / "results" / "index.csv"


def read_index(path: Path = INDEX) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    columns = {}
    for key in rows[0]:
        try:
            columns[key] = np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])
        except ValueError:
            continue
    return columns


def metric(terrain: str) -> str:
    return "lin_vel_tracking" if terrain == "plane" else "lin_vel_tracking_weighted"


def summarise(
    runs: list[dict[str, np.ndarray]], terrain: str, window: int, threshold: float = 0.7, at: tuple[int, ...] = ()
) -> dict:
    key = metric(terrain)
    finals = np.array([m[key][-window:].mean() for m in runs])
    reach = []
    for m in runs:
        hit = np.flatnonzero(moving_average(m[key], 10) >= threshold)
        reach.append(float(m["env_steps"][hit[0]]) if hit.size else np.nan)
    out = {
        "seeds": len(runs),
        "env_steps": int(min(m["env_steps"][-1] for m in runs)),
        "tracking": float(finals.mean()),
        "tracking_se": float(finals.std(ddof=1) / np.sqrt(len(finals))) if len(finals) > 1 else float("nan"),
        "steps_to_0.7": float(np.nanmean(reach)) if not np.isnan(reach).all() else float("nan"),
        "reached_0.7": int(np.sum(~np.isnan(reach))),
        "base_height": float(np.mean([m["base_height"][-window:].mean() for m in runs])),
        "wall_clock_min": float(np.mean([m["wall_time_s"][-1] if "wall_time_s" in m else np.nan for m in runs])) / 60,
    }
    for it in at:
        values = [m[key][max(0, it - 9) : it + 1].mean() for m in runs if len(m[key]) > it]
        out[f"at_{it}"] = float(np.mean(values)) if values else float("nan")
    for name in ("explained_variance", "value_loss"):
        if all(name in m and not np.isnan(m[name]).all() for m in runs):
            out[f"mean_{name}"] = float(np.mean([np.nanmean(m[name]) for m in runs]))
    return out


def cut_at(run: dict[str, np.ndarray], env_steps: float) -> dict[str, np.ndarray]:
    """The iterations of ``run`` up to ``env_steps``."""
    keep = run["env_steps"] <= env_steps
    return {key: values[keep] for key, values in run.items()}


def grouped(rows: list[dict[str, str]], terrain: str) -> dict[tuple[str, str], list[dict[str, np.ndarray]]]:
    groups: dict[tuple[str, str], list[dict[str, np.ndarray]]] = defaultdict(list)
    seen = set()
    for row in rows:
        key = (row["method"], row["setting"], row["seed"])  # a repeated seed (e.g. a timing rerun): the first
        if row["terrain"] != terrain or key in seen:
            continue
        seen.add(key)
        groups[(row["method"], row["setting"])].append(read_csv(ROOT / row["csv"]))
    return groups


def plot_fig6(groups, terrain: str, pairs: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colors = {"mapl": "tab:blue", "lapp": "tab:green", "llm-reward": "tab:orange", "expert": "tab:gray"}
    key = metric(terrain)
    for pair in pairs:
        method, with_pd, without_pd = pair.split(":")
        for setting, style, label in ((with_pd, "-", "with PD"), (without_pd, "--", "without PD")):
            runs = groups.get((method, setting))
            if not runs:
                raise SystemExit(f"no runs for {method}:{setting} on {terrain} in {INDEX}")
            n = min(len(m[key]) for m in runs)
            curves = np.stack([moving_average(m[key][:n], 10) for m in runs])
            x = runs[0]["env_steps"][:n] / 1e6
            mean = curves.mean(axis=0)
            ax.plot(x, mean, style, color=colors.get(method), label=f"{method} {label} ({setting}, {len(runs)} seeds)")
            if len(runs) > 1:
                se = curves.std(axis=0, ddof=1) / np.sqrt(len(runs))
                ax.fill_between(x, mean - se, mean + se, color=colors.get(method), alpha=0.15)
    if ("expert", "default") in groups:
        runs = groups[("expert", "default")]
        n = min(len(m[key]) for m in runs)
        mean = np.stack([moving_average(m[key][:n], 10) for m in runs]).mean(axis=0)
        ax.plot(runs[0]["env_steps"][:n] / 1e6, mean, ":", color="black", label=f"expert ({len(runs)} seeds)")
    ax.set_xlabel("env steps (M)")
    ax.set_ylabel(key.replace("_", " "))
    ax.set_title(f"Fig. 6 on the {terrain}, rule teacher: with and without the potential difference")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def markdown(table: dict[str, dict], at: list[int]) -> str:
    """One row per METHOD:SETTING; a run shorter than the budget shows its last iterations as "partial"."""
    head = ["method:setting", "seeds", *[f"at {it}" for it in at], "last 20 (mean +- s.e.)", "x expert",
            "env steps to 0.7", "critic expl. var.", "wall clock (min, as run)"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    full = max(row["env_steps"] for row in table.values())
    for name, row in table.items():
        last = f"{row['tracking']:.3f}" + (f" +- {row['tracking_se']:.3f}" if row["seeds"] > 1 else "")
        if row["env_steps"] < full:
            last = f"partial ({row['env_steps'] / 1e6:.1f} M steps)"
        reach = "-"
        if row["reached_0.7"]:
            reach = f"{row['steps_to_0.7'] / 1e6:.1f} M ({row['reached_0.7']}/{row['seeds']})"
        cells = [name, str(row["seeds"]), *[_num(row.get(f"at_{it}")) for it in at], last,
                 _num(row["ratio_to_expert"], 2) if row["env_steps"] == full else "-", reach,
                 _num(row.get("mean_explained_variance"), 2), _num(row["wall_clock_min"], 0)]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def add_run(run_dir: Path, setting: str, index: Path = INDEX) -> dict[str, str]:
    """Copy a run folder's metrics.csv to docs/results/TERRAIN/METHOD-SETTING-sSEED.csv and list it in the
    index (replacing the row of the same copy, so a run that went on can be added again)."""
    import shutil

    import yaml

    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    terrain, method, seed = config["env"]["terrain"], config["method"], int(config["seed"])
    copy = Path("docs") / "results" / terrain / f"{method}-{setting}-s{seed}.csv"
    (ROOT / copy).parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_dir / "metrics.csv", ROOT / copy)
    row = {"terrain": terrain, "method": method, "setting": setting, "seed": str(seed), "csv": copy.as_posix()}
    write_index([r for r in read_index(index) if r["csv"] != row["csv"]] + [row], index)
    return row


def write_index(rows: list[dict[str, str]], index: Path = INDEX) -> None:
    with index.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["terrain", "method", "setting", "seed", "csv"])
        writer.writeheader()
        writer.writerows(rows)


def _num(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or np.isnan(value) else f"{value:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--terrain", default="plane")
    parser.add_argument("--rows", nargs="*", default=None, help="METHOD:SETTING to show (default: all)")
    parser.add_argument("--window", type=int, default=20)
    parser.add_argument("--budget", type=float, default=None,
                        help="env steps each run is cut at (default: the expert's default runs' budget)")  # fmt: skip
    parser.add_argument("--at", type=int, nargs="*", default=[], help="also the mean of the 10 iterations ending here")
    parser.add_argument("--markdown", action="store_true", help="a Markdown table instead of JSON")
    parser.add_argument("--fig6", type=Path, default=None)
    parser.add_argument("--pairs", nargs="*", default=[], help="METHOD:WITH_PD_SETTING:WITHOUT_PD_SETTING")
    parser.add_argument("--add", type=Path, nargs="*", default=[], help="run folders to copy into the index")
    parser.add_argument("--setting", default="default", help="the setting name of the --add runs")
    args = parser.parse_args()
    if args.add:
        for run in args.add:
            print(json.dumps(add_run(run, args.setting)))
        return
    groups = grouped(read_index(), args.terrain)
    budget = args.budget or max((m["env_steps"][-1] for m in groups.get(("expert", "default"), [])), default=None)
    if budget:  # equal env steps: a run resumed past the budget is compared at it
        groups = {key: [cut_at(m, budget) for m in runs] for key, runs in groups.items()}
    keys = [tuple(r.split(":", 1)) for r in args.rows] if args.rows else sorted(groups)
    table = {
        f"{m}:{s}": summarise(groups[(m, s)], args.terrain, args.window, at=tuple(args.at))
        for m, s in keys
        if (m, s) in groups
    }
    expert = table.get("expert:default", {}).get("tracking")
    for row in table.values():
        row["ratio_to_expert"] = row["tracking"] / expert if expert else float("nan")
    print(markdown(table, args.at) if args.markdown else json.dumps(table, indent=1))
    if args.fig6:
        plot_fig6(groups, args.terrain, args.pairs, args.fig6)
        print(f"written to {args.fig6}")


if __name__ == "__main__":
    main()
