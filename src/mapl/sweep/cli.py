"""``mapl sweep GRID.yaml``: run an experiment grid, skipping finished runs and resuming interrupted ones."""

from __future__ import annotations

import argparse
import os
import shlex
from pathlib import Path

from mapl.arg_types import positive_int
from mapl.help_format import DefaultsHelpFormatter


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="run a grid of method x terrain x seed x ablation (locally or on Ray); resumable",
        description=(
            "Run every training (then evaluation) of a grid file in its own run folder under the grid's runs_dir. "
            "Finished runs are skipped and interrupted ones resumed, so the same command continues a stopped "
            "sweep. Shipped grids: 'smoke' (every method and figure, tiny, for a laptop), 'cpu' (the main result "
            "on four terrains at CPU scale, about 40 min per 400 iterations on 2 cores) and 'paper' (the paper's "
            "full grid, sized for GPUs or a cluster). Then: mapl report RUNS_DIR."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("grid", help="grid YAML file, or the name of a shipped grid (smoke, cpu, paper)")
    p.add_argument("--runs-dir", type=Path, default=None, help="output folder (default: the grid's runs_dir)")
    p.add_argument("--threads", type=positive_int, default=1, help="CPU threads per run")
    p.add_argument("--jobs", type=positive_int, default=None, help="runs at a time locally (default: cores / threads)")
    p.add_argument(
        "--ray-address",
        default=None,
        help="run as Ray tasks: 'local' starts a Ray instance here, 'auto' or ray://HOST:PORT joins a cluster "
        "(run folders must be on a shared filesystem)",
    )
    p.add_argument("--only", default=None, help="only runs whose id contains this text, e.g. plane/mapl")
    p.add_argument("--dry-run", action="store_true", help="list the runs and their state, run nothing")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_sweep)


def run_sweep(args: argparse.Namespace) -> int:
    from mapl.files import check_output_folder
    from mapl.sweep.grid import format_budgets, load_grid
    from mapl.sweep.runner import check_failures, run_grid, run_status

    grid = load_grid(args.grid, args.runs_dir)
    check_output_folder(grid.runs_dir, "--runs-dir")
    jobs = args.jobs or max(1, (os.cpu_count() or 1) // args.threads)
    runs = [r for r in grid.runs if args.only is None or args.only in r.run_id]
    states = [run_status(grid.runs_dir / r.run_id, r.iterations, grid.eval is not None) for r in runs]
    counts = {s: states.count(s) for s in ("done", "eval", "resume", "new")}
    budgets = format_budgets(r.iterations for r in runs) or 0
    print(f"grid {grid.name}: {len(runs)} runs in {grid.runs_dir} ({', '.join(f'{v} {k}' for k, v in counts.items())})"
          f"; {len(grid.jobs)} other jobs; {budgets} iterations per run")  # fmt: skip
    if args.dry_run:
        for run, state in zip(runs, states, strict=True):
            print(f"  {state:7s} {run.run_id:40s} {run.iterations:6d}  {' '.join(run.args)}")
        return 0
    where = f"Ray at {args.ray_address}" if args.ray_address else f"{jobs} local processes x {args.threads} threads"
    print(f"running on {where}")
    command = ["mapl", "sweep", args.grid, "--runs-dir", str(grid.runs_dir), "--threads", str(args.threads)]
    command += ["--ray-address", args.ray_address] if args.ray_address else []
    command += ["--only", args.only] if args.only else []
    results = run_grid(grid, jobs=jobs, threads=args.threads, ray_address=args.ray_address, only=args.only,
                       progress=not args.no_progress, command=shlex.join(command))  # fmt: skip
    check_failures(results)
    done = sum(r.get("status") == "done" for r in results)
    print(f"sweep finished: {done} ran, {len(results) - done} already done; next: mapl report {grid.runs_dir}")
    return 0
