"""Bradley-Terry training of the multi-head scorer on labelled trajectory pairs (paper Eq. 3-4).

For head k, the return of a trajectory is the sum of its per-state scores; P(tau1 > tau0) =
sigmoid(R1 - R0). The loss is the cross-entropy against the label's probability that tau1 is better:
0 (tau0 better), 1 (tau1 better), 0.5 (equal), or, with ``soft_labels``, the vote fraction. Labels missing
for a head (NaN) are masked out of that head's loss. All pairs of a batch and all heads in one pass.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from mapl.errors import ConfigError
from mapl.scoring.model import PreferenceScorer
from mapl.scoring.shards import sharded_steps

PRECISIONS = ("fp32", "bf16")
MIN_SHARD_PAIRS = 16  # below this, a shard's fixed costs (its ops' dispatch, its waits) outweigh the thread


@dataclass
class ScorerTrainConfig:
    """Paper appendix: batch 32, 80 epochs, learning rate 4e-5 to epoch 20, 3e-5 to 70, 8e-5 to 80."""

    batch_size: int = 32
    epochs: int = 80
    lr_schedule: list[tuple[float, int]] = field(default_factory=lambda: [(4e-5, 20), (3e-5, 70), (8e-5, 80)])
    weight_decay: float = 0.0
    val_fraction: float = 0.1
    soft_labels: bool = False
    label_noise: float = 0.0  # LAPP's epsilon: P = (1 - e) sigmoid(R1 - R0) + e / 2
    seed: int = 0
    # Threads while training, each running a shard of every batch on one torch thread (scoring/shards.py: the
    # same steps to float rounding; one thread: the same bits as before shards). 0: one per torch thread of the
    # process (of the run, in the MAPL loop), with at least MIN_SHARD_PAIRS pairs a shard. Shards train a round
    # 1.3-1.4x faster on two cores, but on the same code the sharded plane runs ended 0.016 below the one-thread runs
    # (4 seeds each) with the fits themselves alike, so one thread stays the default (docs/benchmarks.md).
    threads: int = 1
    # "bf16": the forward and backward matrix products in bfloat16 (torch autocast; weights, Adam and the loss stay
    # float32). About 1.5x faster rounds on CPUs with native bf16 (AVX-512 BF16, AMX), slower on others; not the
    # default: the paper's results and ours were trained in float32.
    precision: str = "fp32"

    def __post_init__(self) -> None:
        if not 0.0 <= self.label_noise < 1.0:
            raise ConfigError(f"scorer_train.label_noise must be in [0, 1), got {self.label_noise}")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"scorer_train.precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        if int(self.threads) < 0:
            raise ConfigError(f"scorer_train.threads must be >= 0, got {self.threads}")

    def shards(self, available: int | None = None) -> int:
        """The threads a fit runs on: ``threads``, or for 0 as many of ``available`` (default: the process's torch
        threads now) as leave each shard MIN_SHARD_PAIRS pairs."""
        available = available or torch.get_num_threads()
        return int(self.threads) or max(1, min(available, self.batch_size // MIN_SHARD_PAIRS))

    def lr_at(self, epoch: int) -> float:
        """Learning rate of ``epoch`` (0-based): the first schedule entry whose end epoch is beyond it."""
        for lr, until in self.lr_schedule:
            if epoch < until:
                return lr
        return self.lr_schedule[-1][0]


@dataclass
class PairData:
    """Labelled pairs: states (P, 2, M, D) and per-head targets (P, K) in [0, 1] with NaN for missing."""

    states: np.ndarray
    targets: np.ndarray

    def __post_init__(self) -> None:
        if self.states.ndim != 4 or self.states.shape[1] != 2:
            raise ValueError(f"pair states must be (P, 2, M, D), got {self.states.shape}")
        if self.targets.shape[0] != self.states.shape[0]:
            raise ValueError("one target row per pair")

    def __len__(self) -> int:
        return self.states.shape[0]


def bradley_terry_loss(
    scores0: torch.Tensor,
    scores1: torch.Tensor,
    targets: torch.Tensor,
    label_noise: float = 0.0,
    pairs: torch.Tensor | None = None,
) -> torch.Tensor:
    """Per-head BT cross-entropy, summed over heads and averaged over labelled pairs.

    ``scores0``/``scores1``: per-state scores (B, M, K); ``targets``: P(tau1 better) (B, K), NaN = no label.
    ``label_noise`` e models a teacher that answers at random with probability e (LAPP):
    P(tau1 better) = (1 - e) sigmoid(R1 - R0) + e / 2. ``pairs``: the number of labelled pairs to average over
    (a shard's part of its batch's loss); None: these.
    """
    logits = scores1.sum(dim=1) - scores0.sum(dim=1)
    mask = ~torch.isnan(targets)
    safe = torch.where(mask, targets, torch.zeros_like(targets))
    if label_noise > 0.0:
        p = (1.0 - label_noise) * torch.sigmoid(logits) + label_noise / 2
        per = nn.functional.binary_cross_entropy(p, safe, reduction="none") * mask
    else:
        per = nn.functional.binary_cross_entropy_with_logits(logits, safe, reduction="none") * mask
    return per.sum(dim=1).sum() / (mask.any(dim=1).sum().clamp(min=1) if pairs is None else pairs)


def pair_accuracy(model: PreferenceScorer, data: PairData, batch: int = 512) -> dict[str, float]:
    """Per-head fraction of strict labels (not ties, not missing) whose preferred side scores higher."""
    model.eval()
    logits = []
    with torch.no_grad():
        for i in range(0, len(data), batch):
            s = torch.as_tensor(data.states[i : i + batch], dtype=torch.float32)
            b, _, m, d = s.shape
            scores = model(s.reshape(b * 2, m, d)).reshape(b, 2, m, -1)
            logits.append((scores[:, 1].sum(1) - scores[:, 0].sum(1)).numpy())
    logit = np.concatenate(logits) if logits else np.zeros((0, len(model.objectives)))
    out = {}
    for k, name in enumerate(model.objectives):
        t = data.targets[:, k]
        strict = ~np.isnan(t) & (t != 0.5)
        if strict.any():
            out[name] = float(np.mean((logit[strict, k] > 0) == (t[strict] > 0.5)))
        else:
            out[name] = float("nan")
    return out


def split_pairs(data: PairData, fraction: float, seed: int) -> tuple[PairData, PairData]:
    """Random train / held-out split."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(data))
    n_val = int(round(len(data) * fraction)) if len(data) > 1 else 0
    val, train = order[:n_val], order[n_val:]
    return PairData(data.states[train], data.targets[train]), PairData(data.states[val], data.targets[val])


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """``torch.set_num_threads(n)`` while open (``n`` = 0: unchanged)."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextmanager
def flat_parameters(model: nn.Module) -> Iterator[nn.Parameter]:
    """While open, every parameter (and its gradient) is a view into one flat tensor, so that Adam updates a
    single tensor in a few vectorised operations instead of looping over dozens of small ones (on the CPU
    that loop was a fifth of a training step). On exit the parameters own their memory again."""
    params = [p for p in model.parameters() if p.requires_grad]
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    grad = torch.zeros_like(flat)
    offset = 0
    for p in params:
        n = p.numel()
        p.data = flat[offset : offset + n].view_as(p)
        p.grad = grad[offset : offset + n].view_as(p)
        offset += n
    whole = nn.Parameter(flat)
    whole.grad = grad
    try:
        yield whole
    finally:
        for p in params:
            p.data = p.data.clone()
            p.grad = None


def train_scorer(
    model: PreferenceScorer, data: PairData, cfg: ScorerTrainConfig, progress: bool = False, warm: bool = False
) -> dict[str, object]:
    """Fit ``model`` on ``data``; returns losses per epoch and held-out accuracy per head.

    ``warm``: ``model`` is already trained (a fine-tune), so it keeps the feature normalisation its weights were
    fitted with; otherwise the normalisation is fitted on ``data``'s training states first.
    """
    torch.manual_seed(cfg.seed)
    train, val = split_pairs(data, cfg.val_fraction, cfg.seed)
    if not warm:
        flat = train.states.reshape(-1, train.states.shape[-1])
        model.set_feature_normalisation(torch.as_tensor(flat.mean(0)), torch.as_tensor(flat.std(0)))
    states = torch.as_tensor(train.states, dtype=torch.float32)
    targets = torch.as_tensor(train.targets, dtype=torch.float32)
    rng = np.random.default_rng(cfg.seed)
    losses = []
    epochs = range(cfg.epochs)
    if progress:
        from tqdm import tqdm

        epochs = tqdm(epochs, desc="scorer", unit="epoch", leave=False)
    # the trajectory context's dropout is torch's, drawn in the pass: one shard, on its threads as intra-op threads
    threads = cfg.shards()
    shards, intra_op = (threads, 1) if model.position is None else (1, threads)
    loss_of = functools.partial(bradley_terry_loss, label_noise=cfg.label_noise)
    adam = {"lr": cfg.lr_at(0), "weight_decay": cfg.weight_decay}
    with (
        torch_threads(intra_op),
        flat_parameters(model) as whole,
        sharded_steps(model, whole, shards, loss_of, **adam) as run,
    ):
        for epoch in epochs:
            model.train()
            run.set_lr(cfg.lr_at(epoch))
            order = rng.permutation(len(train))
            total, batches = 0.0, 0
            for i in range(0, len(order), cfg.batch_size):
                idx = torch.as_tensor(order[i : i + cfg.batch_size])
                total += run.step(states[idx], targets[idx], bf16=cfg.precision == "bf16")
                batches += 1
            losses.append(total / max(batches, 1))
    model.eval()
    return {
        "train_loss": losses,
        "train_accuracy": pair_accuracy(model, train),
        "val_accuracy": pair_accuracy(model, val) if len(val) else {},
        "num_train": len(train),
        "num_val": len(val),
    }
