"""A round's scorer fit in the background worker (``mapl.round_lag``) gives what the same fit gives in place."""

from __future__ import annotations

import copy

import numpy as np
import torch

from mapl.methods.round_fit import BackgroundFits, FitJob, fit
from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.scoring.train import ScorerTrainConfig, train_scorer
from mapl.sim.features import STATE_DIM

from .test_scoring import SMALL, synthetic_pairs


def fine_tune_job() -> FitJob:
    """A fine-tune of a trained scorer on new pairs, as a MAPL round after the first builds it."""
    rng = np.random.default_rng(5)
    first, new = synthetic_pairs(300, rng), synthetic_pairs(300, rng)
    torch.manual_seed(0)
    old = PreferenceScorer(ScorerConfig(objectives=["a", "b"], **SMALL))
    cfg = ScorerTrainConfig(epochs=3, batch_size=32, lr_schedule=[(2e-3, 3)], seed=1)
    train_scorer(old, first, cfg)
    old.normalise_heads(torch.as_tensor(first.states.reshape(-1, STATE_DIM)))
    states = new.states.reshape(-1, STATE_DIM)
    return FitJob(copy.deepcopy(old), old, new, states, cfg, True, np.array([0.7, 0.3]), True)


def same_fit(a: tuple, b: tuple) -> None:
    (scorer_a, result_a), (scorer_b, result_b) = a, b
    for name, tensor in scorer_a.state_dict().items():
        assert torch.equal(tensor, scorer_b.state_dict()[name]), name
    timing = {"train_seconds", "in_background"}
    assert {k: v for k, v in result_a.items() if k not in timing} == {
        k: v for k, v in result_b.items() if k not in timing
    }


def test_a_background_fit_gives_the_bits_of_the_same_fit_in_place():
    job = fine_tune_job()
    here = fit(copy.deepcopy(job))
    fits = BackgroundFits(nice=0)  # not the lowest priority: the test must not wait for idle cores
    try:
        fits.submit(job)
        there = fits.take(timeout=120)
    finally:
        fits.close()
    assert there[1]["in_background"] is True
    same_fit(here, there)
    assert there[1]["fine_tuned"] and 0.0 < there[1]["swap_sigma_change"]
    assert not torch.equal(there[0].state_dict()["embed.weight"], job.old.state_dict()["embed.weight"])


def test_a_fit_the_worker_has_not_finished_is_done_in_place_with_the_same_result():
    job = fine_tune_job()
    here = fit(copy.deepcopy(job))
    fits = BackgroundFits()
    fits.submit(job)  # taken at once: the worker is still importing torch
    taken = fits.take()
    assert taken[1]["in_background"] is False and fits._worker is None
    same_fit(here, taken)
