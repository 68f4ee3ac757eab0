"""One scorer round's fit (train, set the heads' scale, measure the swap), in place or in a background process.

With ``mapl.round_lag`` N > 0 a round's fit runs in a spawned worker at the lowest CPU priority while PPO goes on
with the last scorer for N more iterations, in whatever CPU PPO leaves idle (on two cores that was about a third
until the learned reward got cheaper, and is now too little for a fit in 10 iterations: docs/benchmarks.md). The
worker gets plain weights and arrays, never the run's objects, and gives back weights, so the fit is the same
function of its inputs in either place (tests/test_round_fit.py compares the bits). The labelling before it runs in a
thread (``in_background``): a teacher's answers are awaited, not computed, so PPO trains through them too.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import torch

from mapl.errors import MaplError
from mapl.rewards.learned import head_scores
from mapl.scoring.model import PreferenceScorer, scorer_from, weights_of
from mapl.scoring.train import PairData, ScorerTrainConfig, torch_threads, train_scorer
from mapl.sim.features import STATE_DIM

T = TypeVar("T")


@dataclass
class FitJob:
    """Everything one fit reads: the scorer to train from, the one it replaces, the pairs and the buffer's states."""

    start: PreferenceScorer  # fresh, or a copy of the last scorer for a fine-tune
    old: PreferenceScorer | None  # the installed scorer, to measure how far sigma moves; None in the first round
    data: PairData
    states: np.ndarray  # (N, D): the states the policy visits, which set the heads' scale
    train_cfg: ScorerTrainConfig
    warm: bool
    lambdas: np.ndarray
    normalise: bool  # train_cfg.threads: resolved by the run, so the fit gives the same bits in either process


def fit(job: FitJob, progress: bool = False) -> tuple[PreferenceScorer, dict[str, Any]]:
    """Train ``job.start`` on the pairs and set its heads' scale; the trained scorer and the round's figures."""
    scorer = job.start
    with torch_threads(job.train_cfg.threads):
        started = time.perf_counter()
        result = train_scorer(scorer, job.data, job.train_cfg, progress=progress, warm=job.warm)
        train_seconds = time.perf_counter() - started
        reference = torch.as_tensor(job.states.reshape(-1, STATE_DIM))
        scorer.normalise_heads(reference)
        swap = swap_change(job.old, scorer, reference, job.lambdas, job.normalise) if job.old is not None else {}
    return scorer, {"val_accuracy": result["val_accuracy"], "final_loss": result["train_loss"][-1],
                    "num_train": result["num_train"], "num_val": result["num_val"], "train_seconds": train_seconds,
                    "epochs": job.train_cfg.epochs, "threads": job.train_cfg.threads, "fine_tuned": job.warm,
                    **swap}  # fmt: skip


def swap_change(old: PreferenceScorer, new: PreferenceScorer, states: torch.Tensor, lambdas: np.ndarray,
                normalise: bool) -> dict[str, float]:  # fmt: skip
    """How much sigma moves when ``new`` replaces ``old``, on the buffer's states: the correlation of the two and
    the RMS change in units of the old sigma's spread (the reward jump a critic must absorb)."""
    weights = torch.as_tensor(lambdas, dtype=torch.float32)
    with torch.inference_mode():
        before, after = ((head_scores(s, states, normalise) @ weights).numpy() for s in (old, new))
    spread = float(before.std()) or 1.0
    corr = float(np.corrcoef(before, after)[0, 1]) if before.std() > 0 and after.std() > 0 else float("nan")
    return {"swap_sigma_corr": corr, "swap_sigma_change": float(np.sqrt(np.mean((after - before) ** 2))) / spread}


def _serve(jobs, results, nice: int) -> None:
    """The worker's loop, at CPU priority ``nice`` (19, the lowest: PPO's threads always come first)."""
    os.nice(nice)
    torch.set_num_threads(1)
    while (job := jobs.get()) is not None:
        start, old = scorer_from(job.pop("start")), job.pop("old")
        try:
            scorer, result = fit(FitJob(start=start, old=scorer_from(old) if old else None, **job))
            results.put((weights_of(scorer), result))
        except Exception as exc:  # the round is then fitted in place, where the error reaches the user
            results.put((None, f"{type(exc).__name__}: {exc}"))


class BackgroundFits:
    """A spawned worker process that fits one round at a time while PPO goes on.

    ``take`` returns the worker's fit if it is done; if not (PPO kept the cores busy, or another process did), it
    stops the worker and fits in place, which gives the same scorer: the fit is a function of its job alone. So a
    lag changes when the cores do the work, never what a round gives, and at worst costs what an in-place round
    does (the background part ran on idle cores)."""

    def __init__(self, nice: int = 19) -> None:
        self.nice = nice
        self._worker = None
        self._jobs = self._results = None
        self._job: FitJob | None = None

    def start(self) -> None:
        """Start the worker (it takes a few seconds to import torch): before the first job, so it is ready for it."""
        if self._worker is None:  # spawned, not forked: a fork of a process running torch threads can deadlock
            ctx = multiprocessing.get_context("spawn")
            self._jobs, self._results = ctx.Queue(), ctx.Queue()
            self._worker = ctx.Process(target=_serve, args=(self._jobs, self._results, self.nice),
                                       daemon=True)  # fmt: skip
            with _sigint_blocked():  # inherited: not even a traceback while it imports torch
                self._worker.start()

    def submit(self, job: FitJob) -> None:
        self.start()
        self._job = job
        # a queue pickles and writes from its own thread: PPO does not wait for the worker to read
        old = weights_of(job.old) if job.old is not None else None
        self._jobs.put({**job.__dict__, "start": weights_of(job.start), "old": old})

    def take(self, timeout: float = 0.0) -> tuple[PreferenceScorer, dict[str, Any]]:
        """The submitted job's scorer and figures, from the worker if it is done within ``timeout`` seconds, else
        fitted here; ``result["in_background"]`` says which."""
        job, self._job = self._job, None
        if job is None:
            raise MaplError("no scorer fit was submitted")
        try:
            weights, result = self._results.get(timeout=timeout) if timeout > 0 else self._results.get_nowait()
        except queue.Empty:
            weights, result = None, None
        if weights is None:
            if isinstance(result, str):
                print(f"the background scorer fit failed ({result}); fitting in place")
            self.close()
            scorer, result = fit(job)
            return scorer, {**result, "in_background": False}
        return scorer_from(weights), {**result, "in_background": True}

    def close(self) -> None:
        if self._worker is not None:
            self._worker.kill()
            self._worker.join()
            for q in (self._jobs, self._results):
                q.cancel_join_thread()
                q.close()
            self._worker = self._jobs = self._results = None


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT held back in this thread (a Ctrl-C meanwhile is delivered after): a process started here keeps it
    blocked. Ctrl-C reaches the terminal's whole process group, and it is the run that decides how to stop."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def in_background(work: Callable[[], T], name: str) -> Future[T]:
    """``work()`` in a daemon thread, its result or exception in the future (``result()`` re-raises it here).

    Daemon: a run stopped mid-labelling exits without waiting for the rest of the round's requests (those in flight
    finish first: 4 s after Ctrl-C with replies of 3 s); what was labelled is in the store, and ``--resume`` redoes
    the round from there."""
    future: Future[T] = Future()

    def run() -> None:
        try:
            future.set_result(work())
        except BaseException as exc:  # handed to whoever waits for the round
            future.set_exception(exc)

    threading.Thread(target=run, name=name, daemon=True).start()
    return future
