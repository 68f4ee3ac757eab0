"""Seconds per PPO iteration, split into collection and update, optionally beside CPU-bound busy processes.

    python benchmarks/bench_ppo_iteration.py --iterations 6 --repeats 3
    python benchmarks/bench_ppo_iteration.py --busy 1        # beside one `while True: pass` process

Each repeat is a fresh ``mapl train --method expert`` run in a temporary folder (the interpreter running this
script, so ``PYTHONPATH`` picks the tree under test); the times are read from RSL-RL's ``train.log``. The
first iteration of each run is dropped (warm-up); the figure is the median over the rest of all repeats.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

TIMES = re.compile(r"Collection time:\s*([\d.]+)s.*?Learning time:\s*([\d.]+)s", re.S)


def run_once(terrain: str, iterations: int, extra: list[str]) -> list[tuple[float, float]]:
    """(collection, update) seconds of each iteration of one fresh training run."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-c", "import sys; from mapl.cli import main; sys.exit(main())", "train"]
        cmd += ["--method", "expert", "--terrain", terrain, "--iterations", str(iterations)]
        cmd += ["--out", str(out), "--no-progress", *extra]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        text = (out / "train.log").read_text()
    return [(float(c), float(u)) for c, u in TIMES.findall(text)]


def start_busy(count: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--terrain", default="plane")
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--busy", type=int, default=0, help="CPU-bound busy processes running beside the run")
    parser.add_argument("extra", nargs="*", help="more `mapl train` arguments (after --)")
    args = parser.parse_args()
    busy = start_busy(args.busy)
    try:
        rows = [t for _ in range(args.repeats) for t in run_once(args.terrain, args.iterations, args.extra)[1:]]
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    coll, upd = [c for c, _ in rows], [u for _, u in rows]
    total = [c + u for c, u in rows]
    result = {
        "terrain": args.terrain,
        "busy": args.busy,
        "iterations_measured": len(rows),
        "iteration_s": round(statistics.median(total), 3),
        "collection_s": round(statistics.median(coll), 3),
        "update_s": round(statistics.median(upd), 3),
        "iteration_s_range": [round(min(total), 3), round(max(total), 3)],
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
