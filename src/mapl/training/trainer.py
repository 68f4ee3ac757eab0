"""PPO training of a policy on the Go2 env with RSL-RL: run folder, metrics, checkpoints, resume, progress.

RSL-RL's runner has no callbacks, so the trainer wraps the one call it makes per iteration, the PPO update:
when it returns, the iteration is finished, its metrics (gathered from the env's steps) are written and
``checkpoints/latest.pt`` is replaced. A killed run therefore loses at most the iteration in flight.
``train(n)`` may be called again and again (a method's loop runs PPO in blocks between its own work); the
iteration count, the progress bar and the metrics file carry on across calls.

A run that stops at an iteration's end also leaves its continuation (``mapl.continuation``: the envs
mid-episode, the generators, the method's own state), and ``--resume`` from that iteration goes on exactly as
the run would have; without one (a run killed mid-iteration) every env starts a new episode. A SIGINT or
SIGTERM inside ``stop_signals.installed()`` makes such a stop of any run (``training.stopping``): ``train``
returns before the next iteration, wrapping the policy's first action of each iteration to leave ``learn``.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import io
import random
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner
from tqdm import tqdm

from mapl.config.run import RunConfig
from mapl.continuation import (
    ContinuationMismatch,
    generator_states,
    read_continuation,
    set_generator_states,
    write_continuation,
)
from mapl.errors import MaplError
from mapl.run_folder import RunFolder, write_atomic
from mapl.scoring.train import torch_threads
from mapl.sim.arrays import as_float
from mapl.sim.locomotion import LocomotionEnv
from mapl.training import run_dir as rd
from mapl.training.checkpoints import load_into_runner, save_checkpoint
from mapl.training.minibatches import gather_once
from mapl.training.stopping import StopSignals

# Policy inference during collection is a few small matmuls (identical results on 1 or 2 threads); a second
# torch thread would only compete with MuJoCo's rollout threads for the two cores.
COLLECTION_THREADS = 1

METRIC_FIELDS = (
    "iteration",
    "env_steps",
    "wall_time_s",
    "lin_vel_tracking",
    "ang_vel_tracking",
    "lin_vel_tracking_weighted",
    "ang_vel_tracking_weighted",
    "terrain_level",
    "base_height",
    "expert_reward",
    "falls_per_min",  # terminations that are not time-outs, per robot-minute of simulated time
    "faults",
    "reward_mean",  # the reward PPO saw (per step, over the iteration's rollout)
    "reward_std",
    "value_loss",
    "explained_variance",  # of the critic's values for the rollout's returns, before the update
)


class _StopHere(Exception):
    """Raised out of RSL-RL's ``learn`` at an iteration's start when a stop was asked for."""


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class IterationMetrics:
    """Per-iteration averages of the paper's tracking metrics, accumulated in the env's step hook."""

    def __init__(self, num_rows: int, weighted: bool):
        self.num_rows, self.weighted = num_rows, weighted
        self.reset()

    def reset(self) -> None:
        self.sums = dict.fromkeys(METRIC_FIELDS[3:-1], 0.0)
        self.steps = 0

    def update(self, env: LocomotionEnv) -> None:
        """Add this step's means; on a torch env they stay 0-d tensors on its device until ``means``."""
        metrics = env.metrics
        lin, ang = metrics["lin_vel_tracking"], metrics["ang_vel_tracking"]
        weight = (env.level_mirror + 1) / self.num_rows if self.weighted else 1.0
        step = {
            "lin_vel_tracking": lin.mean(),
            "ang_vel_tracking": ang.mean(),
            "lin_vel_tracking_weighted": (lin * weight).mean(),
            "ang_vel_tracking_weighted": (ang * weight).mean(),
            "terrain_level": env.terrain_levels.mean(),
            "base_height": env.base_height.mean(),
            "expert_reward": metrics["expert_reward"].mean(),
            "falls_per_min": as_float(metrics["fell"]).mean() * 60.0 / env.cfg.policy_dt,
        }
        for name, value in step.items():
            self.sums[name] = self.sums[name] + value
        self.steps += 1

    def means(self) -> dict[str, float]:
        n = max(self.steps, 1)
        return {k: float(v) / n for k, v in self.sums.items()}


def activations_in_place(*models: torch.nn.Module) -> int:
    """Let every ELU that directly follows a linear layer overwrite that layer's output; returns how many.

    Autograd then differentiates ELU from its output (one multiply-add) instead of recomputing the exponential
    from its input, and the forward pass allocates nothing: about 3% of the PPO update on 2 cores. A linear
    layer's backward does not need its own output, so nothing it saved is overwritten."""
    count = 0
    for model in models:
        for seq in (m for m in model.modules() if isinstance(m, torch.nn.Sequential)):
            layers = list(seq)
            for before, layer in zip(layers, layers[1:], strict=False):
                if isinstance(layer, torch.nn.ELU) and isinstance(before, torch.nn.Linear):
                    layer.inplace = True
                    count += 1
    return count


def rollout_fit(storage: Any) -> dict[str, float]:
    """The reward PPO saw in this rollout and how well the critic's values explained its returns."""
    returns, values = storage.returns.flatten(), storage.values.flatten()
    var = float(returns.var())
    rewards = storage.rewards.flatten()
    return {
        "reward_mean": float(rewards.mean()),
        "reward_std": float(rewards.std()),
        "explained_variance": 1.0 - float((returns - values).var()) / var if var > 0 else float("nan"),
    }


class Trainer:
    """Owns one run: env, RSL-RL runner, run folder, metrics and checkpoints."""

    def __init__(
        self,
        run_dir: Path,
        config: RunConfig,
        env: LocomotionEnv,
        resume: bool = False,
        update_threads: int | None = None,
    ):
        self.run_dir = Path(run_dir)
        self.folder = RunFolder(self.run_dir)
        self.update_threads = update_threads or torch.get_num_threads()  # PPO update; collection uses 1
        self.config = config
        self.env = env
        self.train_cfg = config.train
        self.steps_per_iter = int(self.train_cfg["num_steps_per_env"])
        self._metric_columns = list(METRIC_FIELDS)  # and a newer version's, kept on resume
        self.iteration_hooks: list[Callable[[int], None]] = []  # called with the finished iteration index
        self.metrics = IterationMetrics(env.cfg.terrain_grid.num_rows, weighted=env.terrain is not None)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with self.folder.train_log.open("a") as log, contextlib.redirect_stdout(log):  # RSL-RL's prints
            self.runner = OnPolicyRunner(
                env, copy.deepcopy(self.train_cfg), log_dir=str(self.run_dir), device=str(env.device)
            )
        activations_in_place(self.runner.alg.actor, self.runner.alg.critic)
        gather_once(self.runner.alg)
        self.start_iteration = 0
        self.wall_time_offset = 0.0
        self.env_steps_offset = 0
        #: the continuation a resume read (``continue_method`` puts the run back as it was)
        self.continuation: dict[str, Any] | None = None
        if resume:
            self._resume()
        self._learning = False
        self._updates = 0
        self._faults_at_iter_start = env.fault_count
        #: SIGINT or SIGTERM asked the run to stop (``stop_signals.installed()``): ``train`` returns at the next
        #: iteration's start, as if its budget ended there
        self.stop_signals = StopSignals()
        self._iteration_starts = False
        # the envs' episodes all started together (a new run, or a resume without a continuation): the next learn()
        # spreads their lengths as RSL-RL does, or every env times out at the same step
        self._spread_due = True
        self.progress: tqdm | None = None
        self._t0: float | None = None  # when this process's first PPO iteration started
        self._last_metrics: dict[str, float] = {}
        env.step_hooks.append(self._on_step)
        self._wrap_the_update()
        self._wrap_the_act()

    @property
    def next_iteration(self) -> int:
        """The index the next PPO iteration will have (0 for a new run)."""
        return int(self.runner.current_learning_iteration)

    def _wrap_the_update(self) -> None:
        """Run RSL-RL's PPO update on ``update_threads`` torch threads (the rest of ``learn`` runs on one), and
        finish the iteration when it returns."""
        update = self.runner.alg.update

        def update_then_finish() -> dict[str, float]:
            fit = rollout_fit(self.runner.alg.storage)
            with torch_threads(self.update_threads):
                losses = update()
            fit["value_loss"] = float(losses.get("value", float("nan")))
            self._finish_iteration(self._learn_start + self._updates, fit)
            self._updates += 1
            self._iteration_starts = True
            return losses

        self.runner.alg.update = update_then_finish

    def _wrap_the_act(self) -> None:
        """Leave ``learn`` at an iteration's first action when a stop was asked for: before the policy draws its
        noise, so that the generators, the envs and the method stand where a budget ending here leaves them."""
        act = self.runner.alg.act

        def act_unless_stopping(obs):
            if self._iteration_starts:
                self._iteration_starts = False
                if self.stopping and self._learning:
                    raise _StopHere
            return act(obs)

        self.runner.alg.act = act_unless_stopping

    @property
    def stopping(self) -> bool:
        """A signal asked the run to stop: no more iterations, and no new scorer round."""
        return self.stop_signals.received is not None

    # ---------------------------------------------------------------------------------------- resume
    def _resume(self) -> None:
        ckpt = rd.latest_checkpoint(self.run_dir)
        if ckpt is None:
            raise MaplError(f"--resume: no checkpoint in {self.run_dir / rd.CHECKPOINT_DIR}")
        it = load_into_runner(self.runner, ckpt)
        info = torch.load(ckpt, map_location="cpu", weights_only=True).get("infos") or {}
        self.wall_time_offset = float(info.get("wall_time_s", 0.0))
        self.env_steps_offset = int(info.get("env_steps", 0))
        # RSL-RL stores the index of the last finished iteration: continue with the next one.
        self.start_iteration = it + 1
        self.runner.current_learning_iteration = self.start_iteration
        self._truncate_metrics(it)
        if self.env.terrain is not None and "terrain_levels" in info:  # older checkpoints: a fresh curriculum
            self.env.reset_to_tiles(info["terrain_levels"].numpy(), info["terrain_cols"].numpy())
        self.continuation = read_continuation(self.folder.continuation, it)
        if self.continuation is not None:
            print(f"resuming after iteration {it} exactly where the run stopped (its continuation)")
        else:
            print(f"resuming after iteration {it} with no continuation of it (a run leaves one when it ends its "
                  "iterations; a resume uses it up): every env starts a new episode")  # fmt: skip

    def continue_method(self, method: Any) -> None:
        """On a resume with a continuation, once the method has started (which may have stepped the envs or drawn
        from the generators): put the envs, the method's state and the generators back as they were at the stop.
        The file is then deleted: from here on it describes the run no longer (a later stop writes a new one)."""
        if self.continuation is None:
            return
        try:
            self.env.continue_from(self.continuation["env"])
            method.continue_from(self.continuation["method"])
            set_generator_states(self.continuation["generators"])
            # (the first continuations lack it: a spread was due only before the first iteration)
            due = self.continuation.get("trainer", {}).get("spread_due", self.next_iteration == 0)
            if not isinstance(due, bool):
                raise ContinuationMismatch(f"trainer.spread_due: the continuation holds a {type(due).__name__}")
            self._spread_due = due
        except (MaplError, KeyError, TypeError, ValueError, RuntimeError, OverflowError, AttributeError) as exc:
            raise MaplError(f"{self.folder.continuation} does not fit this run ({exc}); delete it to resume with "
                            "every env starting a new episode") from None  # fmt: skip
        self.folder.continuation.unlink(missing_ok=True)
        self._faults_at_iter_start = self.env.fault_count

    def write_continuation(self, method: Any) -> None:
        """After training stopped at an iteration's end: the continuation of the latest checkpoint."""
        own = method.continuation()
        if own is None or (self.next_iteration == 0 and not self.stopping):
            return
        if self.next_iteration == 0:  # a signal during the method's start: a checkpoint of "iteration -1" to resume
            self.runner.current_learning_iteration = -1
            save_checkpoint(self.runner, self.folder.latest, self._checkpoint_info(0.0, 0))
            self.runner.current_learning_iteration = 0
        parts = {"env": self.env.continuation(), "generators": generator_states(), "method": own,
                 "trainer": {"spread_due": self._spread_due}}  # fmt: skip
        write_continuation(self.folder.continuation, self.next_iteration - 1, parts)

    def _truncate_metrics(self, last_iteration: int) -> None:
        path = self.folder.metrics
        if not path.is_file():
            return
        with path.open() as fh:
            reader = csv.DictReader(fh)
            rows = [r for r in reader if int(r["iteration"]) <= last_iteration]
        # columns this version does not write (a newer mapl's) stay, after ours, empty in the rows appended next
        extra = [c for c in reader.fieldnames or () if c not in METRIC_FIELDS]
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, fieldnames=[*METRIC_FIELDS, *extra])
        writer.writeheader()
        writer.writerows(rows)
        write_atomic(path, text.getvalue())  # a signal or crash meanwhile leaves the old rows, not half of them
        self._metric_columns = [*METRIC_FIELDS, *extra]

    # ---------------------------------------------------------------------------------------- loop
    @contextlib.contextmanager
    def progress_bar(self, end: int, show: bool = True) -> Iterator[None]:
        """One progress bar up to iteration ``end`` for every ``train`` call inside the block."""
        self.progress = tqdm(total=end, initial=self.next_iteration, desc="PPO", unit="it", disable=not show,
                             dynamic_ncols=True)  # fmt: skip
        try:
            yield
        finally:
            self.progress.close()
            self.progress = None

    def train(self, num_iterations: int, show_progress: bool = True) -> dict[str, float]:
        """Run ``num_iterations`` more PPO iterations, fewer when a signal asks the run to stop (``stopping``);
        returns the last iteration's metrics."""
        if num_iterations <= 0 or self.stopping:
            return self._last_metrics if self.stopping else {}
        if self.progress is None:
            with self.progress_bar(self.next_iteration + num_iterations, show_progress):
                return self.train(num_iterations)
        self._learn_start = self.next_iteration
        self._updates = 0
        if self._t0 is None:
            self._t0 = time.time()
        spread, self._spread_due = self._spread_due, False
        log_path = self.folder.train_log
        self._learning = self._iteration_starts = True
        try:
            with log_path.open("a") as log, contextlib.redirect_stdout(log), torch_threads(COLLECTION_THREADS):
                self.runner.learn(num_iterations, init_at_random_ep_len=spread)
        except _StopHere:
            if self._updates and self.runner.logger.writer is not None:  # the file learn() saves at its end
                self.runner.save(str(self.run_dir / f"model_{self.runner.current_learning_iteration}.pt"))
        finally:
            self._learning = self._iteration_starts = False
        # Next call of learn() must not repeat the last iteration index (RSL-RL gotcha).
        self.runner.current_learning_iteration = self._learn_start + self._updates
        return self._last_metrics

    def _on_step(self, env: LocomotionEnv) -> None:
        if self._learning:  # not env steps outside PPO (e.g. collecting initial trajectories)
            self.metrics.update(env)

    def _finish_iteration(self, iteration: int, fit: dict[str, float]) -> None:
        """Record metrics and checkpoint for a finished iteration (its PPO update included)."""
        means = {**self.metrics.means(), **fit}
        self.metrics.reset()
        means["faults"] = float(self.env.fault_count - self._faults_at_iter_start)
        self._faults_at_iter_start = self.env.fault_count
        done_iters = iteration + 1
        env_steps = done_iters * self.steps_per_iter * self.env.num_envs
        wall = self.wall_time_offset + (time.time() - self._t0)
        row = {"iteration": iteration, "env_steps": env_steps, "wall_time_s": round(wall, 2), **means}
        self._write_metrics_row(row)
        writer = self.runner.logger.writer
        if writer is not None:
            for key in (k for k in METRIC_FIELDS[3:] if k != "value_loss"):  # RSL-RL logs that one
                writer.add_scalar(f"Metrics/{key}", means[key], iteration)
        self.runner.current_learning_iteration = iteration
        save_checkpoint(self.runner, self.folder.latest, self._checkpoint_info(wall, env_steps))
        self._last_metrics = row
        for hook in self.iteration_hooks:
            hook(iteration)
        if self.progress is None:
            return
        self.progress.n = done_iters
        self.progress.set_postfix(lin=f"{means['lin_vel_tracking']:.3f}", ang=f"{means['ang_vel_tracking']:.3f}")
        self.progress.refresh()

    def _checkpoint_info(self, wall: float, env_steps: int) -> dict[str, Any]:
        info: dict[str, Any] = {"wall_time_s": wall, "env_steps": env_steps}
        if self.env.terrain is not None:  # the curriculum, so that --resume continues it
            info["terrain_levels"] = torch.from_numpy(self.env.terrain_levels.copy())
            info["terrain_cols"] = torch.from_numpy(self.env.terrain_cols.copy())
        return info

    def _write_metrics_row(self, row: dict[str, Any]) -> None:
        path = self.folder.metrics
        new = not path.is_file()
        with path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=self._metric_columns)
            if new:
                writer.writeheader()
            writer.writerow({k: row.get(k, "") for k in self._metric_columns})
