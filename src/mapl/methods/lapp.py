"""LAPP (Peng et al. 2025), in the MAPL paper's variant without the environment reward.

LAPP is the MAPL loop with one overall preference per pair: the ``lapp`` objective puts LAPP's six
criteria in a single prompt, the scorer has a single head, pairs are drawn at random from the buffer,
the reward model is trained with LAPP's label-noise Bradley-Terry loss (e = 0.1) on its FIFO of the 500
newest labelled pairs, and its per-state prediction is the PPO reward itself (``reward_mode="score"``;
``potential`` gives the potential-difference variant). Everything else (teacher, votes, schedule,
resume) is shared with MAPL, so a LAPP run differs from a MAPL run only in these settings.
"""

from __future__ import annotations

from typing import Any

#: MaplConfig values that turn the MAPL loop into LAPP; any of them can still be overridden.
LAPP_DEFAULTS: dict[str, Any] = {
    "objectives": ["lapp"],
    "query": "momq",  # one query for the single objective: the label is called "lapp"
    "pair_sampling": "random",
    "reward_mode": "score",
    "update_every": 100,  # as measured (docs/benchmarks.md); MAPL's own default is 50
    "max_training_pairs": 500,
    "scorer_train": {"label_noise": 0.1},
}
