"""Preference labeling throughput: the LLM path against the loopback server, and the offline rule teacher.

    python benchmarks/bench_labeling.py                 # 500 pairs x 3 objectives x K = 3
    python benchmarks/bench_labeling.py --delay 0.2     # the loopback server waits 0.2 s per reply

LLM path: the real openai client, the labeler's thread pool at the default concurrency, SQLite writes, against
a loopback OpenAI-compatible server in this process that answers from the rule teacher (so client and server
share the CPU). Rule teacher: its vectorised decision on 100,000 pairs per objective, and the same labeling run
through the labeler's direct path (the rule teacher computes its answers: no prompts, reply text or cache; K
calls per batch of up to DIRECT_BATCH pairs, votes stored as for the LLM path), each into a fresh store, the median
of ``--repeats`` runs after an untimed one (a core that was idle runs the first ones at about half speed on these
machines). ``cpu_s`` is the process's CPU time for the run, a steadier figure than the wall time on a shared
machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from mapl.dev.loopback import LoopbackLLM
from mapl.objectives.prompts import PairBatch, build_queries
from mapl.objectives.spec import load_objectives
from mapl.sim.features import FEATURES
from mapl.store.label_store import LabelStore
from mapl.teachers.labeler import Labeler, LabelSettings
from mapl.teachers.llm import LLMConfig, LLMTeacher
from mapl.teachers.rule_teacher import RuleTeacher
from mapl.trajectories.recorder import META_FIELDS, TrajectoryBatch


def synthetic(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for name, f in FEATURES.items():
        shape = (n, 6, f.width)
        out[name] = (rng.integers(0, 2, shape) if f.integral else rng.normal(0.3, 0.3, shape)).astype(np.float32)
    return out


def filled_store(path: Path, trajectories: int, pairs: int) -> tuple[LabelStore, np.ndarray]:
    store = LabelStore.open(path)
    meta = {k: np.zeros(trajectories, d) for k, d in META_FIELDS.items()}
    store.add_trajectories(TrajectoryBatch(np.arange(trajectories), synthetic(trajectories, 0), meta, 60))
    rng = np.random.default_rng(1)
    a = rng.integers(0, trajectories, pairs)
    b = (a + rng.integers(1, trajectories, pairs)) % trajectories
    return store, store.add_pairs(a, b)


def timed_label(store, teacher, queries, pair_ids, votes):
    start, cpu = time.perf_counter(), time.process_time()
    summary = Labeler(store, teacher, queries, LabelSettings(votes=votes)).label(pair_ids)
    return time.perf_counter() - start, time.process_time() - cpu, summary


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pairs", type=int, default=500)
    p.add_argument("--votes", type=int, default=3)
    p.add_argument("--delay", type=float, default=0.0, help="loopback seconds per reply (model latency)")
    p.add_argument("--decide-pairs", type=int, default=100_000)
    p.add_argument("--repeats", type=int, default=5, help="timed rule-labeler runs (median), after one untimed")
    args = p.parse_args()
    objectives = load_objectives()
    queries = build_queries("momq", objectives)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        store, pair_ids = filled_store(Path(tmp) / "llm.sqlite", 1000, args.pairs)
        with LoopbackLLM(delay=args.delay) as server:
            config = LLMConfig(model="loopback", base_url=server.base_url, timeout=30)
            wall, _, s = timed_label(store, LLMTeacher(config, api_key="bench"), queries, pair_ids, args.votes)
        assert s.batches_done == s.batches, s.lines()
        results["llm_loopback"] = {
            "pairs": args.pairs,
            "objectives": len(queries),
            "votes": args.votes,
            "concurrency": config.concurrency,
            "server_delay_s": args.delay,
            "requests": s.requests,
            "wall_s": round(wall, 2),
            "requests_per_s": round(s.requests / wall, 1),
            "pair_labels_per_s": round(args.pairs * len(queries) / wall, 1),
            "prompt_tokens_per_request": round(s.teacher["prompt_tokens"] / s.requests),
        }
        store.close()

        walls, cpus = [], []
        for rep in range(1 + args.repeats):  # the first, untimed, warms the core and the code paths up
            store, pair_ids = filled_store(Path(tmp) / f"rule{rep}.sqlite", 1000, args.pairs)
            wall, cpu, s = timed_label(store, RuleTeacher(), queries, pair_ids, args.votes)
            store.close()
            assert s.batches_done == s.batches and s.labels_written == args.pairs * len(queries), s.lines()
            if rep:
                walls.append(wall)
                cpus.append(cpu)
        labels = args.pairs * len(queries)
        results["rule_labeler"] = {
            "requests": s.requests,
            "repeats": args.repeats,
            "wall_s": round(float(np.median(walls)), 4),
            "cpu_s": round(float(np.median(cpus)), 4),
            "pair_labels_per_s": round(labels / float(np.median(walls)), 1),
            "pair_labels_per_s_each": sorted(round(labels / w) for w in walls),
        }

    n = args.decide_pairs
    ids = np.arange(n)
    batch = PairBatch(ids, ids, ids + n, synthetic(n, 2), synthetic(n, 3), 60)
    teacher = RuleTeacher()
    start = time.perf_counter()
    for q in queries:
        teacher.decide(q, batch)
    wall = time.perf_counter() - start
    results["rule_decide"] = {
        "pairs": n,
        "objectives": len(queries),
        "pair_labels_per_s": round(n * len(queries) / wall),
    }
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
