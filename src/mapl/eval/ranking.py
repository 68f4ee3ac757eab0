"""Ranking accuracy of the preference-query strategies against the expert reward (the paper's Table II).

Trajectories (H = 60 steps downsampled to M = 6 states) are cut by the existing :class:`TrajectoryRecorder`;
an env step hook, :class:`ExpertWindows`, keeps every expert term's scaled per-step value in a ring of the same H
slots, so when the recorder emits a window the term sums over exactly that window's steps are taken with it.
Windows cut by a reset are dropped by the recorder and so never get sums. A strategy's labels are then compared
with the preference the expert reward implies:

- SOSQ (``overall`` label) and LAPP (``lapp`` label), single rankings: against the full expert reward, the sum of
  every term of the paper's Table I. Legged Gym's clip of each step's total at zero is a training device, not
  part of the linear combination the table defines, so it is not applied here.
- MOSQ and MOMQ (MAPL), one ranking per objective: against the expert reward split into three parts.

The paper says only that "the complete expert reward function is decomposed into three components
corresponding to velocity, stability, and smoothness", so every term goes to exactly one part (:data:`EXPERT_SPLIT`):

- velocity = tracking_lin_vel + tracking_ang_vel + feet_air_time. The tracking kernels are the objective itself.
  feet_air_time is the gait term; of the three prompts only the velocity prompt shows the foot contacts and
  judges the gait (diagonal trot, a conditional criterion), and Legged Gym pays the term only while a non-zero
  velocity is commanded: it rewards stepping to execute the command.
- stability = lin_vel_z + ang_vel_xy: the stability prompt's "minimal vertical motion" and "roll and pitch
  angular velocities should remain small". Its base-height rule has no expert counterpart (Table I has no height
  or orientation term), so height plays no part in the reference.
- smoothness = torques + dof_acc + action_rate + collision + dof_pos_limits: "the smoothness of control
  signals". action_rate is the prompt's action change (squared here, absolute in the prompt), collision
  (thigh/calf contact) is the expert term closest to the prompt's stumbles, and torques, joint accelerations
  and joint-limit violations price how hard the joints are driven, not where the base goes.

Ties and failures (:func:`agreement`): the expert prefers neither trajectory when
``|R_1 - R_0| <= tolerance * max(|R_0|, |R_1|)`` (default tolerance 0: exact equality only). A label agrees when
it equals the expert preference, so an "equal" label (also what a vote tie such as 1-1-1 gives) counts as a
disagreement unless the expert difference is within the tolerance, and a side counts as a disagreement on an
expert tie. A pair without a label (the teacher gave no usable answer in any sample) is left out of the accuracy
and counted as failed.
"""

from __future__ import annotations

import contextlib
import copy
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mapl.objectives.prompts import OVERALL, build_queries
from mapl.objectives.spec import load_objectives
from mapl.sim.arrays import host, namespace
from mapl.store.label_store import LabelStore
from mapl.teachers.labeler import Labeler, LabelSettings, LabelSummary
from mapl.trajectories.buffer import TrajectoryBuffer
from mapl.trajectories.recorder import DEFAULT_HORIZON, DEFAULT_STATES, TrajectoryBatch, TrajectoryRecorder

#: objective -> the expert terms (Table I) whose sum is that objective's ground truth.
EXPERT_SPLIT: dict[str, tuple[str, ...]] = {
    "velocity": ("tracking_lin_vel", "tracking_ang_vel", "feet_air_time"),
    "stability": ("lin_vel_z", "ang_vel_xy"),
    "smoothness": ("torques", "dof_acc", "action_rate", "collision", "dof_pos_limits"),
}
OBJECTIVES = tuple(EXPERT_SPLIT)
COLUMNS = (OVERALL, *OBJECTIVES)  # the table's columns; "overall" is the full expert reward


@dataclass(frozen=True)
class Strategy:
    """A row of Table II: the query strategy, the objectives it asks, and per label the expert reference."""

    name: str
    title: str
    query: str
    objectives: tuple[str, ...]
    references: dict[str, str]  # label name -> column (an objective of EXPERT_SPLIT, or "overall")


STRATEGIES: dict[str, Strategy] = {
    s.name: s
    for s in (
        Strategy("sosq", "SOSQ", "sosq", OBJECTIVES, {OVERALL: OVERALL}),
        Strategy("mosq", "MOSQ", "mosq", OBJECTIVES, {o: o for o in OBJECTIVES}),
        Strategy("momq", "MOMQ (MAPL)", "momq", OBJECTIVES, {o: o for o in OBJECTIVES}),
        Strategy("lapp", "LAPP", "momq", ("lapp",), {"lapp": OVERALL}),
    )
}

#: The paper's Table II: (strategy, column) -> ranking accuracy.
PAPER_ACCURACY: dict[tuple[str, str], float] = {
    ("sosq", OVERALL): 0.63,
    ("mosq", "velocity"): 0.67,
    ("mosq", "stability"): 0.67,
    ("mosq", "smoothness"): 0.98,
    ("momq", "velocity"): 0.88,
    ("momq", "stability"): 0.76,
    ("momq", "smoothness"): 0.98,
    ("lapp", OVERALL): 0.68,
}


# --- the expert reference --------------------------------------------------------------------------------


def expert_parts(term_sums: dict[str, np.ndarray], split: dict[str, tuple[str, ...]] = EXPERT_SPLIT):
    """Per-trajectory expert reward of each objective and ``overall`` (all terms) from per-term sums.

    Every term present must belong to exactly one objective (the decomposition is complete); terms of the
    split that are absent (a zero scale) count as 0.
    """
    owners = [t for terms in split.values() for t in terms]
    if len(owners) != len(set(owners)):
        raise ValueError("an expert term is assigned to two objectives")
    orphans = sorted(set(term_sums) - set(owners))
    if orphans:
        raise ValueError(f"expert terms {orphans} belong to no objective of the split")
    shape = np.shape(next(iter(term_sums.values())))
    zero = np.zeros(shape)
    parts = {name: sum((term_sums.get(t, zero) for t in terms), zero) for name, terms in split.items()}
    parts[OVERALL] = sum(term_sums.values(), zero)
    return parts


def reassign(split: dict[str, tuple[str, ...]], moves: dict[str, str]) -> dict[str, tuple[str, ...]]:
    """``split`` with each term of ``moves`` (term -> objective) moved to that objective."""
    known = {t for terms in split.values() for t in terms}
    for term, objective in moves.items():
        if term not in known or objective not in split:
            raise ValueError(
                f"cannot assign {term!r} to {objective!r} (terms: {sorted(known)}; objectives: {list(split)})"
            )
    out = {name: tuple(t for t in terms if t not in moves) for name, terms in split.items()}
    for term, objective in moves.items():
        out[objective] += (term,)
    return out


def expert_preference(r0: np.ndarray, r1: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """The expert's y per pair: 0 when trajectory 0 earns more, 1 when trajectory 1 does, 0.5 within tolerance."""
    r0, r1 = np.asarray(r0, np.float64), np.asarray(r1, np.float64)
    d = r1 - r0
    tie = np.abs(d) <= tolerance * np.maximum(np.abs(r0), np.abs(r1))
    return np.where(tie, 0.5, np.where(d > 0, 1.0, 0.0))


def agreement(labels: np.ndarray, expert: np.ndarray) -> dict[str, Any]:
    """How often labels y (NaN: no label) equal the expert's y; returns counts and the accuracy."""
    labels, expert = np.asarray(labels, np.float64), np.asarray(expert, np.float64)
    labeled = ~np.isnan(labels)
    agree = labeled & (labels == expert)
    n = int(labeled.sum())
    return {
        "accuracy": float(agree.sum() / n) if n else None,
        "agree": int(agree.sum()),
        "labeled": n,
        "failed": int((~labeled).sum()),
        "equal_answers": int((labeled & (labels == 0.5)).sum()),
        "expert_ties": int((expert == 0.5).sum()),
    }


# --- rollout ---------------------------------------------------------------------------------------------


class ExpertWindows:
    """An env step hook: records trajectories with a :class:`TrajectoryRecorder` and, for each, the sum of every
    expert term over the same H steps (``ids``, ``sums`` of shape (n, terms), in emission order)."""

    def __init__(
        self,
        num_envs: int,
        terms: Sequence[str],
        buffer: TrajectoryBuffer,
        horizon: int = DEFAULT_HORIZON,
        states: int = DEFAULT_STATES,
    ) -> None:
        self.terms = tuple(terms)
        self.buffer = buffer
        self.horizon = horizon
        self._ring = np.zeros((num_envs, horizon, len(self.terms)))
        self._t = 0
        self._ids: list[np.ndarray] = []
        self._sums: list[np.ndarray] = []
        self.recorder = TrajectoryRecorder(num_envs, self, horizon=horizon, states=states, keep_steps=False)

    def __call__(self, env: Any) -> None:
        last = env.reward_fn.last_terms
        # the recorder's ring and this one advance together, so the recorder's window of an env is this ring's row
        terms = [last[t] for t in self.terms]
        xp = namespace(terms[0])  # a torch env's terms come over in one copy
        self._ring[:, self._t % self.horizon] = host(xp.stack(terms, axis=1))
        self._t += 1
        self.recorder.add(env.state_record)

    def extend(self, features, meta, horizon: int, steps=None, qpos=None) -> np.ndarray:
        """The recorder's sink: stores the trajectories and takes their term sums."""
        ids = self.buffer.extend(features, meta, horizon, steps, qpos)
        self._ids.append(ids)
        self._sums.append(self._ring[meta["env"]].sum(axis=1))
        return ids

    def __len__(self) -> int:
        return len(self.buffer)

    @property
    def ids(self) -> np.ndarray:
        return np.concatenate(self._ids) if self._ids else np.zeros(0, np.int64)

    @property
    def sums(self) -> np.ndarray:
        return np.concatenate(self._sums) if self._sums else np.zeros((0, len(self.terms)))


def noisy_policy(
    base: Callable[[Any], torch.Tensor], num_envs: int, max_noise: float, seed: int
) -> tuple[Callable[[Any], torch.Tensor], np.ndarray]:
    """``base`` plus Gaussian action noise of a per-env std drawn uniformly from [0, max_noise].

    Mixing calm and noisy envs gives pairs that differ in smoothness and stability, not only in their commands;
    with the fresh actor (initial std 1.0) and ``max_noise`` 1 the envs span its deterministic to its sampled output.
    """
    gen = torch.Generator().manual_seed(seed)
    scale = torch.rand(num_envs, 1, generator=gen) * max_noise

    def act(obs: Any) -> torch.Tensor:
        with torch.inference_mode():
            a = base(obs)
            return a + (scale * torch.randn(a.shape, generator=gen)).to(a.device)  # the CPU draws on any device

    return act, scale[:, 0].numpy().copy()


def initial_policy(env: Any, seed: int, train_cfg: dict | None = None) -> Callable[[Any], torch.Tensor]:
    """The deterministic output of a freshly initialised RSL-RL actor (the MAPL loop's initial policy)."""
    from rsl_rl.runners import OnPolicyRunner

    from mapl.config.ppo import make_train_config

    torch.manual_seed(seed)
    cfg = copy.deepcopy(train_cfg) if train_cfg else make_train_config("cpu")
    with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):  # RSL-RL prints the networks
        runner = OnPolicyRunner(env, cfg, log_dir=None, device=str(env.device))
    return runner.get_inference_policy(device=str(env.device))


def roll_out(
    env: Any,
    policy: Callable[[Any], torch.Tensor],
    wanted: int,
    horizon: int = DEFAULT_HORIZON,
    states: int = DEFAULT_STATES,
    first_id: int = 0,
    warmup: int = 0,
    max_steps: int | None = None,
    progress: bool = False,
) -> tuple[TrajectoryBatch, np.ndarray, tuple[str, ...]]:
    """Step ``env`` ``warmup`` steps unrecorded, then until ``wanted`` trajectories are recorded; returns them,
    their per-term sums (n, terms) and the term names. Stops after ``max_steps`` (default 50 H) with what it has."""
    from tqdm import tqdm

    terms = tuple(env.reward_term_names())
    buffer = TrajectoryBuffer(wanted + env.num_envs, first_id=first_id)
    windows = ExpertWindows(env.num_envs, terms, buffer, horizon, states)
    max_steps = max_steps or 50 * horizon
    obs = env.get_observations()
    bar = tqdm(total=wanted, unit="traj", desc="rollout", disable=not progress, dynamic_ncols=True)
    try:
        with torch.inference_mode():
            for _ in range(warmup):
                obs, _, _, _ = env.step(policy(obs))
            env.step_hooks.append(windows)
            for _ in range(max_steps):
                if len(windows) >= wanted:
                    break
                obs, _, _, _ = env.step(policy(obs))
                bar.update(min(len(windows), wanted) - bar.n)
    finally:
        bar.close()
        if windows in env.step_hooks:
            env.step_hooks.remove(windows)
    return buffer.all(), windows.sums, terms


def choose_pairs(commands: np.ndarray, pairs: int, rng: np.random.Generator, pairing: str = "random") -> np.ndarray:
    """(pairs, 2) positions into the pool. ``random``: disjoint pairs, uniformly. ``matched``: each anchor's partner
    is drawn from its 5 nearest other trajectories in mean command (as the MAPL loop samples)."""
    n = len(commands)
    if n < 2 * pairs:
        raise ValueError(f"{n} trajectories cannot make {pairs} disjoint pairs")
    order = rng.permutation(n)
    if pairing == "random":
        return order[: 2 * pairs].reshape(pairs, 2)
    if pairing != "matched":
        raise ValueError(f"unknown pairing {pairing!r}")
    anchors, pool = order[:pairs], order[pairs:]
    k = min(5, len(pool))
    dist = np.linalg.norm(commands[anchors, None, :] - commands[None, pool, :], axis=2)
    nearest = np.argpartition(dist, k - 1, axis=1)[:, :k]
    partner = pool[nearest[np.arange(pairs), rng.integers(0, k, size=pairs)]]
    return np.stack([anchors, partner], axis=1)


# --- labels and scores -----------------------------------------------------------------------------------


def label_strategy(
    store: LabelStore, teacher: Any, strategy: Strategy, pair_ids: np.ndarray, settings: LabelSettings
) -> tuple[dict[str, np.ndarray], LabelSummary]:
    """Label ``pair_ids`` under ``strategy``; returns per label name the y of each pair (NaN: none) and the summary.

    Labels are re-voted (``overwrite``) from the store's cached replies, so they always reflect this teacher and
    K, at no cost for replies already stored; only labels written by this call are read back.
    """
    objectives = load_objectives(list(strategy.objectives))
    queries = build_queries(strategy.query, objectives)
    settings = LabelSettings(**{**settings.__dict__, "overwrite": True})
    started = time.time()
    summary = Labeler(store, teacher, queries, settings).label(pair_ids)
    pos = {int(p): i for i, p in enumerate(pair_ids)}
    out = {name: np.full(len(pair_ids), np.nan) for name in strategy.references}
    for row in store.labels():
        if (
            row["query"] == strategy.query
            and row["model"] == teacher.model
            and row["objective"] in out
            and row["pair_id"] in pos
            and row["created"] >= started
        ):
            out[row["objective"]][pos[row["pair_id"]]] = row["label"]
    return out, summary


def score_strategy(
    strategy: Strategy, labels: dict[str, np.ndarray], parts0: dict, parts1: dict, tolerance: float = 0.0
) -> dict[str, dict[str, Any]]:
    """Per column of the table that ``strategy`` fills: :func:`agreement` of its labels, plus the paper's number."""
    out = {}
    for name, column in strategy.references.items():
        expert = expert_preference(parts0[column], parts1[column], tolerance)
        out[column] = agreement(labels[name], expert) | {"paper": PAPER_ACCURACY.get((strategy.name, column))}
    return out


def format_table(results: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    """Rows strategy x column: "measured (paper)", "x" where the strategy gives no such ranking."""
    width = 16
    lines = ["strategy".ljust(13) + "".join(c.capitalize().ljust(width) for c in COLUMNS)]
    for name, cells in results.items():
        row = STRATEGIES[name].title.ljust(13)
        for column in COLUMNS:
            cell = cells.get(column)
            if cell is None:
                row += "x".ljust(width)
                continue
            acc = "n/a" if cell["accuracy"] is None else f"{100 * cell['accuracy']:.0f}%"
            paper = "" if cell["paper"] is None else f" ({100 * cell['paper']:.0f}%)"
            row += (acc + paper).ljust(width)
        lines.append(row.rstrip())
    return lines
