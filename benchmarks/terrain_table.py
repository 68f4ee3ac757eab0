"""Method x terrain: the shipped defaults on the four terrains, from docs/results/index.csv and the evaluations
archived beside the metrics copies (``mapl eval``'s eval.json, where the run has one).

    python benchmarks/terrain_table.py                                   # expert:default and mapl:default
    python benchmarks/terrain_table.py --rows expert:default mapl:default lapp:default

Per cell: last ``--window`` iterations' linear tracking (difficulty-weighted off the plane), mean +- standard
error over seeds, at equal env steps (each run cut at the expert's budget), its ratio to the expert's, the seeds,
the mean terrain level and falls per robot-minute over the same iterations, and from the evaluations the
forward-velocity error over the commands and the share of robots that do not fall in 20 s at each fixed level.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from results_index import ROOT, _num, cut_at, read_csv, read_index, summarise

TERRAINS = ("plane", "waves", "stairs", "obstacles")


def cell(rows: list[dict[str, str]], window: int, budget: float | None) -> dict | None:
    """The runs of ``rows`` (one terrain, one method:setting) summarised; None without runs."""
    if not rows:
        return None
    terrain = rows[0]["terrain"]
    runs = [read_csv(ROOT / r["csv"]) for r in rows]
    if budget:
        runs = [cut_at(m, budget) for m in runs]
    summary = summarise(runs, terrain, window)
    evals = [json.loads(p.read_text()) for r in rows if (p := (ROOT / r["csv"]).parent / "eval.json").is_file()]
    out = {
        **{key: summary[key] for key in ("seeds", "env_steps", "tracking")},
        "se": summary["tracking_se"],
        "level": _mean_last(runs, "terrain_level", window),
        "falls_per_min": _mean_last(runs, "falls_per_min", window),
        "evaluated": len(evals),
    }
    if evals:
        errors = [np.mean([v["abs_error_mean"] for v in e["velocity_error"]]) for e in evals]
        out["fwd_vel_error"] = float(np.mean(errors))
        levels = {}
        for e in evals:
            for entry in e.get("levels") or []:
                levels.setdefault(entry["level"], []).append(entry["success"])
        out["no_fall"] = {level: float(np.mean(v)) for level, v in sorted(levels.items())}
    return out


def _mean_last(runs: list[dict[str, np.ndarray]], key: str, window: int) -> float:
    values = [np.nanmean(m[key][-window:]) for m in runs if key in m and not np.isnan(m[key][-window:]).all()]
    return float(np.mean(values)) if values else float("nan")


def table(names: list[str], window: int) -> dict[str, dict[str, dict | None]]:
    """``{terrain: {method:setting: cell}}`` with each cell's ratio to the expert's default on that terrain."""
    index = read_index()
    out = {}
    for terrain in TERRAINS:
        rows = {name: _rows(index, terrain, name) for name in names}
        expert = _rows(index, terrain, "expert:default")
        budget = max((read_csv(ROOT / r["csv"])["env_steps"][-1] for r in expert), default=None)
        cells = {name: cell(r, window, budget) for name, r in rows.items()}
        reference = cells["expert:default"] if "expert:default" in cells else cell(expert, window, budget)
        for c in cells.values():
            if c is not None:
                full = reference is not None and c["env_steps"] >= reference["env_steps"]
                c["x_expert"] = c["tracking"] / reference["tracking"] if full else float("nan")
        out[terrain] = cells
    return out


def _rows(index: list[dict[str, str]], terrain: str, name: str) -> list[dict[str, str]]:
    method, setting = name.split(":", 1)
    seen, rows = set(), []
    for r in index:
        if (r["terrain"], r["method"], r["setting"]) == (terrain, method, setting) and r["seed"] not in seen:
            seen.add(r["seed"])
            rows.append(r)
    return rows


def markdown(result: dict[str, dict[str, dict | None]]) -> str:
    head = ["terrain", "method:setting", "seeds", "env steps", "tracking, last 20 (mean +- s.e.)", "x expert",
            "level", "falls / robot-min", "fwd-vel error (m/s)", "no fall 20 s at levels"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for terrain, cells in result.items():
        for name, c in cells.items():
            if c is None:
                lines.append(f"| {terrain} | {name} | 0 | | not run | | | | | |")
                continue
            track = f"{c['tracking']:.3f}" + (f" +- {c['se']:.3f}" if c["seeds"] > 1 else "")
            levels = " / ".join(f"{k}: {v:.0%}" for k, v in c.get("no_fall", {}).items()) or "-"
            error = _num(c.get("fwd_vel_error"), 3)
            if 0 < c["evaluated"] < c["seeds"]:
                error += f" ({c['evaluated']} of {c['seeds']} evaluated)"
            level = "-" if terrain == "plane" else _num(c["level"], 2)
            cells_ = [terrain, name, str(c["seeds"]), f"{c['env_steps'] / 1e6:.1f} M", track, _num(c["x_expert"], 2),
                      level, _num(c["falls_per_min"], 1), error, levels]  # fmt: skip
            lines.append("| " + " | ".join(cells_) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", nargs="*", default=["expert:default", "mapl:default"], help="METHOD:SETTING")
    parser.add_argument("--window", type=int, default=20)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = table(args.rows, args.window)
    print(json.dumps(result, indent=1) if args.json else markdown(result))


if __name__ == "__main__":
    main()
