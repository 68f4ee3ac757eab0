"""The potential difference r_t = phi(s_t) - phi(s_{t-1}) over a batch of envs, with the episode-boundary rule.

The first step of every episode gets r = 0: its predecessor is the previous episode's last state, so the
difference would straddle the reset. After ``restart()`` (a new potential function, e.g. a retrained scorer)
the next step gets r = 0 for every env, so no difference mixes two potentials. Within an episode the rewards
telescope: sum_{t=2..T} r_t = phi(s_T) - phi(s_1).

``boundary="critic"`` instead makes the rewards telescope with the potentials a critic that is given phi sees
(``rewards.value_baseline``): a reset state, whose phi column is 0, has potential 0, so the first step gets
phi(s_1); a swap keeps the difference to the old potential the critic saw; and a time-out step gets
(1 - gamma) times its difference, which undoes RSL-RL's bootstrap of a time-out with the value of the state
before the step (for a critic V = W - phi that value is off by phi(s_{T-1}) - phi(s_T)). Each of the paper's
rules would otherwise put an error of the size of phi into one TD error, against (1 - gamma) phi everywhere
else, and those outliers then set the scale of PPO's normalised advantages.
"""

from __future__ import annotations

import numpy as np

from mapl.continuation import carried, restore
from mapl.sim.arrays import Array, ArraySpace, namespace

BOUNDARIES = ("paper", "critic")


class PotentialDifference:
    """Keeps the previous potential per env; call once per env step. Arrays are numpy, or torch tensors with a
    torch ``space``."""

    def __init__(self, num_envs: int, boundary: str = "paper", gamma: float = 0.99, space: ArraySpace | None = None):
        if boundary not in BOUNDARIES:
            raise ValueError(f"boundary must be one of {BOUNDARIES}, got {boundary!r}")
        self.prev = (space or ArraySpace("numpy")).zeros(num_envs, np.float64)
        self.boundary, self.gamma = boundary, float(gamma)
        self._restart = False

    def restart(self) -> None:
        self._restart = True

    def continuation(self) -> dict:
        return carried(self, ("prev", "_restart"))

    def continue_from(self, part: dict) -> None:
        restore(self, part, ("prev", "_restart"))

    def __call__(
        self,
        phi: Array,
        episode_step: Array,
        absorbing: Array | None = None,
        time_out: Array | None = None,
        absorbing_potential: float = 0.0,
    ) -> Array:
        """``absorbing``: envs whose episode ended here in a terminal (not timed-out) state, whose potential is
        taken as ``absorbing_potential`` (0: the boundary condition under which potential-based shaping leaves
        the optimal policy alone, Ng et al. 1999); otherwise a fall would earn phi(s_T) as if the robot stayed
        in s_T forever. ``time_out``: envs whose episode was cut here (used by ``boundary="critic"``)."""
        xp = namespace(self.prev)
        fresh = episode_step == 1
        if self.boundary == "critic":
            self.prev[fresh] = 0.0
        reward = phi - self.prev
        # where() rather than a masked read: on a GPU a boolean gather waits for the device
        if absorbing is not None:
            reward = xp.where(absorbing, absorbing_potential - self.prev, reward)
        if self.boundary == "paper":
            reward[fresh] = 0.0
            if self._restart:
                reward[:] = 0.0
        elif time_out is not None:
            reward = xp.where(time_out, reward * (1.0 - self.gamma), reward)
        self._restart = False
        self.prev[...] = phi  # in place: under RSL-RL's inference mode phi is an inference tensor
        return reward
