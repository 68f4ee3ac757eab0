"""The training methods behind one small interface, by the name ``mapl train --method`` takes.

A method is built on a ``Trainer`` (env, RSL-RL runner, run folder), then ``start()`` prepares its reward
(the initial round, the reward code, nothing for the expert), ``train(n)`` runs n PPO iterations of it and
``close()`` frees what it holds. Methods with a learned reward get the env inside a ``RewardWrapper``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from mapl.config.run import RunConfig


class Method(Protocol):
    def start(self) -> None: ...

    def train(self, iterations: int, show_progress: bool = True) -> dict[str, float]: ...

    def continuation(self) -> dict[str, Any] | None:
        """The method's state beyond its files, for an exact ``--resume`` (``mapl.continuation``); None: it
        cannot go on exactly from here."""
        ...

    def continue_from(self, part: dict[str, Any]) -> None:
        """Put back what ``continuation`` returned (after ``start`` on a resume)."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class MethodSpec:
    """How to build one method: whether PPO's reward is replaced, and the constructor."""

    learned_reward: bool
    build: Callable[[Any, RunConfig, bool, bool], Method]  # (trainer, run config, resume, progress)


class ExpertMethod:
    """PPO on the env's own reward (Legged Gym's expert terms)."""

    def __init__(self, trainer) -> None:
        self.trainer = trainer

    def start(self) -> None:
        pass

    def train(self, iterations: int, show_progress: bool = True) -> dict[str, float]:
        return self.trainer.train(iterations, show_progress)

    def continuation(self) -> dict[str, Any]:
        return {}

    def continue_from(self, part: dict[str, Any]) -> None:
        pass

    def close(self) -> None:
        pass


def _mapl(trainer, config: RunConfig, resume: bool, progress: bool) -> Method:
    from mapl.methods.mapl import MaplLoop

    return MaplLoop(trainer, config.mapl, resume=resume, progress=progress)


def _llm_reward(trainer, config: RunConfig, resume: bool, progress: bool) -> Method:
    from mapl.methods.llm_reward import LLMRewardMethod

    return LLMRewardMethod(trainer, config.llm_reward, resume=resume, progress=progress)


#: name -> spec; LAPP is the MAPL loop with ``config/methods.py``'s LAPP_DEFAULTS in its config section.
METHODS: dict[str, MethodSpec] = {
    "expert": MethodSpec(False, lambda trainer, config, resume, progress: ExpertMethod(trainer)),
    "mapl": MethodSpec(True, _mapl),
    "lapp": MethodSpec(True, _mapl),
    "llm-reward": MethodSpec(True, _llm_reward),
}


def initial_policy_steps(trainer, steps: int) -> Iterator[int]:
    """Step the env ``steps`` times with the run's initial actor (stochastic, as PPO's first rollout acts),
    outside PPO; yields after every step so the caller can read ``env.state_record`` or stop early."""
    import torch

    actor = trainer.runner.alg.actor
    env = trainer.env
    obs = env.get_observations()
    with torch.inference_mode():
        for step in range(steps):
            obs, _, _, _ = env.step(actor(obs, stochastic_output=True))
            yield step
