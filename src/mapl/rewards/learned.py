"""The learned reward: weighted, normalised per-head scores and their potential difference (paper Sec. IV-D).

sigma(s_t) = sum_i lambda_i * sigma_i(s_t), each head normalised to zero mean and unit standard deviation
over the states of the trajectory buffer, so lambda is the relative weight of each objective; the reward is
r_t = sigma(s_t) - sigma(s_{t-1}).

Episode boundaries (``potential.PotentialDifference``): the first step of every episode gets r = 0, and so
does the step after a scorer swap; with ``terminal_potential="zero"`` a fall ends in potential 0 (a time-out
keeps sigma(s_T): the episode was cut, not ended). With ``mode="score"`` (the paper's ablation) r_t = sigma(s_t).

Variants measured in docs/benchmarks.md: raw heads (``normalise=False``: Bradley-Terry fixes each head only up to
a constant, which the score mode then pays every step), a constant ``offset`` added to every step's reward, and a
blended swap (``swap_scorer(..., blend_steps=n)``: sigma moves from the old scorer's to the new one's over n steps
instead of jumping).

The reward replaces the env's reward completely; the env still computes and logs the expert terms. With a GPU
``device`` the scorer runs there, on its own copy. On an env whose arrays are torch tensors (``space``, the
Warp backend) the whole reward is computed where the state record is, from its device views, and returned as a
tensor: no host copy per step. On a numpy env the state vectors go to ``device`` and sigma comes back.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from mapl.continuation import carried, check_range, restore
from mapl.errors import ConfigError
from mapl.rewards.potential import PotentialDifference
from mapl.scoring.model import PreferenceScorer, scorer_from, weights_of
from mapl.scoring.train import PRECISIONS, torch_threads
from mapl.sim.arrays import Array, ArraySpace, cast, namespace
from mapl.sim.features import STATE_DIM, LiveStateFeatures


def head_scores(scorer: PreferenceScorer, states: torch.Tensor, normalise: bool = True) -> torch.Tensor:
    """A scorer's per-head scores (N, K) of state vectors, z-scored over its reference states unless raw."""
    raw = scorer.score_states(states)
    return scorer.normalised(raw) if normalise else raw


class LearnedReward:
    """Callable ``reward(env) -> (N,)`` for ``RewardWrapper``: read from the env's state record of the step, in
    the env's array ``space`` (numpy by default)."""

    def __init__(
        self,
        scorer: PreferenceScorer,
        lambdas: np.ndarray,
        num_envs: int,
        interval: int,
        mode: str = "potential",
        scale: float = 1.0,
        terminal_potential: str = "state",
        boundary: str = "paper",
        gamma: float = 0.99,
        normalise: bool = True,
        offset: float = 0.0,
        threads: int = 0,
        device: str | torch.device = "cpu",
        space: ArraySpace | None = None,
        precision: str = "fp32",
    ):
        if mode not in ("potential", "score"):
            raise ConfigError(f"learned reward mode must be 'potential' or 'score', got {mode!r}")
        if terminal_potential not in ("state", "zero"):
            raise ConfigError(f"terminal potential must be 'state' or 'zero', got {terminal_potential!r}")
        if precision not in PRECISIONS:
            raise ConfigError(f"learned reward precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        self.terminal_potential = terminal_potential
        self.device = torch.device(device)
        self.bf16 = precision == "bf16"  # the scorer's products in bfloat16; scores, sigma and rewards stay float
        self.scorer = self._placed(scorer)
        self.lambdas = torch.as_tensor(lambdas, dtype=torch.float32, device=self.device)
        self.mode = mode
        self.scale = scale
        self.normalise = normalise
        self.offset = offset
        # torch threads while scoring (0: as set): the env's rollout threads are idle by then, so a run on two
        # cores scores on both even though collection's policy forward pass runs on one
        self.threads = int(threads)
        self.space = space or ArraySpace("numpy")
        self.features = LiveStateFeatures(num_envs, interval, self.space)
        self.difference = PotentialDifference(num_envs, boundary, gamma, self.space)
        self.last_heads = self.space.zeros((num_envs, len(lambdas)), np.float32)
        self.last_sigma = self.space.zeros(num_envs, np.float64)
        self.last_states = self.space.zeros((num_envs, self.features.out.shape[1]), np.float32)
        #: None, or a level subtracted from sigma, which is then at least 0 (``set_floor``)
        self.floor: float | None = None
        #: the potential a fall ends in with ``terminal_potential="zero"`` (``set_fall_potential``)
        self.fall_potential = 0.0
        #: during a blended swap: the scorer being replaced, and the steps and total of the blend
        self.previous: PreferenceScorer | None = None
        self.blend_left = 0
        self.blend_steps = 0

    def swap_scorer(self, scorer: PreferenceScorer, blend_steps: int = 0) -> None:
        """Use a retrained scorer from the next step on. Without a blend the potential restarts (no cross-model
        differences); with ``blend_steps`` sigma moves linearly from the old scorer's to the new one's over that
        many steps, so each step's change is small and the potential runs on."""
        if blend_steps > 0:
            self.previous, self.blend_left, self.blend_steps = self.scorer, int(blend_steps), int(blend_steps)
        else:
            self.previous, self.blend_left = None, 0
            self.difference.restart()
        self.scorer = self._placed(scorer)

    _CARRIED = ("last_heads", "last_sigma", "last_states", "floor", "fall_potential", "blend_left", "blend_steps")

    def continuation(self) -> dict:
        """Each env's history (its last potential, the interval sums) and the installed scorer's floor, fall
        potential and blend (``mapl.continuation``); the scorers themselves are the run's files."""
        previous = None if self.previous is None else weights_of(self.previous)
        return {**carried(self, self._CARRIED), "features": self.features.continuation(),
                "difference": self.difference.continuation(), "previous": previous}  # fmt: skip

    def continue_from(self, part: dict) -> None:
        restore(self, part, self._CARRIED)
        self.features.continue_from(part["features"])
        self.difference.continue_from(part["difference"])
        self.previous = None
        if part["previous"] is not None:  # a blend was under way
            check_range("the blend's steps", self.blend_steps, 1)
            check_range("the blend's steps left", self.blend_left, 1, self.blend_steps)
            self.previous = self._placed(scorer_from(tuple(part["previous"])))

    def _placed(self, scorer: PreferenceScorer) -> PreferenceScorer:
        """``scorer`` in eval mode on this reward's device: itself on the CPU, else a copy (the loop keeps
        training the original on the CPU)."""
        if self.device.type == "cpu":
            return scorer.eval()
        return copy.deepcopy(scorer).to(self.device).eval()

    def heads(self, states: torch.Tensor, scorer: PreferenceScorer | None = None) -> torch.Tensor:
        """Per-head scores (N, K) of ``scorer`` (the installed one by default), z-scored unless raw heads."""
        if not self.bf16:
            return head_scores(scorer or self.scorer, states, self.normalise)
        with torch.autocast(self.device.type, torch.bfloat16):
            return head_scores(scorer or self.scorer, states, self.normalise).float()

    def set_floor(self, states: np.ndarray, quantile: float | None) -> None:
        """Measure sigma from its ``quantile`` over reference states (N, D), e.g. the buffer's, clipped at 0.

        Heads are z-scored over the buffer, so about half of the states the policy visits score below 0; a fall,
        after which nothing more is earned, then beats staying up in any of them. With the floor every state but
        the lowest ``quantile`` of them earns more than a fall. None: sigma as it is."""
        self.floor = None if quantile is None else self._sigma_quantile(states, quantile)

    def set_fall_potential(self, states: np.ndarray, quantile: float | None) -> None:
        """With ``terminal_potential="zero"``, let a fall end in sigma's ``quantile`` over reference states (N, D)
        instead of 0. Heads are z-scored over the buffer, so 0 is an average state, and the states just before a
        fall score far below it (docs/benchmarks.md, "What a fall is worth"): a fall to 0 pays; at a low quantile
        it costs. None: 0."""
        if quantile is None:
            self.fall_potential = 0.0
            return
        level = self._sigma_quantile(states, quantile)
        self.fall_potential = level if self.floor is None else max(level - self.floor, 0.0)

    def _sigma_quantile(self, states: np.ndarray, quantile: float) -> float:
        with torch.inference_mode():
            heads = self.heads(torch.from_numpy(states).to(self.device))
            return float(torch.quantile((heads @ self.lambdas).double(), quantile))

    def potential(self, states: Array) -> Array:
        """sigma(s) (N,) float64 for state vectors (N, D), in their array space; keeps the normalised per-head
        scores (N, K) in ``last_heads``."""
        on_torch = isinstance(states, torch.Tensor)
        with torch.inference_mode(), torch_threads(self.threads):
            inputs = (states if on_torch else torch.from_numpy(states)).to(self.device)
            heads = self.heads(inputs)
            if self.previous is not None:  # a blended swap: new weight rises from 1/n to 1
                weight = 1.0 - (self.blend_left - 1) / self.blend_steps
                heads = weight * heads + (1.0 - weight) * self.heads(inputs, self.previous)
                self.blend_left -= 1
                if self.blend_left == 0:
                    self.previous = None
            sigma = heads @ self.lambdas
        # converted outside this block: a tensor made in inference mode cannot be updated in place outside it
        if on_torch:
            sigma, heads = sigma.to(states.device, torch.float64), heads.to(states.device)
        else:
            sigma, heads = sigma.cpu().numpy().astype(np.float64), heads.cpu().numpy()
        self.last_heads = heads
        return sigma if self.floor is None else (sigma - self.floor).clip(min=0.0)

    def __call__(self, env) -> Array:
        # the record in the env's own arrays: device views on a torch env, so nothing crosses to the host
        record = env.record if self.space.is_torch else env.state_record
        self.last_states = self.features(record)
        sigma = self.potential(self.last_states)
        self.last_sigma = sigma
        if self.mode == "score":
            reward = sigma
        else:
            time_out = record["time_out"] != 0
            absorbing = None
            if self.terminal_potential == "zero":
                absorbing = (record["done"] != 0) & ~time_out
            reward = self.difference(sigma, record["episode_step"], absorbing, time_out, self.fall_potential)
        return (reward + self.offset) * self.scale

    def critic_inputs(self, dones: Array) -> Array:
        """What the reward was computed from, for a privileged critic: the scorer's standardised inputs, the
        normalised head scores, sigma and a reset flag (N, critic_width(K)), in this reward's array space
        (``dones`` too). An env that has just been reset observes a new state the scores do not describe: zeros,
        flag 1 (potential 0, as ``boundary="critic"`` assumes). Call after ``__call__`` in the same step:
        ``last_states`` is the feature buffer it reuses."""
        mean, std = self.scorer.feature_mean, self.scorer.feature_std
        if self.space.is_torch:
            mean, std = mean.to(self.space.device), std.to(self.space.device)
        else:
            mean, std = mean.cpu().numpy(), std.cpu().numpy()
        reset = self.space.zeros((len(dones), 1))
        parts = [(self.last_states - mean) / std, self.last_heads, self.last_sigma[:, None], reset]
        columns = cast(namespace(reset).concatenate([cast(p, np.float64) for p in parts], axis=1), np.float32)
        columns[dones] = 0.0
        columns[dones, -1] = 1.0
        return columns


#: Where sigma sits among the columns ``critic_inputs`` appends (counted from the end of the critic group).
CRITIC_SIGMA_COLUMN = -2


def critic_width(num_heads: int) -> int:
    """Columns ``LearnedReward.critic_inputs`` adds to the critic's observations."""
    return STATE_DIM + num_heads + 2
