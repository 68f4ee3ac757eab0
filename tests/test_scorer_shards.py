"""Scorer training with each batch split over threads (scoring/shards.py)."""

from __future__ import annotations

import copy
import threading

import numpy as np
import pytest
import torch

from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.scoring.shards import sharded_steps
from mapl.scoring.train import ScorerTrainConfig, bradley_terry_loss, flat_parameters

SMALL = {"embed_dim": 32, "num_heads": 2, "ff_dim": 64, "objectives": ["a", "b", "c"]}
INPUTS = [[0, 1, 19], [13, 2], [4, 5, 6, 7]]


def one_step(model: PreferenceScorer, shards: int, states, targets, bf16: bool = False):
    """The loss and summed gradient of one step from ``model``'s weights, torch's generator seeded alike."""
    m = copy.deepcopy(model).train()
    torch.manual_seed(7)  # the dropout masks' seed
    with flat_parameters(m) as whole, sharded_steps(m, whole, shards, bradley_terry_loss, lr=0.0) as run:
        value = run.step(states, targets, bf16)
        return value, whole.grad.clone()


@pytest.mark.parametrize("inputs", [None, INPUTS])
@pytest.mark.parametrize("pairs", [7, 1])
def test_shards_compute_the_one_thread_step_with_the_same_dropout(inputs, pairs):
    torch.manual_seed(0)
    model = PreferenceScorer(ScorerConfig(head_inputs=inputs, **SMALL))
    rng = np.random.default_rng(0)
    states = torch.as_tensor(rng.normal(size=(pairs, 2, 5, model.cfg.input_dim)).astype(np.float32))
    targets = torch.as_tensor(rng.integers(0, 2, size=(pairs, 3)).astype(np.float32))
    targets[0, 1] = float("nan")  # a head without a label: the shards still average over the batch's pairs
    loss1, grad1 = one_step(model, 1, states, targets)
    assert grad1.abs().max() > 0
    for shards in (2, 3):  # 7 pairs: shards of 2, 2 and 3; one pair: empty shards
        loss, grad = one_step(model, shards, states, targets)
        assert loss == pytest.approx(loss1, rel=1e-5)
        torch.testing.assert_close(grad, grad1, rtol=1e-4, atol=1e-6)
    # without dropout, the same: the masks are what the shards share
    quiet = copy.deepcopy(model)
    quiet.cfg = ScorerConfig(**{**quiet.cfg.__dict__, "dropout": 0.0})
    loss0, _ = one_step(quiet, 1, states, targets)
    assert abs(loss0 - loss1) > 1e-4  # dropout was on in the steps above


def test_shards_under_bf16_autocast_follow_the_one_thread_step():
    torch.manual_seed(0)
    model = PreferenceScorer(ScorerConfig(**SMALL))
    rng = np.random.default_rng(1)
    states = torch.as_tensor(rng.normal(size=(8, 2, 5, model.cfg.input_dim)).astype(np.float32))
    targets = torch.as_tensor(rng.integers(0, 2, size=(8, 3)).astype(np.float32))
    loss32, grad32 = one_step(model, 1, states, targets)
    loss1, grad1 = one_step(model, 1, states, targets, bf16=True)
    loss2, grad2 = one_step(model, 2, states, targets, bf16=True)
    assert loss1 != loss32  # the products ran in bfloat16 on the shards' threads too
    assert loss2 == pytest.approx(loss1, rel=1e-3)
    torch.testing.assert_close(grad2, grad1, rtol=0.05, atol=1e-3)


def test_one_shard_is_the_plain_forward_and_backward_pass_bit_for_bit():
    torch.manual_seed(0)
    model = PreferenceScorer(ScorerConfig(head_inputs=INPUTS, **SMALL))
    rng = np.random.default_rng(2)
    states = torch.as_tensor(rng.normal(size=(6, 2, 5, model.cfg.input_dim)).astype(np.float32))
    targets = torch.as_tensor(rng.integers(0, 2, size=(6, 3)).astype(np.float32))
    loss, grad = one_step(model, 1, states, targets)
    plain = copy.deepcopy(model).train()
    torch.manual_seed(7)
    scores = plain(states.reshape(12, 5, -1)).reshape(6, 2, 5, -1)
    expected = bradley_terry_loss(scores[:, 0], scores[:, 1], targets)
    expected.backward()
    assert loss == float(expected.detach())
    assert torch.equal(grad, torch.cat([p.grad.reshape(-1) for p in plain.parameters() if p.requires_grad]))


@pytest.mark.parametrize("failing", [0, 2])
def test_a_shard_that_fails_stops_the_step_with_its_own_error_and_no_thread_is_left_waiting(failing):
    model = PreferenceScorer(ScorerConfig(**SMALL)).train()
    states = torch.zeros(6, 2, 3, model.cfg.input_dim)
    targets = torch.ones(6, 3)
    before = threading.active_count()
    raised: list[BaseException] = []

    def train() -> None:
        with flat_parameters(model) as whole:
            try:
                with sharded_steps(model, whole, 3, bradley_terry_loss, lr=1e-3) as run:

                    def fail(*args, **kwargs):
                        raise RuntimeError(f"out of memory in shard {failing}")

                    run.replicas[failing].forward = fail
                    run.step(states, targets)
            except BaseException as exc:  # noqa: BLE001 (the test looks at it)
                raised.append(exc)

    watched = threading.Thread(target=train, daemon=True)  # a hang fails the test instead of stalling the suite
    watched.start()
    watched.join(timeout=60)
    assert not watched.is_alive(), "a shard's thread was left waiting"
    assert len(raised) == 1 and isinstance(raised[0], RuntimeError), raised
    assert str(raised[0]) == f"out of memory in shard {failing}"
    assert threading.active_count() == before  # the shards' threads ended with the steps


def test_a_fit_takes_one_thread_per_torch_thread_with_at_least_16_pairs_a_shard():
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert ScorerTrainConfig().shards() == 1  # the default: one thread
        assert ScorerTrainConfig(threads=0).shards() == 2
        assert ScorerTrainConfig(threads=0, batch_size=16).shards() == 1
        torch.set_num_threads(1)
        assert ScorerTrainConfig(threads=0).shards() == 1
        assert ScorerTrainConfig(threads=3).shards() == 3
    finally:
        torch.set_num_threads(before)
