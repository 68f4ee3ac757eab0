"""The scorer's policy-time pass (``score_states`` on one state per env, no autograd), this tree against another's.

    git worktree add /tmp/before 999e4f1     # the tree to compare against (here: before the folded scorer)
    python benchmarks/bench_scorer_inference.py --against /tmp/before/src/mapl/scoring/model.py

Both models get the same weights (per-head prompt inputs, as MAPL's default) and are timed in one process,
interleaved, on 1 and 2 torch threads, at the CPU preset's width and the paper's. Prints the 25th percentile and
the median in ms per call, and the largest difference between the two trees' scores. ``--precision bf16`` runs
both under bf16 autocast, as ``mapl.reward_precision=bf16`` does.
"""

from __future__ import annotations

# isort: off
import mapl.sim  # noqa: F401  (first: the passive OpenMP wait `mapl` runs with is read when torch loads)

# isort: on
import argparse
import contextlib
import importlib.util
import json
import sys
import time

import numpy as np
import torch

from mapl.config.methods import MaplConfig
from mapl.methods.mapl import head_inputs, queries_of
from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.sim.features import STATE_DIM

WIDTHS = {"cpu preset (128/256)": {"embed_dim": 128, "ff_dim": 256}, "paper (256/512)": {}}


def load_model_module(path: str):
    spec = importlib.util.spec_from_file_location("other_scorer_model", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def call_ms(model, states: torch.Tensor, calls: int) -> float:
    model.score_states(states)
    start = time.perf_counter()
    for _ in range(calls):
        model.score_states(states)
    return (time.perf_counter() - start) / calls * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--against", required=True, help="another tree's src/mapl/scoring/model.py")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    args = parser.parse_args()
    bf16 = args.precision == "bf16"
    other = load_model_module(args.against)
    states = torch.randn(args.num_envs, STATE_DIM, generator=torch.Generator().manual_seed(1))
    out = {"num_envs": args.num_envs, "precision": args.precision}
    for label, arch in WIDTHS.items():
        cfg = {"input_dim": STATE_DIM, "head_inputs": head_inputs(queries_of(MaplConfig())), **arch}
        this_model = PreferenceScorer(ScorerConfig(**cfg)).eval()
        other_model = other.PreferenceScorer(other.ScorerConfig(**cfg)).eval()
        other_model.load_state_dict(this_model.state_dict())
        for threads in (1, 2):
            torch.set_num_threads(threads)
            times = {"against": [], "this tree": []}
            autocast = torch.autocast("cpu", torch.bfloat16) if bf16 else contextlib.nullcontext()
            with torch.inference_mode(), autocast:
                diff = float((other_model.score_states(states) - this_model.score_states(states)).abs().max())
                for _ in range(args.repeats):
                    times["against"].append(call_ms(other_model, states, 5))
                    times["this tree"].append(call_ms(this_model, states, 5))
            out[f"{label}, {threads} thread(s)"] = {
                **{k: [round(float(np.percentile(v, q)), 1) for q in (25, 50)] for k, v in times.items()},
                "max_abs_diff": diff,
            }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
