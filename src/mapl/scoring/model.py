"""The multi-head preference scoring model: a transformer trunk over state tokens, one score head per objective.

Input: a batch of state sequences ``(B, T, D)`` (D = the per-state feature vector of ``scoring.features``);
output: per-state scores ``(B, T, K)``, one column per objective head. The trajectory's return under head k is
the sum of its per-state scores (paper Eq. 3).

Attention context (``context``):
- ``"state"`` (default): each token attends only to itself, so a state's score depends on that state alone.
  This is what makes ``sigma(s_t)`` well defined at policy time, one state per env per step, exactly as it
  is during training. With one token the attention reduces to its value/output projections, which the
  policy-time path uses directly (same weights, same numbers, a fraction of the cost).
- ``"trajectory"``: full attention over the M states of a trajectory (Preference Transformer style). Scores
  then depend on the neighbouring states; at policy time they are evaluated on single states, which is an
  approximation. Provided for experiments.
"""

from __future__ import annotations

import threading
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from mapl.sim.features import STATE_DIM


@dataclass
class ScorerConfig:
    """Architecture (paper appendix: embedding 256, 2 layers, 4 heads, feed-forward 512, dropout 0.1)."""

    input_dim: int = STATE_DIM
    objectives: list[str] = field(default_factory=lambda: ["velocity", "stability", "smoothness"])
    embed_dim: int = 256
    num_layers: int = 2
    num_heads: int = 4
    ff_dim: int = 512
    dropout: float = 0.1
    max_len: int = 64
    context: str = "state"
    # per objective, the state-vector columns its head reads (the others are set to their mean); None: all.
    # The trunk runs once per head: a head cannot learn a proxy from features its teacher was never shown.
    head_inputs: list[list[int]] | None = None

    def __post_init__(self) -> None:
        from mapl.errors import ConfigError

        if self.context not in ("state", "trajectory"):
            raise ConfigError(f"scorer context must be 'state' or 'trajectory', got {self.context!r}")
        if not self.objectives:
            raise ConfigError("the scorer needs at least one objective head")
        if self.embed_dim % self.num_heads:
            raise ConfigError("scorer embed_dim must be a multiple of num_heads")
        if self.head_inputs is not None:
            ok = len(self.head_inputs) == len(self.objectives) and all(
                cols and all(isinstance(c, int) and 0 <= c < self.input_dim for c in cols) for cols in self.head_inputs
            )
            if not ok:
                raise ConfigError(f"scorer head_inputs must give each of the {len(self.objectives)} heads a non-empty "
                                  f"list of columns in 0..{self.input_dim - 1}")  # fmt: skip


class PreferenceScorer(nn.Module):
    """Shared transformer trunk with one linear score head per objective."""

    def __init__(self, cfg: ScorerConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("feature_mean", torch.zeros(cfg.input_dim))
        self.register_buffer("feature_std", torch.ones(cfg.input_dim))
        # per-head affine normalisation of the scores (set after training, see normalise_heads)
        self.register_buffer("score_mean", torch.zeros(len(cfg.objectives)))
        self.register_buffer("score_std", torch.ones(len(cfg.objectives)))
        self.embed = nn.Linear(cfg.input_dim, cfg.embed_dim)
        self.position = nn.Embedding(cfg.max_len, cfg.embed_dim) if cfg.context == "trajectory" else None
        layer = nn.TransformerEncoderLayer(
            cfg.embed_dim, cfg.num_heads, cfg.ff_dim, cfg.dropout, batch_first=True, norm_first=True
        )
        self.trunk = nn.TransformerEncoder(layer, cfg.num_layers, enable_nested_tensor=False)
        self.final_norm = nn.LayerNorm(cfg.embed_dim)
        self.heads = nn.ModuleDict({name: nn.Linear(cfg.embed_dim, 1) for name in cfg.objectives})
        mask = torch.zeros(len(cfg.objectives), cfg.input_dim)
        for k, cols in enumerate(cfg.head_inputs or []):
            mask[k, cols] = 1.0
        # (K, D), fixed by the config: moves with the model's device but is not saved with its weights
        self.register_buffer("input_mask", mask if cfg.head_inputs else None, persistent=False)
        self._folded_cache: _FoldedScorer | None = None

    @property
    def objectives(self) -> list[str]:
        return list(self.cfg.objectives)

    def set_feature_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.feature_mean.copy_(mean)
        self.feature_std.copy_(torch.clamp(std, min=1e-3))

    def forward(self, states: torch.Tensor, dropout: ShardMasks | None = None) -> torch.Tensor:
        """Raw per-state scores (B, T, K) for state sequences (B, T, D); ``dropout``: see ``score_states``."""
        if self.position is None:  # each state attends only to itself: score the states one by one
            b, t, d = states.shape
            return self.score_states(states.reshape(b * t, d), dropout).reshape(b, t, -1)
        z = (states - self.feature_mean) / self.feature_std
        position = self.position(torch.arange(states.shape[1], device=states.device))
        if self.input_mask is None:
            h = self.final_norm(self.trunk(self.embed(z) + position))
            return torch.cat([head(h) for head in self.heads.values()], dim=-1)
        return torch.cat([head(self.final_norm(self.trunk(self.embed(z * m) + position)))
                          for head, m in zip(self.heads.values(), self.input_mask, strict=True)], dim=-1)  # fmt: skip

    def score_states(self, states: torch.Tensor, dropout: ShardMasks | None = None) -> torch.Tensor:
        """Raw per-state scores (N, K) of independent states (N, D): one token per sequence.

        A lone token's attention weight is 1, so attention reduces to the value and output projections; this
        runs them directly instead of building length-1 attention (the same numbers as the encoder layer in
        eval mode). In training, the attention dropout of that weight becomes dropping a head's value slice:
        the same distribution as ``nn.TransformerEncoderLayer``, at a fraction of the cost. In eval mode without
        autograd (the policy-time reward) the folded form of the same weights runs (``_FoldedScorer``).
        ``dropout``: in training, these states' rows of a batch's masks (``batch_dropout``); None: drawn here.
        """
        if self.position is None and not (self.training or torch.is_grad_enabled()):
            return self._folded().scores(states)
        z = (states - self.feature_mean) / self.feature_std
        if self.input_mask is None:
            return self._score_normalised(z, self.heads.values(), dropout)
        k, n = self.input_mask.shape[0], z.shape[0]
        views = (z.unsqueeze(0) * self.input_mask.unsqueeze(1)).reshape(k * n, -1)  # every head's view at once
        h = self._score_normalised(views, [nn.Identity()], dropout).reshape(k, n, -1)
        weight, bias = self.head_matrix()
        return torch.einsum("kne,ke->nk", h, weight) + bias

    def head_matrix(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The score heads as one (K, E) weight and (K,) bias."""
        return (torch.cat([head.weight for head in self.heads.values()]),
                torch.cat([head.bias for head in self.heads.values()]))  # fmt: skip

    def _folded(self) -> _FoldedScorer:
        """The inference form of the current weights, rebuilt whenever a weight or the normalisation changed."""
        tensors = [*self.parameters(), self.feature_mean, self.feature_std]
        # storage and version counter: an optimizer step, an in-place copy or new storage all change it
        key = tuple((t.data_ptr(), t._version) for t in tensors)
        if self._folded_cache is None or self._folded_cache.key != key:
            self._folded_cache = _FoldedScorer(self, key)
        return self._folded_cache

    def batch_dropout(self, states: int) -> BatchMasks | None:
        """The dropout masks of a training batch of ``states`` lone-token states, for its shards to share (None
        where nothing is dropped)."""
        if not (self.training and self.cfg.dropout > 0.0 and self.position is None):
            return None
        return BatchMasks(self.cfg.dropout, 1 if self.input_mask is None else self.input_mask.shape[0], states)

    def _score_normalised(self, z: torch.Tensor, outputs, dropout: ShardMasks | None = None) -> torch.Tensor:
        """The lone-token path on normalised states (N, D): ``outputs`` applied to the final features."""
        p = self.cfg.dropout if self.training else 0.0
        masks = dropout if dropout is not None or p == 0.0 else _Masks(p)
        x = self.embed(z)
        if self.position is not None:
            x = x + self.position.weight[0]
        for layer in self.trunk.layers:
            attn = layer.self_attn
            d = attn.embed_dim
            v = nn.functional.linear(layer.norm1(x), attn.in_proj_weight[2 * d :], attn.in_proj_bias[2 * d :])
            if masks is not None:  # the lone attention weight, dropped per token and head
                heads = v.reshape(-1, attn.num_heads, d // attn.num_heads)
                v = (heads * masks.like(heads.shape[:2] + (1,))).reshape(v.shape)
            x = x + _dropout(attn.out_proj(v), masks)
            ff = _dropout(layer.activation(layer.linear1(layer.norm2(x))), masks)
            x = x + _dropout(layer.linear2(ff), masks)
        h = self.final_norm(x)
        return torch.cat([out(h) for out in outputs], dim=-1)

    def normalised(self, raw: torch.Tensor) -> torch.Tensor:
        """Per-head scores with zero mean and unit spread over the reference states (so lambda means weight)."""
        return (raw - self.score_mean) / self.score_std

    @torch.no_grad()
    def normalise_heads(self, states: torch.Tensor) -> None:
        """Fit the per-head normalisation on reference states (N, D), e.g. every state in the buffer."""
        raw = self.score_states(states)
        self.score_mean.copy_(raw.mean(dim=0))
        self.score_std.copy_(torch.clamp(raw.std(dim=0), min=1e-6))

    def describe(self) -> dict:
        return asdict(self.cfg)


class _FoldedScorer:
    """The lone-token path with no dropout, its linear maps folded together: the value and output projections
    into one matrix (nothing nonlinear lies between them), each layer norm's scale and shift into the product
    after it, and the heads' input masks into per-head embeddings: one product fewer per layer and no layer-norm
    affines, on rows taken a few thousand at a time (the policy-time reward scores every env on every step;
    docs/benchmarks.md, "The folded scorer"). The same function to float32 rounding (tests/test_scoring.py)."""

    # Trunk rows per block and torch thread for a 256-wide hidden layer in float32; fewer for a wider layer, twice
    # as many under bf16 autocast. Under mapl's passive OpenMP wait every parallel op wakes the other threads, so
    # fewer, larger ops win, up to where a thread's share of the activations leaves its cache: the CPU preset's
    # learned reward at 1024 envs on two threads took 18 ms a step in 512-row blocks, 10 in these
    # (docs/benchmarks.md, "Scoring in larger blocks").
    ROWS_PER_THREAD = 1536

    @torch.no_grad()
    def __init__(self, model: PreferenceScorer, key: tuple) -> None:
        self.key = key
        self.mean, self.std = model.feature_mean.clone(), model.feature_std.clone()
        self.width, self.hidden = model.cfg.embed_dim, model.cfg.ff_dim
        mask = model.input_mask
        self.views = 1 if mask is None else mask.shape[0]
        w, b = model.embed.weight, model.embed.bias
        # per-head embeddings stacked (views * E, D): a masked column simply has no weight
        self.embed_w = (w if mask is None else (w.unsqueeze(0) * mask.unsqueeze(1)).reshape(-1, w.shape[1])).clone()
        self.embed_b = b.repeat(self.views)
        self.layers = []
        for layer in model.trunk.layers:
            attn, d = layer.self_attn, layer.self_attn.embed_dim
            out = attn.out_proj.weight @ attn.in_proj_weight[2 * d :]
            out_b = attn.out_proj.weight @ attn.in_proj_bias[2 * d :] + attn.out_proj.bias
            attn_w, attn_b = _fold_norm(layer.norm1, out, out_b)
            ff_w, ff_b = _fold_norm(layer.norm2, layer.linear1.weight, layer.linear1.bias)
            out_w, out_b = layer.linear2.weight.clone(), layer.linear2.bias.clone()
            eps = (layer.norm1.eps, layer.norm2.eps)
            self.layers.append((attn_w, attn_b, ff_w, ff_b, out_w, out_b, eps, layer.activation))
        self.head_w, self.head_b = _fold_norm(model.final_norm, *model.head_matrix())
        self.final_eps = model.final_norm.eps
        self._casts: dict[torch.dtype, tuple] = {}

    def _weights(self, dtype: torch.dtype | None) -> tuple:
        """(embedding, layers, head) weights as autocast to ``dtype`` casts them at every product: cast once (the
        same bits), not once per block and call; float32 (``None``) as folded."""
        if dtype is None:
            return (self.embed_w, self.embed_b), self.layers, (self.head_w, self.head_b)
        if dtype not in self._casts:

            def cast(*ts: torch.Tensor) -> tuple[torch.Tensor, ...]:
                return tuple(t.to(dtype) for t in ts)

            layers = [(*cast(*layer[:6]), *layer[6:]) for layer in self.layers]
            # the head's bias is added outside a product, where autocast leaves it float32
            head_w = self.head_w if self.views == 1 else self.head_w.to(dtype)
            self._casts[dtype] = cast(self.embed_w, self.embed_b), layers, (head_w, self.head_b)
        return self._casts[dtype]

    def scores(self, states: torch.Tensor) -> torch.Tensor:
        """Raw per-state scores (N, K) of states (N, D); on a GPU in one block (its launches, not its cache, limit)."""
        device = states.device.type
        low = torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else None
        rows = self.ROWS_PER_THREAD * torch.get_num_threads() * 256 // self.hidden * (1 if low is None else 2)
        step = max(1, states.shape[0] if states.is_cuda else rows // self.views)
        weights = self._weights(low)
        return torch.cat([self._block(states[i : i + step], *weights) for i in range(0, states.shape[0], step)])

    def _block(self, states: torch.Tensor, embed: tuple, layers: list, head: tuple) -> torch.Tensor:
        f = nn.functional
        n, e = states.shape[0], (self.width,)
        (embed_w, embed_b), (head_w, head_b) = embed, head
        x = f.linear((states - self.mean) / self.std, embed_w, embed_b).reshape(n * self.views, -1)
        for attn_w, attn_b, ff_w, ff_b, out_w, out_b, eps, activation in layers:
            x = x + f.linear(f.layer_norm(x, e, eps=eps[0]), attn_w, attn_b)
            x = x + f.linear(activation(f.linear(f.layer_norm(x, e, eps=eps[1]), ff_w, ff_b)), out_w, out_b)
        h = f.layer_norm(x, e, eps=self.final_eps)
        if self.views == 1:
            return f.linear(h, head_w, head_b)
        return torch.einsum("nke,ke->nk", h.reshape(n, self.views, -1), head_w) + head_b


WeightsOf = tuple[dict, dict[str, torch.Tensor]]  # (ScorerConfig as a dict, state_dict)


def weights_of(scorer: PreferenceScorer) -> WeightsOf:
    """A scorer as plain data (its config and a copy of its state dict), to pickle or save weights-only."""
    return asdict(scorer.cfg), {k: v.detach().clone() for k, v in scorer.state_dict().items()}


def scorer_from(weights: WeightsOf) -> PreferenceScorer:
    """The scorer ``weights_of`` described, in eval mode."""
    config, state = weights
    scorer = PreferenceScorer(ScorerConfig(**config))
    scorer.load_state_dict(state)
    return scorer.eval()


def _fold_norm(norm: nn.LayerNorm, weight: torch.Tensor, bias: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(W', b')`` with ``W' y + b' = W norm(x) + b`` where ``y`` is ``x`` normalised without scale or shift."""
    return (weight * norm.weight).contiguous(), weight @ norm.bias + bias


class _Masks:
    """Inverted-dropout masks from numpy's PCG64, seeded from torch's generator (so ``torch.manual_seed``
    still fixes them): on the CPU, torch's Mersenne Twister made dropout half the cost of a training step."""

    def __init__(self, p: float) -> None:
        self.threshold = round(p * 65536)  # keep where a uniform 16-bit draw >= p (to within 1e-5)
        self.scale = np.float32(1.0 / (1.0 - p))
        self.rng = np.random.Generator(np.random.PCG64(int(torch.randint(0, 2**62, (1,)))))

    def like(self, shape: tuple[int, ...]) -> torch.Tensor:
        draws = np.frombuffer(self.rng.bytes(2 * int(np.prod(shape))), dtype=np.uint16).reshape(shape)
        return torch.from_numpy((draws >= self.threshold).astype(np.float32) * self.scale)


class BatchMasks:
    """A training batch's dropout masks, drawn in the order one forward pass over the whole batch draws them (the
    same numbers), for shards of the batch that run on several threads: each shard's ``ShardMasks`` takes its
    states' rows. Thread-safe; whichever shard first needs a mask draws it for all."""

    def __init__(self, p: float, views: int, states: int) -> None:
        self._masks = _Masks(p)  # seeded here, from the caller's thread, where one pass would seed it
        self.views, self.states = views, states
        self._drawn: list[torch.Tensor] = []
        self._lock = threading.Lock()

    def shard(self, start: int, stop: int) -> ShardMasks:
        """The masks of the batch's states ``start:stop`` (in every head's view of them)."""
        return ShardMasks(self, start, stop)

    def mask(self, index: int, row_shape: tuple[int, ...]) -> torch.Tensor:
        """The ``index``-th mask of the pass, (views * states, *row_shape)."""
        with self._lock:
            if index == len(self._drawn):
                self._drawn.append(self._masks.like((self.views * self.states, *row_shape)))
        return self._drawn[index]


class ShardMasks:
    """One shard's rows of a ``BatchMasks``, handed out in the order the forward pass asks for them."""

    def __init__(self, batch: BatchMasks, start: int, stop: int) -> None:
        self.batch, self.start, self.stop = batch, start, stop
        self._next = 0

    def like(self, shape: tuple[int, ...]) -> torch.Tensor:
        full = self.batch.mask(self._next, tuple(shape[1:]))
        self._next += 1
        views = full.reshape(self.batch.views, self.batch.states, *shape[1:])[:, self.start : self.stop]
        return views.reshape(shape)


def _dropout(x: torch.Tensor, masks: _Masks | ShardMasks | None) -> torch.Tensor:
    return x if masks is None else x * masks.like(tuple(x.shape))
