"""PPO's mini-batches gathered once per update instead of once per mini-batch.

RSL-RL's ``RolloutStorage.mini_batch_generator`` draws one permutation per update and reuses it in every
epoch, yet gathers each mini-batch's rows afresh with advanced indexing (a TensorDict's is slow on the CPU).
Gathering every field once in permuted order with ``index_select`` and slicing it gives the same batches, bit
for bit, with a fifth of the copying at 5 epochs: about 8% of an update at 1024 envs on two cores.
"""

from __future__ import annotations

import types
from collections.abc import Iterator
from typing import Any

import torch
from rsl_rl.storage.rollout_storage import RolloutStorage


def _in_order(rollout: Any, order: torch.Tensor) -> Any:
    """``rollout``'s (steps, envs, ...) rows flattened and taken in ``order``; a TensorDict key by key."""
    flat = rollout.flatten(0, 1)
    if isinstance(flat, torch.Tensor):
        return flat.index_select(0, order)
    return flat.apply(lambda t: t.index_select(0, order))


def gathered_once(
    storage: RolloutStorage, num_mini_batches: int, num_epochs: int = 8
) -> Iterator[RolloutStorage.Batch]:
    """The batches of RSL-RL's ``mini_batch_generator`` (same permutation draw, same rows, same order)."""
    if storage.training_type != "rl":
        raise ValueError("This function is only available for reinforcement learning training.")
    batch_size = storage.num_envs * storage.num_transitions_per_env
    if not 1 <= num_mini_batches <= batch_size:
        raise ValueError("num_mini_batches must be between 1 and the rollout batch size.")
    order = torch.randperm(batch_size, requires_grad=False, device=storage.device)
    observations = _in_order(storage.observations, order)
    actions = _in_order(storage.actions, order)
    values = _in_order(storage.values, order)
    advantages = _in_order(storage.advantages, order)
    returns = _in_order(storage.returns, order)
    log_probs = _in_order(storage.actions_log_prob, order)
    distribution = tuple(_in_order(p, order) for p in storage.distribution_params)  # type: ignore[union-attr]
    for _ in range(num_epochs):
        for i in range(num_mini_batches):
            rows = slice(i * batch_size // num_mini_batches, (i + 1) * batch_size // num_mini_batches)
            yield RolloutStorage.Batch(
                observations=observations[rows],
                actions=actions[rows],
                values=values[rows],
                advantages=advantages[rows],
                returns=returns[rows],
                old_actions_log_prob=log_probs[rows],
                old_distribution_params=tuple(p[rows] for p in distribution),
            )


def gather_once(alg: Any) -> bool:
    """Give a feed-forward PPO's storage ``gathered_once`` as its mini-batch generator; returns whether it did.

    Left alone with symmetry augmentation, which may write into a batch that would here be a view shared by
    the epochs."""
    if getattr(alg, "symmetry", None) or alg.actor.is_recurrent or alg.critic.is_recurrent:
        return False
    alg.storage.mini_batch_generator = types.MethodType(gathered_once, alg.storage)
    return True
