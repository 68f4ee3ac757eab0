"""The potential difference r_t = phi(s_t) - phi(s_{t-1}) over a batch of envs, with the episode-boundary rule.

The first step of every episode gets r = 0: its predecessor is the previous episode's last state, so the
difference would straddle the reset. After ``restart()`` (a new potential function, e.g. a retrained scorer)
the next step gets r = 0 for every env, so no difference mixes two potentials. Within an episode the rewards
telescope: sum_{t=2..T} r_t = phi(s_T) - phi(s_1).
"""

from __future__ import annotations

import numpy as np


class PotentialDifference:
    """Keeps the previous potential per env; call once per env step."""

    def __init__(self, num_envs: int):
        self.prev = np.zeros(num_envs, dtype=np.float64)
        self._restart = False

    def restart(self) -> None:
        self._restart = True

    def __call__(self, phi: np.ndarray, episode_step: np.ndarray, absorbing: np.ndarray | None = None) -> np.ndarray:
        """``absorbing``: envs whose episode ended here in a terminal (not timed-out) state, whose potential is
        taken as 0, the boundary condition under which potential-based shaping leaves the optimal policy alone
        (Ng et al. 1999); otherwise a fall would earn phi(s_T) as if the robot stayed in s_T forever."""
        reward = phi - self.prev
        if absorbing is not None:
            reward[absorbing] = -self.prev[absorbing]
        reward[episode_step == 1] = 0.0
        if self._restart:
            reward[:] = 0.0
            self._restart = False
        self.prev = phi
        return reward
