"""The learned reward: weighted, normalised per-head scores and their potential difference (paper Sec. IV-D).

sigma(s_t) = sum_i lambda_i * sigma_i(s_t), each head normalised to zero mean and unit standard deviation
over the states of the trajectory buffer, so lambda is the relative weight of each objective; the reward is
r_t = sigma(s_t) - sigma(s_{t-1}).

Episode boundaries: the first step of every episode gets r = 0, since its predecessor would be the previous
episode's last state (the difference would straddle the reset). Within an episode the rewards telescope:
sum_{t=2..T} r_t = sigma(s_T) - sigma(s_1). With ``mode="score"`` (the paper's ablation) r_t = sigma(s_t).

The reward replaces the env's reward completely; the env still computes and logs the expert terms.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from mapl.errors import ConfigError
from mapl.scoring.features import LiveStateFeatures
from mapl.scoring.model import PreferenceScorer

#: The paper's aggregation weights (velocity, stability, smoothness).
LAMBDA_PRESETS: dict[str, dict[str, float]] = {
    "plane": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.1},
    "waves": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.1},
    "stairs": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.25},
    "obstacles": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.25},
}


def resolve_lambdas(objectives: Sequence[str], weights: Mapping[str, float]) -> np.ndarray:
    """Weights in head order; every head needs one (a clear error otherwise)."""
    missing = [name for name in objectives if name not in weights]
    if missing:
        raise ConfigError(f"no aggregation weight (lambda) for objective(s) {missing}; given: {dict(weights)}")
    return np.array([float(weights[name]) for name in objectives], dtype=np.float32)


class LearnedReward:
    """Callable ``reward(env) -> (N,)`` for ``LocomotionEnv.reward_override``."""

    def __init__(
        self,
        scorer: PreferenceScorer,
        lambdas: np.ndarray,
        num_envs: int,
        interval: int,
        mode: str = "potential",
        scale: float = 1.0,
    ):
        if mode not in ("potential", "score"):
            raise ConfigError(f"learned reward mode must be 'potential' or 'score', got {mode!r}")
        self.scorer = scorer.eval()
        self.lambdas = torch.as_tensor(lambdas, dtype=torch.float32)
        self.mode = mode
        self.scale = scale
        self.features = LiveStateFeatures(num_envs, interval)
        self.prev = np.zeros(num_envs, dtype=np.float64)
        self.last_heads = np.zeros((num_envs, len(lambdas)), dtype=np.float32)
        self._restart = False

    def swap_scorer(self, scorer: PreferenceScorer) -> None:
        """Use a retrained scorer from the next step on (the potential restarts: no cross-model differences)."""
        self.scorer = scorer.eval()
        self._restart = True

    def potential(self, states: np.ndarray) -> np.ndarray:
        """sigma(s) (N,) and the normalised per-head scores (N, K) for state vectors (N, D)."""
        with torch.inference_mode():
            heads = self.scorer.normalised(self.scorer.score_states(torch.from_numpy(states)))
            sigma = heads @ self.lambdas
        self.last_heads = heads.numpy()
        return sigma.numpy().astype(np.float64)

    def __call__(self, env) -> np.ndarray:
        record = env.state_record
        sigma = self.potential(self.features(record))
        if self.mode == "score":
            reward = sigma
        else:
            reward = sigma - self.prev
            reward[record["episode_step"] == 1] = 0.0
            if self._restart:
                reward[:] = 0.0
                self._restart = False
        self.prev = sigma
        return reward * self.scale
