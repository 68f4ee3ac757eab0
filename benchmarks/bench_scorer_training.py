"""Scorer training time: 500 labelled pairs, 80 epochs, batch 32 (the paper's settings), on this CPU.

    python benchmarks/bench_scorer_training.py               # paper-size scorer (256 / 512)
    python benchmarks/bench_scorer_training.py --cpu-preset  # the CPU preset's (128 / 256)
    python benchmarks/bench_scorer_training.py --threads 2   # threads while training, one shard each (default 1)
    python benchmarks/bench_scorer_training.py --busy        # beside a CPU-bound process (a busy loop)
    python benchmarks/bench_scorer_training.py --cpu-preset --inputs prompt --pairs 1000   # a MAPL round's default
    python benchmarks/bench_scorer_training.py --precision bf16  # matrix products in bfloat16 (autocast)

Pairs are synthetic (random state features with a known preference rule); the cost does not depend on it.
"""

from __future__ import annotations

# isort: off
import mapl.sim  # noqa: F401  (first: the passive OpenMP wait `mapl` runs with is read when torch loads)

# isort: on
import argparse
import json
import multiprocessing
import time

import numpy as np

from mapl.config.methods import MaplConfig
from mapl.methods.mapl import head_inputs, queries_of
from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.scoring.train import PRECISIONS, PairData, ScorerTrainConfig, train_scorer
from mapl.sim.features import STATE_DIM


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=500)
    parser.add_argument("--epochs", type=int, default=80)
    parser.add_argument("--cpu-preset", action="store_true")
    parser.add_argument("--threads", type=int, default=1, help="threads, one shard of each batch each (0: torch's)")
    parser.add_argument("--busy", action="store_true", help="run beside another CPU-bound process")
    parser.add_argument("--inputs", choices=("all", "prompt"), default="all", help="mapl.scorer_inputs")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help="mapl.scorer_train.precision")
    args = parser.parse_args()
    burner = multiprocessing.Process(target=_spin, daemon=True) if args.busy else None
    if burner is not None:
        burner.start()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(args.pairs, 2, 6, STATE_DIM)).astype(np.float32)
    f = -np.abs(x[..., 0]).sum(-1)
    y = np.repeat((f[:, 1] > f[:, 0]).astype(np.float32)[:, None], 3, axis=1)
    arch = {"embed_dim": 128, "ff_dim": 256} if args.cpu_preset else {}
    if args.inputs == "prompt":
        arch["head_inputs"] = head_inputs(queries_of(MaplConfig()))
    model = PreferenceScorer(ScorerConfig(input_dim=STATE_DIM, **arch))
    start = time.perf_counter()
    result = train_scorer(
        model, PairData(x, y), ScorerTrainConfig(epochs=args.epochs, threads=args.threads, precision=args.precision)
    )
    elapsed = time.perf_counter() - start
    if burner is not None:
        burner.terminate()
    print(
        json.dumps(
            {
                "pairs": args.pairs,
                "epochs": args.epochs,
                "scorer": "cpu preset" if args.cpu_preset else "paper",
                "inputs": args.inputs,
                "precision": args.precision,
                "seconds": round(elapsed, 1),
                "threads": ScorerTrainConfig(threads=args.threads).shards(),
                "beside_a_busy_process": args.busy,
                "held_out_accuracy": result["val_accuracy"],
            }
        )
    )


def _spin() -> None:
    while True:
        pass


if __name__ == "__main__":
    main()
