"""Every method's settings and defaults, in one place: MAPL's loop, LAPP's changes to it, LLM Reward's.

A run's ``config.yaml`` holds one of these sections (``mapl`` for mapl and lapp, ``llm_reward``); the expert
method has none. Each default is documented against the paper in docs/mapl.md and docs/baselines.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from mapl.errors import ConfigError, config_from_dict
from mapl.trajectories.recorder import DEFAULT_HORIZON, DEFAULT_STATES

#: Where a fall ends by default: sigma's 5% quantile over the buffer, so that falling costs (docs/benchmarks.md,
#: "What a fall is worth" and section 2f: on the plane too since per-head prompt inputs).
AUTO_FALL_QUANTILE = 0.05


@dataclass
class MaplConfig:
    """Settings of the MAPL loop; defaults documented against the paper in docs/mapl.md."""

    objectives: list[str] = field(default_factory=lambda: ["velocity", "stability", "smoothness"])
    objective_files: list[str] = field(default_factory=list)
    objective_params: dict[str, float] = field(default_factory=dict)
    query: str = "momq"  # one prompt per objective (MAPL); mosq / sosq for the paper's comparisons
    # None: the shipped preset for the terrain (rewards/lambdas.py LAMBDA_PRESETS); "paper": the paper's
    lambdas: dict[str, float] | str | None = field(default=None, metadata={"checked_by_class": True})
    teacher: dict[str, Any] = field(default_factory=lambda: {"kind": "rule"})
    votes: int = 3  # K
    horizon: int = DEFAULT_HORIZON  # H steps per trajectory
    states: int = DEFAULT_STATES  # M downsampled states
    buffer_size: int = 1000  # B
    initial_trajectories: int = 1000  # L
    initial_pairs: int = 500
    initial_labels: str | None = None  # a label store whose labelled pairs are the initial round (docs/ui.md)
    update_every: int = 50  # T_P, in PPO iterations (the paper: 100; docs/mapl.md measures both)
    # extra rounds after these many PPO iterations, on top of every T_P-th: early rounds relabel the states the
    # policy reaches first, before a scorer fit on the initial policy alone has steered it for T_P iterations
    # (docs/benchmarks.md, "Early rounds"; the paper: none)
    early_updates: list[int] = field(default_factory=lambda: [10, 25])
    pairs_per_update: int = 500
    max_training_pairs: int = 1000  # the scorer trains on the newest labelled pairs
    label_falls: bool = False  # falls in an episode's first H steps become padded trajectories too
    pair_sampling: str = "matched"  # "matched": partners with similar commands; "random": any two trajectories
    match_neighbours: int = 10
    scorer_update: str = "retrain"  # or "finetune": each round after the first goes on from the last scorer
    finetune_epochs: int = 20  # epochs of a fine-tune round (the first round, from scratch: scorer_train.epochs)
    # PPO iterations a round (after the first) is labelled in a thread and fitted in a background process, at the
    # lowest CPU priority, while PPO goes on with the last scorer; 0: both in place, and PPO waits for them
    # (methods/round_fit.py; docs/benchmarks.md measures the wall clock it saves, with an LLM teacher most)
    round_lag: int = 0
    reward_mode: str = "potential"  # the paper's r_t = sigma(s_t) - sigma(s_{t-1}); "score": r_t = sigma(s_t)
    reward_scale: float = 1.0
    reward_offset: float = 0.0  # a constant added to every step's reward (before reward_scale)
    normalise_heads: bool = True  # z-score each head over the buffer; False: the scorer's raw scores
    # "bf16": the policy-time scorer's products in bfloat16 (torch autocast), its passes about 1.4x faster at the
    # CPU preset on CPUs with native bf16; each step's reward then moves by 4-5% of the rewards' spread
    # (docs/benchmarks.md). Not the default: every result in docs/results was trained with float32 rewards
    reward_precision: str = "fp32"
    swap_blend: int = 0  # PPO iterations over which sigma moves from the old scorer to the new one (0: a jump)
    # None, or a quantile q in [0, 1): sigma is measured from its q-quantile over the buffer and clipped at 0, so
    # that staying up earns more than a fall (rewards/learned.py, LearnedReward.set_floor)
    reward_floor: float | None = None
    # the critic also sees the scorer's inputs, head scores and sigma; None: with the potential reward only (the
    # critic must reproduce sigma to see the difference's signal: docs/benchmarks.md, "The potential difference")
    privileged_critic: bool | None = None
    # "potential": V(s) = W(s) - sigma(s) (rewards/value_baseline.py); "auto": that with the potential reward and
    # the privileged critic, "none" otherwise
    value_baseline: str = "auto"
    terminal_potential: str = "zero"  # a fall ends in potential 0 (rewards/potential.py); "state": sigma(s_T)
    # a quantile q in [0, 1): with terminal_potential "zero", a fall ends in sigma's q-quantile over the buffer's
    # states instead of 0, so that falling costs (rewards/learned.py, LearnedReward.set_fall_potential); None: in 0;
    # "auto": AUTO_FALL_QUANTILE where a fall ends in a potential (potential reward, terminal zero)
    fall_quantile: float | str | None = field(default="auto", metadata={"checked_by_class": True})
    fall_quantile_from: int = 0  # PPO iterations during which a fall still ends in 0 (from the next swap: the quantile)
    # "prompt": each head reads only the features its objective's prompt shows the teacher (scoring/model.py,
    # ScorerConfig.head_inputs), so no head scores by what its teacher never saw; "all": every head reads the
    # whole state vector (the paper)
    scorer_inputs: str = "prompt"
    scorer: dict[str, Any] = field(default_factory=dict)  # ScorerConfig overrides
    scorer_train: dict[str, Any] = field(default_factory=dict)  # ScorerTrainConfig overrides

    def __post_init__(self) -> None:
        if self.lambdas is not None and self.lambdas != "paper":
            weights = self.lambdas
            named = isinstance(weights, dict) and all(isinstance(k, str) and _is_number(w) for k, w in weights.items())
            if not named:
                raise ConfigError(f"mapl.lambdas must be null, 'paper' or objective: weight pairs, got {weights!r}")
            self.lambdas = {k: float(v) for k, v in weights.items()}
        if self.pair_sampling not in ("matched", "random"):
            raise ConfigError(f"pair_sampling must be 'matched' or 'random', got {self.pair_sampling!r}")
        if self.value_baseline not in ("auto", "none", "potential"):
            raise ConfigError(f"value_baseline must be 'auto', 'none' or 'potential', got {self.value_baseline!r}")
        if self.reward_mode not in ("potential", "score"):
            raise ConfigError(f"mapl.reward_mode must be 'potential' or 'score', got {self.reward_mode!r}")
        if self.reward_precision not in ("fp32", "bf16"):
            raise ConfigError(f"mapl.reward_precision must be fp32 or bf16, got {self.reward_precision!r}")
        if self.privileged_critic is None:
            self.privileged_critic = self.reward_mode == "potential"
        if not isinstance(self.privileged_critic, bool):
            raise ConfigError(f"mapl.privileged_critic must be true, false or null, got {self.privileged_critic!r}")
        if self.value_baseline == "auto":
            usable = self.privileged_critic and self.reward_mode == "potential"
            self.value_baseline = "potential" if usable else "none"
        if self.value_baseline == "potential" and not (self.privileged_critic and self.reward_mode == "potential"):
            raise ConfigError("mapl.value_baseline=potential needs mapl.privileged_critic=true, reward_mode potential")
        if self.terminal_potential not in ("state", "zero"):
            raise ConfigError(f"terminal_potential must be 'state' or 'zero', got {self.terminal_potential!r}")
        if self.reward_floor is not None and not (_is_number(self.reward_floor) and 0.0 <= self.reward_floor < 1.0):
            raise ConfigError(f"mapl.reward_floor must be null or a quantile in [0, 1), got {self.reward_floor!r}")
        if self.fall_quantile == "auto":
            ends_in_potential = self.reward_mode == "potential" and self.terminal_potential == "zero"
            self.fall_quantile = AUTO_FALL_QUANTILE if ends_in_potential else None
        if self.fall_quantile is not None:
            if not (_is_number(self.fall_quantile) and 0.0 <= self.fall_quantile < 1.0):
                got = self.fall_quantile
                raise ConfigError(f"mapl.fall_quantile must be null, auto or a quantile in [0, 1), got {got!r}")
            if self.reward_mode != "potential" or self.terminal_potential != "zero":
                raise ConfigError("mapl.fall_quantile needs reward_mode potential and terminal_potential zero")
        if int(self.fall_quantile_from) < 0:
            raise ConfigError(f"mapl.fall_quantile_from must be >= 0 iterations, got {self.fall_quantile_from!r}")
        if not isinstance(self.round_lag, int) or isinstance(self.round_lag, bool) or self.round_lag < 0:
            raise ConfigError(f"mapl.round_lag must be a whole number of PPO iterations >= 0, got {self.round_lag!r}")
        if int(self.swap_blend) < 0:
            raise ConfigError(f"mapl.swap_blend must be >= 0 iterations, got {self.swap_blend!r}")
        if any(int(n) < 1 for n in self.early_updates):
            raise ConfigError(f"mapl.early_updates must be PPO iteration counts >= 1, got {self.early_updates!r}")
        self.early_updates = sorted({int(n) for n in self.early_updates})
        if self.scorer_inputs not in ("all", "prompt"):
            raise ConfigError(f"scorer_inputs must be 'all' or 'prompt', got {self.scorer_inputs!r}")
        if self.scorer_update not in ("retrain", "finetune"):
            raise ConfigError(f"scorer_update must be 'retrain' or 'finetune', got {self.scorer_update!r}")
        for name in ("votes", "horizon", "states", "buffer_size", "initial_trajectories", "initial_pairs",
                     "update_every", "pairs_per_update", "max_training_pairs", "finetune_epochs"):  # fmt: skip
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"mapl.{name} must be >= 1")
        if self.horizon % self.states:
            raise ConfigError(f"mapl.horizon ({self.horizon}) must be a multiple of mapl.states ({self.states})")
        from mapl.scoring.model import ScorerConfig  # torch: only when a MAPL config is made
        from mapl.scoring.train import ScorerTrainConfig

        # the loop sets the scorer's input width and heads and the round's seed; the rest are typed overrides
        self.scorer = _typed_overrides(
            ScorerConfig, self.scorer, "mapl.scorer", ("input_dim", "objectives", "head_inputs")
        )
        self.scorer_train = _typed_overrides(ScorerTrainConfig, self.scorer_train, "mapl.scorer_train", ("seed",))


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _typed_overrides(cls: type, overrides: dict[str, Any], section: str, set_by_loop: tuple[str, ...]) -> dict:
    """``overrides`` of the dataclass ``cls``, each value in its field's type; ``cls(**overrides)`` must hold."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"{section} must be a mapping of {cls.__name__} fields")
    allowed = sorted(f.name for f in dataclasses.fields(cls) if f.name not in set_by_loop)
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise ConfigError(f"unknown {section} keys {unknown}; valid: {allowed}")
    typed = config_from_dict(cls, overrides, section)  # runs cls's own checks
    return {name: getattr(typed, name) for name in overrides}


def run_size_defaults(num_envs: int) -> dict[str, int]:
    """The initial round's size for a run of ``num_envs`` robots: the paper's L = 1000 trajectories and 500
    pairs from 250 envs up (so both presets keep them), fewer below, so that a small run collects its first
    trajectories in at most four 60-step windows instead of 1000 / num_envs of them."""
    trajectories = max(2, min(1000, 4 * int(num_envs)))
    return {"initial_trajectories": trajectories, "initial_pairs": max(1, min(500, trajectories // 2))}


#: What a run folder written before these settings existed ran with (its config.yaml lacks them).
LEGACY_SETTINGS: dict[str, Any] = {
    "privileged_critic": False, "value_baseline": "none", "terminal_potential": "state", "early_updates": [],
    "fall_quantile": None, "scorer_inputs": "all",
}  # fmt: skip


def mapl_config_from_dict(data: dict[str, Any] | None) -> MaplConfig:
    return config_from_dict(MaplConfig, data, "mapl")


def stored_mapl_config(data: dict[str, Any] | None) -> MaplConfig:
    """The settings of a run's config.yaml: a key it lacks is what that run was started with, not today's default.
    ``lambdas: null`` is from before runs wrote their weights out (2026-12-22), when the presets were the paper's."""
    data = {**LEGACY_SETTINGS, **(data or {})}
    if data.get("lambdas") is None:
        data["lambdas"] = "paper"
    return mapl_config_from_dict(data)


@dataclass
class LLMRewardConfig:
    """Settings of the LLM Reward method (``--set llm_reward.KEY=VALUE``)."""

    objectives: list[str] = field(default_factory=lambda: ["velocity", "stability", "smoothness"])
    objective_files: list[str] = field(default_factory=list)
    objective_params: dict[str, float] = field(default_factory=dict)
    teacher: dict[str, Any] = field(default_factory=lambda: {"kind": "rule"})
    code_file: str | None = None  # a hand-written reward function instead of the LLM's
    max_attempts: int = 4  # the first answer plus up to 3 corrections after error feedback
    reward_mode: str = "score"  # "score": r_t = f(s_t); "potential": r_t = f(s_t) - f(s_{t-1})
    reward_scale: float = 1.0
    call_timeout_s: float = 2.0  # wall-clock limit of one batched call
    memory_mb: int = 1024  # address space the code may add to the sandbox process
    trial_steps: int = 40  # env steps of the initial policy whose state batches test a candidate

    def __post_init__(self) -> None:
        if self.reward_mode not in ("score", "potential"):
            raise ConfigError(f"llm_reward.reward_mode must be 'score' or 'potential', got {self.reward_mode!r}")
        if int(self.max_attempts) < 1 or int(self.trial_steps) < 1:
            raise ConfigError("llm_reward.max_attempts and llm_reward.trial_steps must be >= 1")
        if float(self.call_timeout_s) <= 0 or int(self.memory_mb) < 64:
            raise ConfigError("llm_reward.call_timeout_s must be > 0 and llm_reward.memory_mb >= 64")


def llm_reward_config_from_dict(data: dict[str, Any] | None) -> LLMRewardConfig:
    return config_from_dict(LLMRewardConfig, data, "llm_reward")


# LAPP (Peng et al. 2025), in the MAPL paper's variant without the environment reward, is the MAPL loop with one
# overall preference per pair: the ``lapp`` objective puts LAPP's six criteria in a single prompt, the scorer has a
# single head, pairs are drawn at random from the buffer, the reward model is trained with LAPP's label-noise
# Bradley-Terry loss (e = 0.1) on its FIFO of the 500 newest labelled pairs, and its per-state prediction is the PPO
# reward itself (``reward_mode="score"``; ``potential`` gives the potential-difference variant). Everything else
# (teacher, votes, schedule, resume) is shared with MAPL.
#: MaplConfig values that turn the MAPL loop into LAPP; any of them can still be overridden.
LAPP_DEFAULTS: dict[str, Any] = {
    "objectives": ["lapp"],
    "query": "momq",  # one query for the single objective: the label is called "lapp"
    "pair_sampling": "random",
    "reward_mode": "score",
    "update_every": 100,  # as measured (docs/benchmarks.md); MAPL's own default is 50
    "early_updates": [],  # LAPP as measured; MAPL's own default adds rounds after 10 and 25 iterations
    "scorer_inputs": "all",  # LAPP's one predictor reads the whole state
    "max_training_pairs": 500,
    "scorer_train": {"label_noise": 0.1},
}


@dataclass(frozen=True)
class MethodDefaults:
    """Where a method's settings live in the run config and what it changes in that section's defaults."""

    section: str | None  # "mapl", "llm_reward" or None (the expert has no settings of its own)
    overrides: dict[str, Any] = field(default_factory=dict)


#: ``--method`` name -> its settings; the names are those of ``methods/registry.py``'s METHODS.
METHOD_DEFAULTS: dict[str, MethodDefaults] = {
    "expert": MethodDefaults(None),
    "mapl": MethodDefaults("mapl"),
    "lapp": MethodDefaults("mapl", LAPP_DEFAULTS),
    "llm-reward": MethodDefaults("llm_reward"),
}
