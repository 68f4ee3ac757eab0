"""MAPL (paper Algorithm 1) on RSL-RL: preferences per objective -> multi-head scorer -> potential reward.

``MaplLoop.start`` then ``MaplLoop.train`` are the algorithm, top to bottom:

1. Fill the trajectory buffer B with L trajectories of the initial policy; label pairs; train the scorer.
2. PPO on r_t = sigma(s_t) - sigma(s_{t-1}) for T_P iterations (``RewardWrapper`` gives PPO the learned reward;
   the env's expert reward is still computed and logged).
3. The buffer already holds the newest policy's trajectories (the recorder runs in every env step), so sample
   new pairs from it, label only those, retrain (or fine-tune) the scorer, swap it into the reward; back to 2.
   With ``mapl.round_lag`` N the labelling runs in a thread and the fit in a background process (``round_fit.py``),
   and the swap comes after N more PPO iterations on the last scorer.

A "round" is one scorer update. Its steps are ordered so that a kill at any point resumes cleanly: the
buffer is saved, then the round's trajectories and pairs go to the label store and the round is marked
started, then labels (every reply cached in the store), then the scorer is trained and saved and the round
marked done. ``--resume`` reloads the buffer and the last finished scorer and redoes an unfinished round
from the store's pairs, so no pair is labelled twice and no reply is asked for again.
"""

from __future__ import annotations

import contextlib
import copy
import json
import time
from collections.abc import Iterator
from concurrent.futures import Future
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mapl.config.methods import MaplConfig
from mapl.config.run import RunConfig
from mapl.continuation import ContinuationMismatch, generator_state, set_generator_state
from mapl.errors import ConfigError, MaplError
from mapl.methods.registry import initial_policy_steps
from mapl.methods.round_fit import BackgroundFits, FitJob, fit, in_background
from mapl.objectives.prompts import OVERALL, Query, build_queries
from mapl.objectives.spec import load_objectives
from mapl.rewards.lambdas import aggregation_weights
from mapl.rewards.learned import LearnedReward, critic_width
from mapl.run_folder import RunFolder, write_atomic
from mapl.scoring.model import PreferenceScorer, ScorerConfig, scorer_from
from mapl.scoring.train import PairData, ScorerTrainConfig
from mapl.sim.arrays import Array, cast, host
from mapl.sim.features import STATE_DIM, feature_columns, stack_features
from mapl.store.label_store import LabelStore
from mapl.teachers.labeler import Labeler, LabelSettings, LabelSummary
from mapl.trajectories.buffer import TrajectoryBuffer
from mapl.trajectories.recorder import TrajectoryRecorder

BUFFER_FILE = RunFolder.TRAJECTORIES
STORE_FILE = RunFolder.STORE
SCORER_FILE = f"{RunFolder.CHECKPOINTS}/{RunFolder.SCORER}"
STATE_FILE = RunFolder.MAPL_STATE
BUFFER_SAVE_EVERY = 10  # PPO iterations


@dataclass
class PendingRound:
    """A round labelling and fitting in the background, to be finished after ``install_at`` PPO iterations."""

    round: int
    iteration: int
    pairs: int
    labels: Future[LabelSummary]  # the labelling thread's summary, once it has labelled and submitted the fit
    install_at: int
    started: float = field(default_factory=time.perf_counter)


class MaplLoop:
    """Wires the recorder, buffer, labeler, scorer and learned reward into a ``Trainer``."""

    def __init__(self, trainer, cfg: MaplConfig, resume: bool = False, progress: bool = True):
        self.trainer = trainer
        self.env = env = trainer.env
        self.cfg = cfg
        self.run_dir = Path(trainer.run_dir)
        self.progress = progress
        self.rng = np.random.default_rng([trainer.config.seed, 7])
        self.objectives = load_objectives(cfg.objectives, cfg.objective_files, cfg.objective_params)
        self.queries = build_queries(cfg.query, self.objectives)
        self.label_names = [name for q in self.queries for name in q.outputs]  # one scorer head each
        self.head_inputs = head_inputs(self.queries) if cfg.scorer_inputs == "prompt" else None
        self.lambdas = aggregation_weights(self.label_names, cfg.lambdas, env.cfg.terrain)
        from mapl.teachers.factory import make_teacher

        self.teacher = make_teacher(cfg.teacher)
        self.settings = LabelSettings(votes=cfg.votes, progress=progress)
        self.store = LabelStore.open(self.run_dir / STORE_FILE)
        self.labeler = Labeler(self.store, self.teacher, self.queries, self.settings)
        self.buffer = TrajectoryBuffer(cfg.buffer_size)
        self.state = {"round": -1, "round_done": True, "last_update_iteration": -1}
        self.scorer: PreferenceScorer | None = None
        self.reward: LearnedReward | None = None
        self.last_round: dict[str, Any] = {}
        if resume:
            self._load()
        self.recorder = TrajectoryRecorder(env.num_envs, self.buffer, horizon=cfg.horizon, states=cfg.states,
                                           short_falls=cfg.label_falls)  # fmt: skip
        self._heads_sum: Array = 0.0  # summed per step where the heads are (numpy, or the env's torch device)
        self._heads_sq: Array = 0.0
        # a torch env's record is read where it lives (device views): the recorder copies only finished windows
        self._record_on_device = bool(getattr(getattr(env, "arr", None), "is_torch", False))
        self._reward_sum = 0.0
        self._steps = 0
        env.step_hooks.append(self._on_step)
        trainer.iteration_hooks.append(self._log_reward_stats)
        trainer.iteration_hooks.append(self._save_buffer_now_and_then)
        self._round_writer = None
        self._fits = BackgroundFits()
        if cfg.round_lag:
            self._fits.start()
        self._pending: PendingRound | None = None
        self._cut_short = False

    # ------------------------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Before PPO: the initial round for a new run, or finishing an interrupted round after --resume."""
        if self.scorer is None and self.state["round"] < 0:
            if self.cfg.initial_labels:
                self.import_round()
            else:
                self._collect_initial()
                self.run_round(initial=True)
        elif not self.state["round_done"]:
            print(f"resuming interrupted scorer round {self.state['round']}")
            if self.state["round"] == 0 and self.cfg.initial_labels:
                self.import_round()
            else:
                self.run_round(initial=self.state["round"] == 0, redo=True)
        if self.scorer is None:
            raise MaplError(f"{self.run_dir} has no trained scorer to resume from")
        self._install_reward()

    def _collect_initial(self) -> None:
        """Roll out the initial (stochastic) policy until the buffer holds L trajectories."""
        need = min(self.cfg.initial_trajectories, self.cfg.buffer_size)
        for _ in initial_policy_steps(self.trainer, 50 * self.cfg.horizon):  # the recorder fills the buffer
            if len(self.buffer) >= need:
                break
        if len(self.buffer) < 2:
            raise MaplError("the initial policy produced fewer than 2 trajectories")

    def _on_step(self, env) -> None:
        self.recorder.add(env.record if self._record_on_device else env.state_record)
        if self.reward is not None:
            heads = self.reward.last_heads
            self._heads_sum = self._heads_sum + cast(heads.mean(axis=0), np.float64)
            self._heads_sq = self._heads_sq + cast((heads**2).mean(axis=0), np.float64)
            self._steps += 1

    def train(self, iterations: int, show_progress: bool = True) -> dict[str, float]:
        """Steps 2 and 3 of Algorithm 1 for ``iterations`` PPO iterations: a new round after every T_P-th but the
        last (its labels and fit would train no policy; ``--resume`` runs it first)."""
        trainer = self.trainer
        end = trainer.next_iteration + iterations
        metrics: dict[str, float] = {}
        with trainer.progress_bar(end, show_progress), self._buffer_saved_on_exit():
            if not trainer.stopping:
                self._round_if_due()  # a run stopped between a block's last iteration and its round
            # a signal's stop (trainer.stopping) ends the loop where an earlier ``end`` would have
            while trainer.next_iteration < end and not trainer.stopping:
                stop = min(self._next_round_after(trainer.next_iteration), end)
                if self._pending is not None:
                    stop = min(stop, self._pending.install_at)
                metrics = trainer.train(stop - trainer.next_iteration) or metrics  # PPO on the installed reward
                if self._pending is not None and trainer.next_iteration >= self._pending.install_at:
                    self._install_pending()
                # a round after the last iteration (or a signal's stop) waits for a resume to use it
                if trainer.next_iteration < end and not trainer.stopping:
                    self._round_if_due()
            # a fit still in the background: saved and installed, for what comes next (earlier than a run that had
            # not stopped here would install it, so this stop has no exact continuation)
            self._cut_short = self._pending is not None
            self._install_pending()
        return metrics

    def continuation(self) -> dict[str, Any] | None:
        """The pair sampler's generator, the recorder's partly recorded windows and the reward's per-env history
        (``mapl.continuation``); the buffer, scorer, store and round state are the run's files. None after a stop
        that installed a background fit early."""
        if self._cut_short:
            return None
        return {
            "pairs_rng": generator_state(self.rng),
            "recorder": self.recorder.continuation(),
            "reward": None if self.reward is None else self.reward.continuation(),
        }

    def continue_from(self, part: dict[str, Any]) -> None:
        set_generator_state(self.rng, part["pairs_rng"])
        self.recorder.continue_from(part["recorder"], self.env.record if self._record_on_device else
                                    self.env.state_record)  # fmt: skip
        if (part["reward"] is None) != (self.reward is None):
            raise ContinuationMismatch("the continuation's reward does not match the run's")
        if self.reward is not None:
            self.reward.continue_from(part["reward"])

    @contextlib.contextmanager
    def _buffer_saved_on_exit(self) -> Iterator[None]:
        """Save the buffer however training stops: a resumed run's next round samples the newest policy's
        trajectories, not the ones of the last round's start (which, resumed every T_P iterations, left every
        round a T_P-old buffer: the plane's tracking stalled at 0.62 against 0.95; docs/benchmarks.md)."""
        try:
            yield
        finally:
            self.buffer.save(self.run_dir / BUFFER_FILE)

    def _save_buffer_now_and_then(self, iteration: int) -> None:
        """Every few iterations too (10-40 ms): a run killed outright (SIGKILL, a crash) then resumes
        a buffer at most that old."""
        if (iteration + 1) % BUFFER_SAVE_EVERY == 0:
            self.buffer.save(self.run_dir / BUFFER_FILE)

    def _next_round_after(self, done: int) -> int:
        """The smallest iteration count above ``done`` after which a round is due."""
        every = self.cfg.update_every
        regular = (done // every + 1) * every
        return min([n for n in self.cfg.early_updates if n > done] + [regular])

    def _round_if_due(self) -> None:
        """After the T_P-th iteration of a block, or an early round's: sample, label, fit and install a new scorer
        (once)."""
        done = self.trainer.next_iteration
        if not (done and self._next_round_after(done - 1) == done):
            return
        self._install_pending()  # one fit at a time: the last one is installed before the next round
        if done - 1 > self.state["last_update_iteration"]:
            if self.cfg.round_lag:
                self.run_round(iteration=done - 1, install_at=done + self.cfg.round_lag)
            else:
                self.run_round(iteration=done - 1)
                self._install_reward()

    # ------------------------------------------------------------------------------------- one round
    def run_round(self, iteration: int = -1, initial: bool = False, redo: bool = False,
                  install_at: int | None = None) -> dict[str, Any]:  # fmt: skip
        """Sample (or, when redoing, reload) pairs, label them, train the scorer and save everything.

        ``install_at``: label in a thread and fit in the background process, and finish the round when PPO has done
        that many iterations (``_install_pending``); the return is then empty."""
        if redo:
            rnd = self.state["round"]
            pair_ids, _, _ = self.store.pairs(round=rnd)
            iteration = self.state.get("iteration", iteration)
        else:
            rnd = self.state["round"] + 1
            self.buffer.save(self.run_dir / BUFFER_FILE)
            n = self.cfg.initial_pairs if initial else self.cfg.pairs_per_update
            pairs = self._sample_pairs(n)
            self.store.add_trajectories(self.buffer.get(np.unique(pairs)), source=f"round {rnd}")
            pair_ids = self.store.add_pairs(pairs[:, 0], pairs[:, 1], round=rnd)
            self.state = {"round": rnd, "round_done": False, "iteration": iteration,
                          "last_update_iteration": self.state["last_update_iteration"]}  # fmt: skip
            self._save_state()
        if install_at is not None:
            # the scorers and the buffer's states as they are now, and a fresh scorer's weights drawn from torch's
            # generator now, before PPO's next draws: the fit that labelling in place would give
            job = self._fit_job(background=True)
            labels = in_background(lambda: self._label_and_submit(pair_ids, job), name=f"mapl-round-{rnd}-labels")
            self._pending = PendingRound(rnd, iteration, len(pair_ids), labels, install_at)
            return {}
        summary = _checked(self.labeler.label(pair_ids), rnd)
        scorer, result = fit(self._fit_job(self._training_pairs(self.store)), progress=self.progress)
        return self._finish_round(rnd, iteration, len(pair_ids), summary, scorer, result)

    def _label_and_submit(self, pair_ids: np.ndarray, job: FitJob) -> LabelSummary:
        """In the labelling thread, on its own connection to the store: label the round's pairs, then hand the fit
        its training pairs and submit it. The main thread leaves the teacher and the store alone meanwhile."""
        with LabelStore.open(self.run_dir / STORE_FILE) as store:
            summary = Labeler(store, self.teacher, self.queries, replace(self.settings, progress=False)).label(pair_ids)
            data = self._training_pairs(store)
        self._fits.submit(replace(job, data=_enough_pairs(data)))
        return summary

    def _install_pending(self) -> None:
        """Take the background fit (if any), finish its round and install its scorer."""
        pending, self._pending = self._pending, None
        if pending is None:
            return
        waited = time.perf_counter()
        summary = _checked(pending.labels.result(), pending.round)  # the thread's errors are raised here
        labels_waited = time.perf_counter() - waited
        if labels_waited > 1.0:
            self._say_the_lag_was_short(pending, summary.seconds, labels_waited, ran=waited - pending.started)
        scorer, result = self._fits.take()
        result |= {"wait_seconds": time.perf_counter() - waited, "labels_wait_seconds": labels_waited}
        self._finish_round(pending.round, pending.iteration, pending.pairs, summary, scorer, result)
        self._install_reward()

    def _say_the_lag_was_short(self, pending: PendingRound, labelling: float, waited: float, ran: float) -> None:
        started = pending.iteration + 1  # PPO iterations done when the round began
        iterations = self.trainer.next_iteration - started
        need = int(np.ceil(labelling * max(iterations, 1) / max(ran, 1e-6)))
        gap = self._next_round_after(started) - started  # a round is installed at the next one's start at the latest
        hint = f"a round_lag of about {need} would hide them"
        if need > gap:
            hint = (f"hiding them takes about {need} iterations, more than the {gap} to the next round: more "
                    "requests in flight (--llm-concurrency) would")  # fmt: skip
        print(f"  PPO waited {waited:.0f} s for round {pending.round}'s labels ({labelling:.0f} s of labelling, "
              f"{ran:.0f} s of PPO in {iterations} iterations); {hint}")  # fmt: skip

    def _finish_round(self, rnd: int, iteration: int, pairs: int, summary, scorer: PreferenceScorer,
                      result: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
        self._keep_scorer(scorer)
        self.state.update(round_done=True, last_update_iteration=iteration)
        self._save_state()
        installed = self.trainer.next_iteration
        self.last_round = {"round": rnd, "pairs": int(pairs), "labels": summary.as_dict(), **result,
                           "installed_after": installed}  # fmt: skip
        self._log_round(iteration, summary)
        with RunFolder(self.run_dir).rounds.open("a") as fh:
            fh.write(json.dumps({"iteration": iteration, **self.last_round}) + "\n")
        return self.last_round

    def import_round(self) -> dict[str, Any]:
        """Round 0 from another store's labelled pairs (people's labels among them): no rollout, no teacher.

        The pairs, their trajectories and every label for this run's objectives are copied into the run's store
        (once: a resumed round finds them there); this run's own trajectories are numbered after them.
        """
        path = Path(str(self.cfg.initial_labels))
        if not path.is_file():
            raise ConfigError(f"--initial-labels {path}: no label store there")
        self.state = {"round": 0, "round_done": False, "iteration": -1, "last_update_iteration": -1}
        self._save_state()
        pair_ids, _, _ = self.store.pairs(round=0)
        if not len(pair_ids):
            with LabelStore.open(path) as source:
                pair_ids = self.store.import_labelled(source, self.label_names, round=0)
        stored = self.store.trajectory_ids()
        self.buffer.next_id = max(self.buffer.next_id, int(stored.max()) + 1 if len(stored) else 0)
        self.buffer.save(self.run_dir / BUFFER_FILE)
        print(f"initial round: {len(pair_ids)} labelled pairs from {path}")
        scorer, result = fit(self._fit_job(self._training_pairs(self.store)), progress=self.progress)
        self._keep_scorer(scorer)
        self.state.update(round_done=True)
        self._save_state()
        self.last_round = {"round": 0, "pairs": int(len(pair_ids)), "imported_from": str(path), **result}
        self._log_round(-1, None)
        return self.last_round

    def _sample_pairs(self, n: int) -> np.ndarray:
        """(n, 2) trajectory ids. "matched": each anchor's partner is one of its nearest neighbours in mean
        command, so a preference reflects the robot's behaviour rather than the (uncontrollable) command: with
        random pairs of an initial policy that barely moves, "better tracking" just means "smaller command"."""
        if self.cfg.pair_sampling == "random":
            return self.buffer.sample_pairs(n, self.rng)
        batch = self.buffer.all()
        cmd = batch.features["commands"].mean(axis=1)  # (N, 3)
        k = min(self.cfg.match_neighbours, len(batch) - 1)
        anchors = self.rng.integers(0, len(batch), size=n)
        dist = np.linalg.norm(cmd[anchors, None, :] - cmd[None, :, :], axis=2)
        dist[np.arange(n), anchors] = np.inf
        nearest = np.argpartition(dist, k - 1, axis=1)[:, :k]
        partner = nearest[np.arange(n), self.rng.integers(0, k, size=n)]
        return np.stack([batch.ids[anchors], batch.ids[partner]], axis=1)

    def _training_pairs(self, store: LabelStore) -> PairData:
        data = store.preference_data(self.label_names, query=self.cfg.query)
        keep = slice(max(0, len(data) - self.cfg.max_training_pairs), None)
        a = stack_features({k: v[keep] for k, v in data.a.items()})
        b = stack_features({k: v[keep] for k, v in data.b.items()})
        soft = bool(self.cfg.scorer_train.get("soft_labels", False))
        targets = (data.soft if soft else data.label)[keep]
        return PairData(np.stack([a, b], axis=1), targets.astype(np.float32))

    def _fit_job(self, data: PairData | None = None, background: bool = False) -> FitJob:
        """The round's fit on ``data``; without it, on pairs given later (``replace(job, data=...)``), and the
        heads' scale set on the buffer's states of now. ``background``: the fit shares the cores with PPO."""
        data = _enough_pairs(data) if data is not None else PairData(np.zeros((0, 2, 0, STATE_DIM)), np.zeros((0, 0)))
        warm = self.scorer is not None and self.cfg.scorer_update == "finetune"
        if warm:
            start = copy.deepcopy(self.scorer)
        else:
            scorer_cfg = {"input_dim": STATE_DIM, "objectives": self.label_names, "head_inputs": self.head_inputs,
                          **self.cfg.scorer}  # fmt: skip
            start = PreferenceScorer(ScorerConfig(**scorer_cfg))
        train_cfg = ScorerTrainConfig(**{"seed": int(self.state["round"]), **self.cfg.scorer_train})
        if warm:
            train_cfg = replace(train_cfg, epochs=int(self.cfg.finetune_epochs))
        # the head scale is set on the states the policy visits; an imported round has only its pairs' states
        states = stack_features(self.buffer.all().features) if len(self.buffer) else data.states
        # resolved here, so that a fit gives the same bits in this process or the worker: on the run's threads, or on
        # one beside PPO, as the lag was measured (shards step together, at the pace of whichever PPO holds up)
        train_cfg = replace(train_cfg, threads=train_cfg.shards(1 if background else self.trainer.update_threads))
        return FitJob(start, self.scorer, data, states.reshape(-1, STATE_DIM), train_cfg, warm, self.lambdas,
                      self.cfg.normalise_heads)  # fmt: skip

    def _keep_scorer(self, scorer: PreferenceScorer) -> None:
        self.scorer = scorer
        path = self.run_dir / SCORER_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save({"config": asdict(scorer.cfg), "state_dict": scorer.state_dict(), "round": self.state["round"]},
                   tmp)  # fmt: skip
        tmp.replace(path)

    def _install_reward(self) -> None:
        if self.reward is None:
            interval = self.cfg.horizon // self.cfg.states
            # with the potential as the critic's baseline, the rewards telescope with the potentials it sees
            boundary = "critic" if self.cfg.value_baseline == "potential" else "paper"
            gamma = float(self.trainer.config.train["algorithm"]["gamma"])
            cfg = self.cfg
            self.reward = LearnedReward(self.scorer, self.lambdas, self.env.num_envs, interval, cfg.reward_mode,
                                        cfg.reward_scale, cfg.terminal_potential, boundary, gamma,
                                        cfg.normalise_heads, cfg.reward_offset,
                                        threads=self.trainer.update_threads, device=self.env.device,
                                        space=getattr(self.env, "arr", None),
                                        precision=cfg.reward_precision)  # fmt: skip
            self.env.reward = self.reward
            if self.cfg.privileged_critic:
                self.env.critic_inputs = self.reward.critic_inputs
        else:
            self.reward.swap_scorer(self.scorer, self.cfg.swap_blend * self.trainer.steps_per_iter)
        installed_at = self.state["last_update_iteration"] + 1  # PPO iterations before this scorer's round
        fall = self.cfg.fall_quantile if installed_at >= self.cfg.fall_quantile_from else None
        if (self.cfg.reward_floor is not None or self.cfg.fall_quantile is not None) and len(self.buffer):
            states = stack_features(self.buffer.all().features).reshape(-1, STATE_DIM)  # the scorer's normalisation
            self.reward.set_floor(states, self.cfg.reward_floor)
            self.reward.set_fall_potential(states, fall)

    # ------------------------------------------------------------------------------------- persistence
    def _save_state(self) -> None:
        write_atomic(self.run_dir / STATE_FILE, json.dumps(self.state))

    def _load(self) -> None:
        state_path = self.run_dir / STATE_FILE
        if state_path.is_file():
            self.state = json.loads(state_path.read_text())
        buffer_path = self.run_dir / BUFFER_FILE
        if buffer_path.is_file():
            self.buffer = TrajectoryBuffer.load(buffer_path, capacity=self.cfg.buffer_size)
        scorer_path = self.run_dir / SCORER_FILE
        if scorer_path.is_file():
            self.scorer = load_scorer(scorer_path)

    # ------------------------------------------------------------------------------------- logging
    def _writer(self):
        return self.trainer.runner.logger.writer

    def _rounds_writer(self):
        """Rounds run between RSL-RL's learn() calls, when its writer is closed: they get their own event file."""
        if self._round_writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._round_writer = SummaryWriter(log_dir=str(self.run_dir), filename_suffix=".rounds")
        return self._round_writer

    def _log_round(self, iteration: int, summary) -> None:
        writer = self._rounds_writer()
        step = max(iteration, 0)
        acc = self.last_round.get("val_accuracy", {})
        line = ", ".join(f"{k} {v:.2f}" for k, v in acc.items())
        print(f"scorer round {self.last_round['round']}: {self.last_round['pairs']} pairs, held-out accuracy {line}")
        for name, value in acc.items():
            writer.add_scalar(f"Scorer/val_accuracy_{name}", value, step)
        writer.add_scalar("Scorer/final_loss", self.last_round["final_loss"], step)
        for key in ("swap_sigma_corr", "swap_sigma_change"):
            if key in self.last_round:
                writer.add_scalar(f"Scorer/{key}", self.last_round[key], step)
        if "swap_sigma_corr" in self.last_round:
            print(f"  sigma after the swap: correlation {self.last_round['swap_sigma_corr']:.3f} with the old one, "
                  f"RMS change {self.last_round['swap_sigma_change']:.2f} old spreads")  # fmt: skip
        counts = self.store.counts()
        for key, value in counts.items():
            writer.add_scalar(f"Labels/{key}", value, step)
        for key, value in self.teacher.usage().items():
            if isinstance(value, int | float):
                writer.add_scalar(f"Teacher/{key}", value, step)

    def _log_reward_stats(self, iteration: int) -> None:
        writer = self._writer()
        if writer is None or not self._steps:
            return
        mean = host(self._heads_sum) / self._steps
        std = np.sqrt(np.maximum(host(self._heads_sq) / self._steps - mean**2, 0.0))
        for k, name in enumerate(self.label_names):
            writer.add_scalar(f"LearnedReward/{name}_mean", mean[k], iteration)
            writer.add_scalar(f"LearnedReward/{name}_std", std[k], iteration)
        self._heads_sum = self._heads_sq = 0.0
        self._steps = 0

    def close(self) -> None:
        self._fits.close()
        if self._round_writer is not None:
            self._round_writer.close()
        self.store.close()


def _checked(summary: LabelSummary, rnd: int) -> LabelSummary:
    """A round's labelling summary, after stopping the run if the teacher refused it (a key or model that will not
    work on the next round either), or saying so if it stopped early otherwise (a budget spent)."""
    if summary.refused:
        raise MaplError(f"the teacher stopped round {rnd}: {summary.stopped} (--resume redoes the round)")
    if summary.stopped:
        print(f"  labelling stopped early ({summary.stopped}): round {rnd} trains on the pairs labelled so far")
    return summary


def _enough_pairs(data: PairData) -> PairData:
    if len(data) < 2:
        raise MaplError("fewer than 2 labelled pairs: the teacher failed on every batch (see the label summary)")
    return data


def privileged_critic_width(config: RunConfig) -> int:
    """Columns a run's critic sees beyond the env's own (0 without ``mapl.privileged_critic``)."""
    cfg = config.mapl
    if cfg is None or not cfg.privileged_critic:
        return 0
    return critic_width(sum(len(q.outputs) for q in queries_of(cfg)))


def queries_of(cfg: MaplConfig) -> list[Query]:
    """The prompts a MAPL config asks its teacher, in scorer-head order."""
    return build_queries(cfg.query, load_objectives(cfg.objectives, cfg.objective_files, cfg.objective_params))


def head_inputs(queries: list[Query]) -> list[list[int]]:
    """Per scorer head (``queries``' outputs in order), the state-vector columns of the features its prompt shows."""
    inputs = []
    for query in queries:
        for name in query.outputs:
            shown = query.fields if name == OVERALL else next(o for o in query.objectives if o.name == name).fields
            inputs.append(feature_columns([f.feature for f in shown]))
    return inputs


def load_scorer(path: Path) -> PreferenceScorer:
    """A saved scorer (weights only: ``torch.load(weights_only=True)``)."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
        return scorer_from((data["config"], data["state_dict"]))
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise MaplError(f"{path} is not a loadable mapl scorer: {exc}") from None
