"""The LLM Reward baseline: the LLM writes a reward function from the objectives' prompts; PPO trains on it.

The LLM gets the same objective texts MAPL's teacher gets (title, summary, decision rules) plus the state
fields the env exposes, and replies with a ``compute_reward(s)`` function (``reward_code.py`` has the
language). The reply is untrusted code: it is extracted, validated against the allow-list, loaded into the
sandbox process and tried on real state batches of the initial policy; any failure (refused construct,
exception, wrong shape, NaN/inf, a reward that ignores the state) goes back to the LLM with the error, up to
``max_attempts`` in all, then the run stops with a clear message. Every reply is cached in the run's
``labels.sqlite`` (a rerun pays for nothing), every attempt is kept in ``reward_code/``, and the accepted
function is saved as ``reward_code.py``, which ``--resume`` reuses without asking again.

``code_file`` gives the method a reward function written by hand instead (same checks, no LLM).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mapl.config.methods import LLMRewardConfig
from mapl.continuation import check_range
from mapl.errors import ConfigError, MaplError
from mapl.files import read_text
from mapl.methods.registry import initial_policy_steps
from mapl.methods.reward_code import ENTRY_POINT, NUMPY_FUNCTIONS, RewardCodeError, extract_code
from mapl.methods.sandbox import RewardSandbox
from mapl.objectives.prompts import layout, prompt_hash, rule_lines
from mapl.objectives.spec import load_objectives
from mapl.rewards.potential import PotentialDifference
from mapl.run_folder import RunFolder, write_atomic
from mapl.sim.config import CONTROL_RATE_HZ
from mapl.sim.state_record import FIELDS
from mapl.store.label_store import LabelStore
from mapl.trajectories.recorder import DEFAULT_HORIZON

CODE_FILE = RunFolder.REWARD_CODE
ATTEMPTS_DIR = RunFolder.REWARD_CODE_ATTEMPTS
STORE_FILE = RunFolder.STORE


FIELD_SHAPES: dict[str, tuple[int, ...]] = {name: shape for name, (shape, _, _) in FIELDS.items()}


def reward_prompt(objectives, horizon: int = DEFAULT_HORIZON) -> list[dict[str, str]]:
    """System and user messages asking for ``compute_reward`` (the objectives' texts, the fields, the rules)."""
    lay = layout(states=horizon, horizon=horizon, pairs=1)
    fields = [f'- s["{name}"]: shape ({", ".join(["N", *map(str, shape)]) if shape else "N,"}) - {text}'
              for name, (shape, _, text) in FIELDS.items()]  # fmt: skip
    system = [
        "You are a reward engineer for reinforcement learning of legged robots. A Unitree Go2 quadruped is "
        "trained with PPO in simulation, on many robots in parallel, with one reward per robot at every "
        f"policy step ({CONTROL_RATE_HZ:g} Hz). It receives random velocity commands and must learn to walk well.",
        "",
        "Write the reward function that makes the robot achieve the following objectives.",
    ]
    for obj in objectives:
        system += ["", f"Objective: {obj.title} - {obj.summary}", *rule_lines(obj, lay)]
    system += [
        "",
        "The state of all N robots after a policy step is given to your function as a dict s of numpy float32 "
        "arrays, one row per robot (flags are 0.0 or 1.0):",
        *fields,
        "",
        "Rules for the code (it is checked, then run in a sandbox; anything else is refused):",
        f"- Define exactly `def {ENTRY_POINT}(s):` (top-level helper functions and numeric constants are allowed).",
        "- Return a numpy array of shape (N,), or a dict of named components, each of shape (N,), whose sum "
        "is the reward (the components are logged separately).",
        "- Use only arithmetic, comparisons, `if`/`else`, assignments, indexing and slicing, and the numpy "
        "functions np." + ", np.".join(sorted(NUMPY_FUNCTIONS - {"linalg"})) + " and np.linalg.norm.",
        "- No imports, no loops or comprehensions, no lambdas, classes, try/with, I/O or printing, and no "
        "names or attributes starting with an underscore.",
        "- Vectorise over the N robots; the values must be finite.",
        "",
        "Reply with the function in ONE ```python code block and nothing else.",
    ]
    user = f"Write {ENTRY_POINT}(s) for these objectives."
    return [{"role": "system", "content": "\n".join(system)}, {"role": "user", "content": user}]


def feedback_message(error: str) -> dict[str, str]:
    return {
        "role": "user",
        "content": f"Your reward function was rejected: {error}\nReply with the complete corrected "
        f"{ENTRY_POINT}(s) in one ```python code block, following the same rules.",
    }


def check_candidate(source: str, trial: list[dict[str, np.ndarray]], cfg: LLMRewardConfig) -> RewardSandbox:
    """A sandbox running ``source``, after it gave finite, state-dependent rewards on every trial batch."""
    sandbox = RewardSandbox(source, FIELD_SHAPES, timeout_s=cfg.call_timeout_s, memory_mb=cfg.memory_mb)
    try:
        spread = 0.0
        for record in trial:
            reward, parts = sandbox(record)
            bad = ~np.isfinite(reward)
            if bad.any():
                which = [k for k, v in parts.items() if not np.isfinite(v).all()]
                where = f" (components {which})" if which else ""
                raise RewardCodeError(f"it returned NaN or inf for {int(bad.sum())} of {len(reward)} robots{where}")
            spread = max(spread, float(np.ptp(reward)))
        if spread == 0.0:
            raise RewardCodeError(
                "it returned the same reward for every robot in every test batch: it ignores the state"
            )
    except RewardCodeError:
        sandbox.close()
        raise
    return sandbox


class CodeReward:
    """The ``RewardWrapper`` reward running the accepted code; non-finite values count and become 0."""

    def __init__(self, sandbox: RewardSandbox, num_envs: int, mode: str = "score", scale: float = 1.0):
        self.sandbox, self.mode, self.scale = sandbox, mode, scale
        self.difference = PotentialDifference(num_envs)
        self.nonfinite = 0
        self.sums: dict[str, float] = {}
        self.steps = 0

    def __call__(self, env) -> np.ndarray:
        record = env.state_record
        try:
            value, parts = self.sandbox(record)
        except RewardCodeError as exc:
            raise MaplError(f"the reward code failed during training: {exc}") from None
        bad = ~np.isfinite(value)
        if bad.any():
            self.nonfinite += int(bad.sum())
            value[bad] = 0.0
        for name, v in (("total", value), *parts.items()):
            self.sums[name] = self.sums.get(name, 0.0) + float(np.nanmean(np.where(np.isfinite(v), v, np.nan)))
        self.steps += 1
        if self.mode == "potential":
            value = self.difference(value, record["episode_step"])
        return value * self.scale

    def take_means(self) -> dict[str, float]:
        out = {k: v / max(self.steps, 1) for k, v in self.sums.items()}
        self.sums, self.steps = {}, 0
        return out


class LLMRewardMethod:
    """Gets a checked reward function (resumed, hand-written or from the LLM) and installs it in the trainer."""

    def __init__(self, trainer, cfg: LLMRewardConfig, resume: bool = False, progress: bool = True):
        self.trainer, self.env, self.cfg = trainer, trainer.env, cfg
        self.run_dir = Path(trainer.run_dir)
        self.resume, self.progress = resume, progress
        self.objectives = load_objectives(cfg.objectives, cfg.objective_files, cfg.objective_params)
        self.reward: CodeReward | None = None
        self.summary: dict[str, Any] = {}
        trainer.iteration_hooks.append(self._on_iteration)

    def start(self) -> None:
        saved = self.run_dir / CODE_FILE
        trial = self._trial_records()
        if self.resume and saved.is_file():
            print(f"reusing the accepted reward function in {saved}")
            sandbox = self._check_fixed(read_text(saved, "reward code file"), str(saved))
        elif self.cfg.code_file:
            source = read_text(self.cfg.code_file, "reward code file")
            sandbox = self._check_fixed(source, self.cfg.code_file, trial)
            write_atomic(saved, source)
        else:
            sandbox = self._ask_llm(trial)
        self.reward = CodeReward(sandbox, self.env.num_envs, self.cfg.reward_mode, self.cfg.reward_scale)
        self.env.reward = self.reward

    def _check_fixed(self, source: str, where: str, trial=None) -> RewardSandbox:
        try:
            return check_candidate(source, trial if trial is not None else self._trial_records(), self.cfg)
        except RewardCodeError as exc:
            raise ConfigError(f"{where}: the reward function was refused: {exc}") from None

    def _trial_records(self) -> list[dict[str, np.ndarray]]:
        """State batches of the initial (stochastic) policy, as the candidate will see them in training."""
        if getattr(self, "_trial", None) is None:
            records = []
            for step in initial_policy_steps(self.trainer, self.cfg.trial_steps):
                if step % 8 == 0 or step == self.cfg.trial_steps - 1:
                    records.append({k: v.copy() for k, v in self.env.state_record.items()})
            self._trial = records
        return self._trial

    def _ask_llm(self, trial) -> RewardSandbox:
        from mapl.teachers.factory import make_teacher
        from mapl.teachers.teacher import TeacherError

        if self.cfg.teacher.get("kind") != "llm":
            raise ConfigError(
                "--method llm-reward needs an LLM endpoint: pass --llm-base-url URL (any OpenAI-compatible "
                "server; key from MAPL_LLM_API_KEY or OPENAI_API_KEY), or a hand-written function with "
                "--reward-code FILE. The offline rule teacher ranks pairs; it cannot write code."
            )
        teacher = make_teacher(self.cfg.teacher)
        model = "reward-code " + teacher.cache_model(None)
        messages = reward_prompt(self.objectives)
        attempts_dir = self.run_dir / ATTEMPTS_DIR
        attempts_dir.mkdir(parents=True, exist_ok=True)
        log: list[dict[str, Any]] = []
        with LabelStore.open(self.run_dir / STORE_FILE) as store:
            for attempt in range(1, self.cfg.max_attempts + 1):
                key = prompt_hash(messages)
                reply = store.get_reply(model, key, 0)
                cached = reply is not None
                if reply is None:
                    try:
                        reply = teacher.chat(messages, f"{key}:0")
                    except TeacherError as exc:
                        raise MaplError(f"the LLM endpoint failed ({exc.kind}): {exc}") from None
                    store.put_reply(model, key, 0, reply)
                source, sandbox, error = "", None, None
                try:
                    source = extract_code(reply.text)
                    sandbox = check_candidate(source, trial, self.cfg)
                except RewardCodeError as exc:
                    error = str(exc)
                (attempts_dir / f"attempt_{attempt}.txt").write_text(
                    reply.text + ("\n\n# --- refused: " + error + "\n" if error else "\n\n# --- accepted\n")
                )
                log.append({"attempt": attempt, "cached": cached, "error": error})
                print(f"reward code attempt {attempt}: " + ("accepted" if error is None else f"refused: {error}"))
                if sandbox is not None:
                    write_atomic(self.run_dir / CODE_FILE, source + "\n")
                    break
                messages = [*messages, {"role": "assistant", "content": reply.text}, feedback_message(error)]
        self.summary = {"attempts": log, "usage": teacher.usage()}
        write_atomic(self.run_dir / RunFolder.REWARD_CODE_SUMMARY, json.dumps(self.summary, indent=2))
        if sandbox is None:
            raise MaplError(
                f"the LLM wrote no usable reward function in {self.cfg.max_attempts} attempts; last error: "
                f"{log[-1]['error']}. Every attempt and its error are in {attempts_dir}"
            )
        return sandbox

    def train(self, iterations: int, show_progress: bool = True) -> dict[str, float]:
        """PPO on the installed reward function (it never changes during the run)."""
        return self.trainer.train(iterations, show_progress)

    def continuation(self) -> dict[str, Any]:
        """Each env's last potential and the count of non-finite rewards (``mapl.continuation``)."""
        return {"difference": self.reward.difference.continuation(), "nonfinite": self.reward.nonfinite}

    def continue_from(self, part: dict[str, Any]) -> None:
        self.reward.difference.continue_from(part["difference"])
        self.reward.nonfinite = int(part["nonfinite"])
        check_range("the count of non-finite rewards", self.reward.nonfinite, 0)

    def _on_iteration(self, iteration: int) -> None:
        writer = self.trainer.runner.logger.writer
        if self.reward is None or writer is None:
            return
        for name, value in self.reward.take_means().items():
            writer.add_scalar(f"RewardCode/{name}", value, iteration)
        writer.add_scalar("RewardCode/nonfinite_total", self.reward.nonfinite, iteration)

    def close(self) -> None:
        if self.reward is not None:
            self.reward.sandbox.close()
