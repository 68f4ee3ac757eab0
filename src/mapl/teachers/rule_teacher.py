"""The offline rule teacher: a scripted stand-in for an LLM, in the spirit of B-Pref's scripted teachers.

It is NOT a result and not ground truth: it applies each objective's decision rules numerically (the
``rule_teacher`` block of the objective's YAML file: a score, an optional gait-style tie-break, a tolerance for
"equal") and then makes mistakes on purpose, so that offline runs see LLM-like noise:

- ``error_rate`` per objective: a pair's answer is wrong with this probability, the same way for all K samples
  of that pair (a systematic misjudgment that voting cannot remove). Defaults come from the paper's
  ranking-accuracy table (velocity 88%, stability 76%, smoothness 98%, SOSQ 63%, LAPP 68%, MOSQ 67/67/98%).
- ``sample_flip_rate``: each sample is also wrong independently with this probability, so K votes disagree
  sometimes (mapl's choice, not from the paper).

"Wrong" swaps 0 and 1, and turns "equal" into a side. Mistakes are drawn from a hash of (pair, objective,
sample, seed), so answers are reproducible and independent of batching. Everything is vectorised over pairs.
The labeler takes them as arrays (``answers``); ``ask`` writes the same answers as JSON text, for the text path.
"""

from __future__ import annotations

import json
import zlib
from collections import deque
from collections.abc import Mapping, Sequence

import numpy as np

from mapl.errors import ConfigError
from mapl.objectives.prompts import OVERALL, SOSQ_ERROR_RATE, PairBatch, Query
from mapl.objectives.spec import Objective
from mapl.teachers.teacher import Reply, Request

DEFAULT_SAMPLE_FLIP_RATE = 0.05
SOSQ_ATOL, SOSQ_RTOL = 1e-3, 0.02
_U64 = np.uint64


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    x = x + _U64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> _U64(27))) * _U64(0x94D049BB133111EB)
    return x ^ (x >> _U64(31))


def pair_keys(traj_a: np.ndarray, traj_b: np.ndarray) -> np.ndarray:
    """A uint64 key per ordered pair of trajectory ids."""
    a = np.asarray(traj_a).astype(np.uint64)
    b = np.asarray(traj_b).astype(np.uint64)
    return _mix(_mix(a) ^ b)


def _uniform(keys: np.ndarray, *salts: int) -> np.ndarray:
    x = keys
    for s in salts:
        x = _mix(x ^ _U64(s & 0xFFFFFFFFFFFFFFFF))
    return (x >> _U64(11)).astype(np.float64) * 2.0**-53


def _flip(answers: np.ndarray, wrong: np.ndarray, side: np.ndarray) -> np.ndarray:
    flipped = np.where(answers == 2, side, 1 - answers)
    return np.where(wrong & (answers >= 0), flipped, answers).astype(np.int8)


class RuleTeacher:
    """Answers every query from the objectives' ``rule_teacher`` scores, with controlled mistakes."""

    name = "rule"
    model = "rule-teacher"
    temperature = None
    concurrency = 1

    def __init__(
        self,
        error_rates: Mapping[str, float] | None = None,
        sample_flip_rate: float = DEFAULT_SAMPLE_FLIP_RATE,
        seed: int = 0,
    ) -> None:
        """``error_rates`` overrides per label name (an objective, ``overall``, or ``all`` for every one)."""
        for key, rate in {**(error_rates or {}), "sample_flip_rate": sample_flip_rate}.items():
            if not 0.0 <= rate <= 1.0:
                raise ConfigError(f"error rate {key} = {rate} is outside [0, 1]")
        self.error_rates = dict(error_rates or {})
        self.sample_flip_rate = sample_flip_rate
        self.seed = seed
        self.requests = 0
        self._recent: deque = deque(maxlen=16)  # (query, batch, (keys, shared)): the K samples of a batch share them

    # --- numbers -----------------------------------------------------------------------------------------

    @staticmethod
    def _env(obj: Objective, feats: Mapping[str, np.ndarray], horizon: int) -> dict[str, object]:
        env: dict[str, object] = {name: feats[name] for name in obj.features}
        states = next(iter(env.values())).shape[1]  # type: ignore[union-attr]
        return env | dict(obj.params) | {"steps": float(horizon), "states": float(states)}

    def score(self, obj: Objective, feats: Mapping[str, np.ndarray], horizon: int) -> np.ndarray:
        """The objective's rule score (higher is better) of each trajectory: (n,)."""
        if obj.rule is None:
            raise ConfigError(f"objective {obj.name!r} has no rule_teacher block: use an LLM teacher for it")
        return obj.rule.score(self._env(obj, feats, horizon))

    def _truth(self, obj: Objective, a, b, horizon: int) -> np.ndarray:
        rule = obj.rule
        sa, sb = self.score(obj, a, horizon), self.score(obj, b, horizon)
        answers = _compare(sa, sb, rule.atol, rule.rtol)
        if rule.tie_break is not None:
            ea, eb = self._env(obj, a, horizon), self._env(obj, b, horizon)
            close = (answers == 2) & (rule.tie_break_when(ea) > 0) & (rule.tie_break_when(eb) > 0)
            gait = _compare(rule.tie_break(ea), rule.tie_break(eb), rule.tie_break_tol, 0.0)
            answers = np.where(close & (gait >= 0), gait, answers).astype(np.int8)
        return answers

    def _rate(self, name: str, default: float) -> float:
        return self.error_rates.get(name, self.error_rates.get("all", default))

    def decide(self, query: Query, batch: PairBatch, sample: int = 0, keys: np.ndarray | None = None):
        """Answers (n,) int8 in {0, 1, 2} (-1 where a score is undefined) for each output of ``query``."""
        if keys is None:
            keys = pair_keys(batch.traj_a, batch.traj_b)
        shared = next((p for q, b, p in self._recent if q is query and b is batch), None)
        if shared is None or not np.array_equal(shared[0], keys):
            shared = (keys, self._shared(query, batch, keys))
            self._recent.append((query, batch, shared))
        out = {}
        for name, (answers, side, salt) in shared[1].items():
            noisy = _uniform(keys, salt, 1000 + sample) < self.sample_flip_rate
            out[name] = _flip(answers, noisy, 1 - side)
        return out

    def _shared(self, query: Query, batch: PairBatch, keys: np.ndarray) -> dict[str, tuple[np.ndarray, ...]]:
        """What the K samples of a batch share, per output: the answers with the teacher's persistent mistakes
        made, the side its ties fall to, and the salt of the per-sample noise."""
        shared = {}
        for name, (answers, rate) in self._truths(query, batch).items():
            salt = zlib.crc32(name.encode()) ^ (self.seed << 32)
            persistent = _uniform(keys, salt) < rate
            side = (_uniform(keys, salt, 7) < 0.5).astype(np.int8)
            shared[name] = (_flip(answers, persistent, side), side, salt)
        return shared

    def _truths(self, query: Query, batch: PairBatch) -> dict[str, tuple[np.ndarray, float]]:
        """Per output: the rules' answers before any mistake, and the mistake rate."""
        truths: dict[str, tuple[np.ndarray, float]] = {}
        if query.strategy == "sosq":
            sa = sum(o.rule.overall_weight * self.score(o, batch.a, batch.horizon) for o in query.objectives)
            sb = sum(o.rule.overall_weight * self.score(o, batch.b, batch.horizon) for o in query.objectives)
            truths[OVERALL] = (_compare(sa, sb, SOSQ_ATOL, SOSQ_RTOL), self._rate(OVERALL, SOSQ_ERROR_RATE))
        else:
            for obj in query.objectives:
                rate = obj.rule.error_rate if obj.rule else 0.0
                if query.strategy == "mosq" and obj.rule and obj.rule.mosq_error_rate is not None:
                    rate = obj.rule.mosq_error_rate
                truths[obj.name] = (self._truth(obj, batch.a, batch.b, batch.horizon), self._rate(obj.name, rate))
        return truths

    # --- Teacher interface -------------------------------------------------------------------------------

    def cache_model(self, query: Query) -> str:
        rates = json.dumps(self.error_rates, sort_keys=True)
        digests = ",".join(o.digest for o in query.objectives)
        return f"rule-teacher/v1 seed={self.seed} flip={self.sample_flip_rate:g} rates={rates} obj={digests}"

    def check(self, queries: Sequence[Query]) -> None:
        for q in queries:
            for o in q.objectives:
                if o.rule is None:
                    raise ConfigError(f"objective {o.name!r} has no rule_teacher block: use an LLM teacher for it")

    def answers(self, query: Query, batch: PairBatch, sample: int) -> dict[str, np.ndarray]:
        """One request answered directly (:class:`~mapl.teachers.teacher.DirectTeacher`): what ``ask`` writes."""
        self.requests += 1
        return self.decide(query, batch, sample)

    def ask(self, request: Request) -> Reply:
        self.requests += 1
        answers = self.decide(request.query, request.batch, request.sample)
        as_json = {k: [None if v < 0 else int(v) for v in a] for k, a in answers.items()}
        body = as_json if request.query.strategy == "mosq" else next(iter(as_json.values()))
        return Reply(json.dumps(body))

    def usage(self) -> dict[str, float]:
        return {"requests": self.requests}


def _compare(sa: np.ndarray, sb: np.ndarray, atol: float, rtol: float) -> np.ndarray:
    """1 where b is better by more than the tolerance, 0 where a is, 2 within it, -1 where undefined."""
    with np.errstate(invalid="ignore"):
        d = sb - sa
        tol = atol + rtol * np.maximum(np.abs(sa), np.abs(sb))
        out = np.where(d > tol, 1, np.where(d < -tol, 0, 2))
    return np.where(np.isnan(d), -1, out).astype(np.int8)
