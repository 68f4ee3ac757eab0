"""Scorer optimizer steps with each batch split over threads (data parallel within one process).

A batch's pairs are cut into one shard per thread. Each thread runs its shard's forward and backward pass on one
torch thread, into a gradient of its own, on a replica of the model whose parameters are the model's own memory.
Then every thread sums one slice of the flat parameter vector's gradients and takes Adam's step on that slice.
Two waits a step, where intra-op threads wait at every one of a step's hundred small ops: on two cores a round
in float32 trains about 1.4x faster this way, where two intra-op threads were slower than one
(docs/benchmarks.md, "Scorer rounds on both cores"). The shards share the batch's dropout masks, so a step
computes what one pass over the batch computes, to float rounding (the gradients' sums run in another order).
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import torch
from torch import nn

from mapl.scoring.model import BatchMasks, PreferenceScorer

# (scores0, scores1, targets, pairs=labelled pairs of the whole batch) -> the shard's part of the batch's loss
ShardLoss = Callable[..., torch.Tensor]
ALIGN = 64  # elements: each thread's slice of the flat parameters starts on a cache line


class ShardedSteps:
    """Adam steps of ``model``, whose parameters are views into ``whole`` (``flat_parameters``), over ``shards``
    threads; one shard is the caller's plain single-threaded step."""

    def __init__(self, model: PreferenceScorer, whole: nn.Parameter, shards: int, loss: ShardLoss, **adam) -> None:
        if shards > 1 and model.position is not None:
            raise ValueError("only the lone-token scorer (context 'state') trains in shards")
        self.model, self.loss, self.shards = model, loss, shards
        self.replicas = [model] + [_replica(model) for _ in range(shards - 1)]
        self.grads = [whole.grad] + [torch.zeros_like(whole) for _ in range(shards - 1)]
        for replica, grad in zip(self.replicas[1:], self.grads[1:], strict=True):
            _point_into(replica, model, grad)
        n = whole.numel()
        cuts = [min(n, (n * j // shards + ALIGN - 1) // ALIGN * ALIGN) for j in range(shards)] + [n]
        self.slices = [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
        self.optimizers = []
        for part in self.slices:
            param = nn.Parameter(whole.data[part])  # a view: Adam's step writes the model's weights
            param.grad = whole.grad[part]
            self.optimizers.append(torch.optim.Adam([param], fused=True, **adam))
        self._barrier = threading.Barrier(shards)
        self._pool = None
        if shards > 1:
            self._pool = ThreadPoolExecutor(shards - 1, initializer=torch.set_num_threads, initargs=(1,))

    def set_lr(self, lr: float) -> None:
        for opt in self.optimizers:
            for group in opt.param_groups:
                group["lr"] = lr

    def step(self, states: torch.Tensor, targets: torch.Tensor, bf16: bool = False) -> float:
        """One optimizer step on the pairs ``states`` (B, 2, M, D) with targets (B, K); the batch's loss."""
        b, _, m, _ = states.shape
        for replica in self.replicas[1:]:
            if replica.training != self.model.training:
                replica.train(self.model.training)
        pairs = (~torch.isnan(targets)).any(dim=1).sum().clamp(min=1)
        masks = self.model.batch_dropout(b * 2 * m)
        bounds = [b * j // self.shards for j in range(self.shards + 1)]
        work = (states, targets, pairs, masks, bounds, bf16)
        futures = [self._pool.submit(self._shard, j, *work) for j in range(1, self.shards)] if self._pool else []
        try:
            loss = self._shard(0, *work)
        except threading.BrokenBarrierError:
            for future in futures:  # the shard whose own error broke the barrier (the others saw it broken)
                error = future.exception()
                if error is not None and not isinstance(error, threading.BrokenBarrierError):
                    raise error from None
            raise
        return loss + sum(future.result() for future in futures)

    def _shard(self, j: int, states, targets, pairs, masks: BatchMasks | None, bounds: list[int], bf16: bool) -> float:
        start, stop = bounds[j], bounds[j + 1]
        try:
            self.grads[j].zero_()
            value = 0.0
            if stop > start:
                s = states[start:stop]
                n, _, m, d = s.shape
                rows = masks.shard(start * 2 * m, stop * 2 * m) if masks is not None else None
                with torch.autocast(s.device.type, torch.bfloat16, enabled=bf16):
                    scores = self.replicas[j](s.reshape(n * 2, m, d), rows).float().reshape(n, 2, m, -1)
                loss = self.loss(scores[:, 0], scores[:, 1], targets[start:stop], pairs=pairs)
                loss.backward()
                value = float(loss.detach())
            self._barrier.wait()
        except BaseException:
            self._barrier.abort()  # nobody waits for a shard that will not come
            raise
        part = self.slices[j]
        for grad in self.grads[1:]:
            self.grads[0][part] += grad[part]
        self.optimizers[j].step()
        return value

    def close(self) -> None:
        if self._pool is not None:
            self._barrier.abort()
            self._pool.shutdown(wait=True)


@contextmanager
def sharded_steps(
    model: PreferenceScorer, whole: nn.Parameter, shards: int, loss: ShardLoss, **adam
) -> Iterator[ShardedSteps]:
    """``ShardedSteps`` whose threads end on leaving."""
    steps = ShardedSteps(model, whole, shards, loss, **adam)
    try:
        yield steps
    finally:
        steps.close()


def _replica(model: PreferenceScorer) -> PreferenceScorer:
    cache, model._folded_cache = model._folded_cache, None
    try:
        replica = copy.deepcopy(model)
    finally:
        model._folded_cache = cache
    return replica.train()


def _point_into(replica: nn.Module, model: nn.Module, grad: torch.Tensor) -> None:
    """``replica``'s parameters become ``model``'s memory, their gradients views into ``grad`` (laid out alike)."""
    offset = 0
    params = [p for p in model.parameters() if p.requires_grad]
    mine = [p for p in replica.parameters() if p.requires_grad]
    for p, q in zip(params, mine, strict=True):
        q.data = p.data
        q.grad = grad[offset : offset + p.numel()].view_as(p)
        offset += p.numel()
