"""Queries (which objectives one request ranks) and the prompt text sent for a batch of pairs.

Strategies, as the paper's ranking-accuracy table names them:

- ``momq`` (MAPL): one prompt per objective; each request ranks one objective.
- ``mosq``: one prompt for all objectives; the reply holds a separate ranking per objective.
- ``sosq``: one prompt with all objectives' rules; the reply is one overall ranking (label ``overall``).

LAPP's single overall preference is the ``lapp`` objective under ``momq``.

The system message carries the role, the fields with their shapes and the decision rules; the user message
carries the data as one JSON block, machine-readable so that replies can be checked (and faked in tests).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mapl.errors import ConfigError
from mapl.objectives.spec import FieldSpec, Objective
from mapl.sim.config import CONTROL_RATE_HZ
from mapl.sim.features import FEATURES

STRATEGIES = ("momq", "mosq", "sosq")
OVERALL = "overall"
SOSQ_ERROR_RATE = 0.37  # paper Table (ranking accuracy): SOSQ overall 63%
CONTROL_HZ = CONTROL_RATE_HZ
DECIMALS = 3
MAX_ECHO_CHARS = 2_000  # of an unusable reply quoted back in a re-ask

DEFAULT_ROLE = (
    "You are a robotics engineer who specialises in analysing and comparing trajectories of a Unitree Go2 "
    "robot dog. You will be given pairs of trajectories of the robot, and for each pair you must decide which "
    "trajectory is better."
)


@dataclass(frozen=True)
class PairBatch:
    """Pairs to label in one request: ids and features (n, M, width) of trajectory 0 (a) and 1 (b)."""

    pair_ids: np.ndarray
    traj_a: np.ndarray
    traj_b: np.ndarray
    a: dict[str, np.ndarray]
    b: dict[str, np.ndarray]
    horizon: int

    def __len__(self) -> int:
        return len(self.pair_ids)

    @property
    def states(self) -> int:
        return next(iter(self.a.values())).shape[1]


@dataclass(frozen=True)
class Prompt:
    messages: tuple[dict[str, str], ...]
    hash: str


@dataclass(frozen=True)
class Query:
    """A kind of request: ``strategy`` over ``objectives``; ``outputs`` are the label names it yields."""

    strategy: str
    objectives: tuple[Objective, ...]

    @property
    def name(self) -> str:
        return self.objectives[0].name if self.strategy == "momq" else self.strategy

    @property
    def outputs(self) -> tuple[str, ...]:
        if self.strategy == "sosq":
            return (OVERALL,)
        return tuple(o.name for o in self.objectives)

    @property
    def fields(self) -> tuple[FieldSpec, ...]:
        seen: dict[str, FieldSpec] = {}
        for obj in self.objectives:
            for f in obj.fields:
                seen.setdefault(f.feature, f)
        return tuple(seen.values())


def build_queries(strategy: str, objectives: Sequence[Objective]) -> list[Query]:
    """The queries that rank ``objectives`` under ``strategy`` (momq: one per objective)."""
    if strategy not in STRATEGIES:
        raise ConfigError(f"unknown query strategy {strategy!r} (choose from {', '.join(STRATEGIES)})")
    if not objectives:
        raise ConfigError("no objectives to rank")
    if strategy == "momq":
        return [Query("momq", (o,)) for o in objectives]
    if strategy == "sosq" and OVERALL in {o.name for o in objectives}:
        raise ConfigError(f"an objective may not be called {OVERALL!r} under sosq")
    return [Query(strategy, tuple(objectives))]


# --- rendering -------------------------------------------------------------------------------------------


def layout(states: int, horizon: int, pairs: int) -> dict[str, object]:
    seconds = horizon / CONTROL_HZ
    return {
        "states": states,
        "steps": horizon,
        "seconds": f"{seconds:g}",
        "interval_seconds": f"{seconds / states:g}",
        "pairs": pairs,
    }


def _field_lines(query: Query, lay: dict[str, object]) -> list[str]:
    owner = {f.feature: o for o in reversed(query.objectives) for f in o.fields}
    lines = []
    for i, f in enumerate(query.fields, 1):
        width = FEATURES[f.feature].width
        text = owner[f.feature].text(f.text, lay)
        shape = f"({lay['states']}, {width})"
        lines.append(f'{i}) "{f.feature}" - {owner[f.feature].text(f.label, lay)} ({f.unit}), shape {shape}: {text}')
    notes = dict.fromkeys(o.text(n, lay) for o in query.objectives for n in o.notes)
    lines += [f"{len(lines) + i}) {n}" for i, n in enumerate(notes, 1)]
    return lines


def rule_lines(obj: Objective, lay: dict[str, object]) -> list[str]:
    """An objective's decision rules and overall rule, as prompt lines."""
    lines = ["Decision rules"]
    lines += [f"{i}) {obj.text(t, lay)}: {obj.text(x, lay)}" for i, (t, x) in enumerate(obj.rules, 1)]
    if obj.overall:
        lines += ["", "Overall preference rule"]
        lines += [f"{i}) {obj.text(t, lay)}" for i, t in enumerate(obj.overall, 1)]
    return lines


def _answer_lines(query: Query, pairs: int) -> list[str]:
    lines = [
        "Output format",
        f"You will be given {pairs} pairs of trajectories at a time, numbered from 0. For each pair, the "
        "preference value is:",
        "0 if trajectory 0 (the first of the pair) is better;",
        "1 if trajectory 1 (the second of the pair) is better;",
        "2 if the two trajectories are equally preferable.",
        "Analyse each pair independently; do not refer to your results for other pairs.",
    ]
    if query.strategy == "mosq":
        keys = ", ".join(f'"{o}"' for o in query.outputs)
        lines.append(
            "Rank every objective separately, using only that objective's rules. Reply with ONLY a JSON object "
            f"whose keys are {keys}, each holding a JSON array of {pairs} preference values in pair order."
        )
    else:
        if query.strategy == "sosq":
            lines.append("Combine all the objectives above into ONE overall judgment for each pair.")
        lines.append(f"Reply with ONLY a JSON array of {pairs} preference values in pair order.")
    lines.append(
        "Output nothing else: no explanation, no code. Do not hallucinate or make up data, and follow the "
        "decision rules strictly."
    )
    return lines


def render_system(query: Query, states: int, horizon: int, pairs: int) -> str:
    """The system message for ``pairs`` pairs of trajectories of ``horizon`` steps downsampled to ``states``."""
    lay = layout(states, horizon, pairs)
    first = query.objectives[0]
    role = first.text(first.role, lay) if query.strategy == "momq" and first.role else DEFAULT_ROLE
    scope = f" (for {first.title.upper()} evaluation only)" if query.strategy == "momq" else ""
    out = [
        role,
        "",
        f"Each trajectory consists of {states} consecutive states, evenly spaced over {lay['seconds']} s "
        f"({horizon} control steps at {CONTROL_HZ:g} Hz, one state every {lay['interval_seconds']} s). A "
        f"trajectory includes the following information{scope}; each field is an array with one row per "
        "state, in time order:",
        "",
        *_field_lines(query, lay),
    ]
    if query.strategy == "momq":
        out += ["", *rule_lines(first, lay)]
    else:
        names = "; ".join(f'"{o.name}": {o.summary}' for o in query.objectives)
        out += ["", f"The trajectories are judged on {len(query.objectives)} objectives: {names}."]
        for obj in query.objectives:
            out += ["", f'Objective "{obj.name}" - {obj.title}', *rule_lines(obj, lay)]
    out += ["", *_answer_lines(query, pairs)]
    return "\n".join(out)


def _array(x: np.ndarray, integral: bool) -> list:
    if integral:
        return np.rint(x).astype(np.int64).tolist()
    return (np.round(x.astype(np.float64), DECIMALS) + 0.0).tolist()  # + 0.0 turns -0.0 into 0.0


def render_data(query: Query, batch: PairBatch) -> dict:
    """The JSON-ready data block: for each pair, each trajectory's fields."""
    feats = [(f.feature, FEATURES[f.feature].integral) for f in query.fields]
    cols = {
        side: {name: _array(arrays[name], integral) for name, integral in feats}
        for side, arrays in (("trajectory_0", batch.a), ("trajectory_1", batch.b))
    }
    pairs = [
        {"pair": i, **{side: {name: cols[side][name][i] for name, _ in feats} for side in cols}}
        for i in range(len(batch))
    ]
    task = {"strategy": query.strategy, "objectives": [o.name for o in query.objectives], "steps": batch.horizon}
    return {"task": task, "pairs": pairs}


def render_user(query: Query, batch: PairBatch) -> str:
    n = len(batch)
    if query.strategy == "mosq":
        expect = f"a JSON object of {len(query.outputs)} arrays of {n} values"
    else:
        expect = f"a JSON array of {n} values"
    data = json.dumps(render_data(query, batch), separators=(",", ":"))
    return (
        f'Here are {n} pairs of trajectories. In the JSON below, "pairs" lists them in order; each pair holds '
        "trajectory_0 and trajectory_1, each mapping a field name to its array.\n\n"
        f"```json\n{data}\n```\n\nAnswer with {expect} (each 0, 1 or 2), one value per pair in order."
    )


def render(query: Query, batch: PairBatch) -> Prompt:
    """The full prompt (system + user messages) for one batch of pairs, with its hash."""
    messages = (
        {"role": "system", "content": render_system(query, batch.states, batch.horizon, len(batch))},
        {"role": "user", "content": render_user(query, batch)},
    )
    return Prompt(messages, prompt_hash(messages))


def reask(prompt: Prompt, reply: str, reason: str, query: Query, pairs: int) -> Prompt:
    """The follow-up after an unusable reply: the conversation so far plus a request to answer correctly."""
    if query.strategy == "mosq":
        keys = ", ".join(f'"{o}"' for o in query.outputs)
        expect = f"a JSON object with the keys {keys}, each an array of exactly {pairs} values"
    else:
        expect = f"a JSON array of exactly {pairs} values"
    messages = (
        *prompt.messages,
        {"role": "assistant", "content": _echo(reply)},
        {
            "role": "user",
            "content": f"Your reply could not be used ({reason}). Reply again with ONLY {expect}, each 0, 1 or 2, "
            "in pair order, and nothing else.",
        },
    )
    return Prompt(messages, prompt_hash(messages))


def _echo(reply: str) -> str:
    """The unusable reply as it goes back into the conversation: cut, so a long one cannot fill the context."""
    if not reply.strip():
        return "(no answer)"
    return reply if len(reply) <= MAX_ECHO_CHARS else reply[:MAX_ECHO_CHARS] + "\n[... reply cut ...]"


def prompt_hash(messages: Sequence[dict[str, str]]) -> str:
    blob = json.dumps(list(messages), sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


_DATA_BLOCK = re.compile(r"```json\n(.*?)\n```", re.DOTALL)


def extract_data(messages: Sequence[dict[str, str]]) -> dict:
    """The data block of a rendered prompt (the first user message), parsed back from its text."""
    user = next(m["content"] for m in messages if m.get("role") == "user")
    match = _DATA_BLOCK.search(user)
    if not match:
        raise ValueError("no JSON data block in the user message")
    return json.loads(match.group(1))
