"""A critic for the potential-difference reward: V(s) = W(s) - scale * Phi(s), with Phi read from its inputs.

With r_t = Phi(s_t) - Phi(s_{t-1}) and no other reward, the return from s is -Phi(s) plus the discounted sum of
(1 - gamma) Phi: the first term is potential-based shaping, the second the direct score scaled by 1 - gamma. A
plain critic must learn -Phi to better than 1% to expose the second term (docs/mapl.md measures how far it
gets); here -Phi is given exactly (Wiewiora 2003: potential-based shaping is a value initialisation) and the
network W learns only the rest. PPO's advantages are then the direct score's, scaled by 1 - gamma, which the
batch normalisation of advantages removes. W is the MLP's output times ``residual_scale`` (1 - gamma): the MLP
then fits the direct score's values at their own scale, so Adam's steps (which do not shrink with the target)
and the value clipping act on it as they do on a critic of the score. Needs ``mapl.privileged_critic`` (Phi is a
column of the critic's observations, ``rewards.learned.CRITIC_SIGMA_COLUMN``).
"""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from mapl.rewards.learned import CRITIC_SIGMA_COLUMN

#: ``train.critic.class_name`` that selects this critic.
CLASS_NAME = "mapl.rewards.value_baseline:PotentialBaselineCritic"


class PotentialBaselineCritic(MLPModel):
    """``residual_scale`` times RSL-RL's MLP critic, minus ``potential_scale`` times the sigma column of the
    ``critic`` group."""

    def __init__(self, *args, potential_scale: float = 1.0, residual_scale: float = 1.0, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.potential_scale = float(potential_scale)
        self.residual_scale = float(residual_scale)

    def forward(self, obs: TensorDict, masks=None, hidden_state=None, stochastic_output: bool = False) -> torch.Tensor:
        value = super().forward(obs, masks, hidden_state, stochastic_output)
        phi = obs["critic"][..., CRITIC_SIGMA_COLUMN : CRITIC_SIGMA_COLUMN + 1]
        return self.residual_scale * value - self.potential_scale * phi
