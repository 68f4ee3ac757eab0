"""Keep a sweep's results in the repository: what `mapl report` reads of each run, without checkpoints or stores.

    python benchmarks/archive_sweep.py runs/cpu --to docs/results/cpu            # every run with metrics
    python benchmarks/archive_sweep.py runs/cpu --to docs/results/cpu --only obstacles/
    mapl report docs/results/cpu --out docs/report-cpu                            # the report, from the archive

Run folders live outside git and a machine does not outlast a session, so a grid trained over several sessions is
gathered here: per run its config.yaml, metrics.csv, eval.json, summary.json and rounds.jsonl (a few kB), under
the run's id, and the runs' entries merged into the archive's sweep.json. Each archived run is also listed in
docs/results/index.csv (setting ``default``, or the run's variant name, with ``-partial`` while it is short of the
grid's iterations), replacing an older row of the same terrain, method, seed and setting.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
from pathlib import Path

from results_index import INDEX, ROOT, read_index, write_index

from mapl.sweep.runner import completed_iterations

KEPT = ("config.yaml", "metrics.csv", "eval.json", "summary.json", "rounds.jsonl")
SWEEP_FILE = "sweep.json"


def archive(runs_dir: Path, to: Path, only: str = "") -> list[dict[str, str]]:
    """Copy the kept files of every run of ``runs_dir``'s sweep (whose id contains ``only``); returns index rows."""
    manifest = json.loads((runs_dir / SWEEP_FILE).read_text())
    target = to / SWEEP_FILE
    kept = json.loads(target.read_text()) if target.is_file() else {k: v for k, v in manifest.items() if k != "runs"}
    entries = {e["run_id"]: e for e in kept.get("runs", [])}
    rows = []
    for entry in manifest["runs"]:
        run_id = entry["run_id"]
        source = runs_dir / run_id
        if run_id.startswith("job:") or only not in run_id or not (source / "metrics.csv").is_file():
            continue
        (to / run_id).mkdir(parents=True, exist_ok=True)
        for name in KEPT:
            if (source / name).is_file():
                shutil.copyfile(source / name, to / run_id / name)
        entries[run_id] = entry
        done = completed_iterations(source)
        setting = entry.get("variant") or "default"  # a variant's runs are not the method's defaults
        setting += "" if done >= int(entry["iterations"]) else "-partial"
        csv_path = (to / run_id / "metrics.csv").resolve()
        csv_path = csv_path.relative_to(ROOT).as_posix() if csv_path.is_relative_to(ROOT) else str(csv_path)
        rows.append({"terrain": entry["terrain"], "method": entry["method"], "setting": setting,
                     "seed": str(entry["seed"]), "csv": csv_path})  # fmt: skip
    kept["runs"] = sorted(entries.values(), key=lambda e: e["run_id"])
    kept["command"] = whole_grid(manifest.get("command", ""))
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(kept, indent=1) + "\n")
    return rows


def whole_grid(command: str) -> str:
    """The sweep command without its ``--only``: an archive gathers runs of several such calls of one grid."""
    words = shlex.split(command)
    if "--only" in words:
        at = words.index("--only")
        del words[at : at + 2]
    return shlex.join(words)


def update_index(rows: list[dict[str, str]], index: Path = INDEX) -> list[dict[str, str]]:
    """Add ``rows``; drop the rows they supersede (same terrain, method, seed and setting, ``-partial`` or not).
    Returns the dropped rows."""

    def key(row: dict[str, str]) -> tuple[str, ...]:
        return row["terrain"], row["method"], row["seed"], row["setting"].removesuffix("-partial")

    keys = {key(r) for r in rows}
    old = read_index(index)
    dropped = [r for r in old if key(r) in keys]
    write_index([r for r in old if r not in dropped] + rows, index)
    return dropped


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs_dir", type=Path, help="a sweep's runs folder (holds sweep.json)")
    parser.add_argument("--to", type=Path, required=True, help="the archive folder, e.g. docs/results/cpu")
    parser.add_argument("--only", default="", help="only runs whose id contains this text")
    parser.add_argument("--no-index", action="store_true", help="do not touch docs/results/index.csv")
    args = parser.parse_args()
    rows = archive(args.runs_dir, args.to, args.only)
    for row in rows:
        print("archived", json.dumps(row))
    if not args.no_index:
        for row in update_index(rows):
            print("index row replaced", json.dumps(row))


if __name__ == "__main__":
    main()
