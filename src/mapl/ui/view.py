"""What the page shows, as JSON-ready dicts: the pair list, one pair in full, and teacher agreement.

Everything here only reads the store, except :meth:`RunView.add_label`. Texts (prompts, replies) are passed
through as data; the page puts them in the DOM as text, never as markup.
"""

from __future__ import annotations

import re
from collections import defaultdict
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from mapl.errors import ConfigError
from mapl.objectives.prompts import Query, build_queries, render
from mapl.objectives.spec import load_objectives
from mapl.store.label_store import HUMAN_TEACHER, LabelStore
from mapl.teachers.llm import DEFAULT_PRICE_INPUT, DEFAULT_PRICE_OUTPUT
from mapl.teachers.parsing import parse_reply
from mapl.ui.expert import expert_labels

# Features drawn in the pair view's plots.
PLOT_FEATURES = ("commands", "lin_vel_xy", "yaw_rate", "base_height", "roll_pitch")
DEFAULT_OBJECTIVES = ("velocity", "stability", "smoothness")
WHO_PATTERN = re.compile(r"[A-Za-z0-9_.@-]{1,40}")


def source_name(label: dict) -> str:
    """One teacher setting, as the page names it: ``teacher:model query`` (``human:who`` for people).

    The query is part of it: ``mapl accuracy`` asks the same teacher under momq, mosq and sosq.
    """
    if label["teacher"] == HUMAN_TEACHER:
        return label["model"]
    return f"{label['teacher']}:{label['model']} {label['query']}"


def _agrees(y: float, answer: float) -> bool:
    return float(y) == float(answer)


def _finite(x: np.ndarray) -> list:
    """Nested lists with None for NaN and infinities (JSON has neither)."""
    ok = np.isfinite(x)
    if ok.all():
        return x.tolist()
    out = x.astype(object)
    out[~ok] = None
    return out.tolist()


class RunView:
    """A run's store, read for the page. Not thread-safe: the server calls it from one thread."""

    def __init__(self, store: LabelStore, run_dir: Path | None, who: str) -> None:
        if not WHO_PATTERN.fullmatch(who):
            raise ConfigError(f"--who {who!r}: use 1-40 letters, digits or _ . @ -")
        self.store, self.run_dir, self.who = store, run_dir, who
        self.expert = expert_labels(run_dir)
        self._queries: dict[tuple[str, tuple[str, ...]], Query | None] = {}

    # --- the list ----------------------------------------------------------------------------------------

    def objectives(self) -> list[str]:
        """The objectives a person can label: the built-in three and any other one the store has labels for."""
        return sorted({*self.store.label_objectives(), *DEFAULT_OBJECTIVES})

    def summary(self) -> dict[str, Any]:
        labels = self.store.labels()
        return {
            "store": str(self.store.path),
            "who": self.who,
            "objectives": self.objectives(),
            "teachers": sorted({source_name(r) for r in labels}),
            "rounds": self.store.rounds(),
            "counts": self.store.counts(),
            "has_expert": bool(self.expert),
        }

    def pairs(self) -> list[dict[str, Any]]:
        """Every pair with its labels, and flags for the filters (votes split, teacher against the expert)."""
        by_pair: dict[int, list[dict]] = defaultdict(list)
        for row in self.store.labels():
            by_pair[row["pair_id"]].append(row)
        out = []
        for p in self.store.pair_rows():
            labels = [self._label(r) for r in by_pair.get(p["pair_id"], [])]
            out.append(
                {
                    **{k: p[k] for k in ("pair_id", "traj_a", "traj_b", "round")},
                    "labels": labels,
                    "split": any(lab["split"] for lab in labels),
                    "against_expert": any(lab["expert_agrees"] is False for lab in labels),
                }
            )
        return out

    def _label(self, row: dict) -> dict[str, Any]:
        votes = [row["votes_0"], row["votes_1"], row["votes_2"]]
        expert = self.expert.get(row["objective"], {}).get(row["pair_id"])
        return {
            "objective": row["objective"],
            "source": source_name(row),
            "teacher": row["teacher"],
            "query": row["query"],
            "model": row["model"],
            "label": row["label"],
            "soft": row["soft"],
            "votes": votes,
            "split": sum(v > 0 for v in votes) > 1,
            "expert": expert,
            "expert_agrees": None if expert is None else _agrees(row["label"], expert),
            "prompt_hash": row["prompt_hash"],
            "created": row["created"],
        }

    # --- one pair ----------------------------------------------------------------------------------------

    def pair(self, pair_id: int) -> dict[str, Any]:
        """One pair: both trajectories' plotted features, its labels, and per prompt the text and replies."""
        if not self.store.has_pair(pair_id):
            raise KeyError(pair_id)
        batch = self.store.pair_batch(np.array([pair_id]))
        rows = [r for r in self.store.labels() if r["pair_id"] == pair_id]
        labels = [self._label(r) for r in rows]
        prompts = {}
        for r in rows:
            if r["teacher"] != HUMAN_TEACHER and r["prompt_hash"] not in prompts:
                prompts[r["prompt_hash"]] = self._prompt(r, pair_id)
        features = {
            side: {k: _finite(v[0]) for k, v in arrays.items() if k in PLOT_FEATURES}
            for side, arrays in (("a", batch.a), ("b", batch.b))
        }
        traj = {"a": int(batch.traj_a[0]), "b": int(batch.traj_b[0])}
        return {
            "pair_id": pair_id,
            "traj_a": traj["a"],
            "traj_b": traj["b"],
            "clips": {side: self.store.joint_states(t) is not None for side, t in traj.items()},
            "horizon": batch.horizon,
            "features": features,
            "labels": labels,
            "prompts": list(prompts.values()),
            "objectives": self.objectives(),
        }

    def _query(self, strategy: str, objectives: tuple[str, ...]) -> Query | None:
        key = (strategy, objectives)
        if key not in self._queries:
            try:
                queries = build_queries(strategy, load_objectives(list(objectives)))
            except (ConfigError, ValueError, KeyError):
                queries = []
            self._queries[key] = queries[0] if len(queries) == 1 else None
        return self._queries[key]

    def _prompt(self, row: dict, pair_id: int) -> dict[str, Any]:
        """The prompt behind a label, rebuilt from the store and checked against its hash, with every reply."""
        h = row["prompt_hash"]
        replies = self.store.replies_for(h)
        batch_ids = self.store.prompt_pairs(h)
        strategy = row["query"]
        objectives = (row["objective"],)
        if strategy == "mosq":
            objectives = tuple(sorted({r["objective"] for r in self.store.labels() if r["prompt_hash"] == h}))
        query = self._query(strategy, objectives)
        messages = None
        if query is not None and replies:
            prompt = render(query, self.store.pair_batch(batch_ids))
            if prompt.hash == h:
                messages = [dict(m) for m in prompt.messages]
        position = int(np.searchsorted(batch_ids, pair_id))
        outputs = query.outputs if query is not None else (row["objective"],)
        return {
            "prompt_hash": h,
            "query": strategy,
            "objectives": list(objectives),
            "batch_pairs": len(batch_ids),
            "position": position,
            "messages": messages,
            "replies": [self._reply(r, len(batch_ids), outputs, position) for r in replies],
            "computed": not replies,
        }

    @staticmethod
    def _reply(reply: dict, n: int, outputs: tuple[str, ...], position: int) -> dict[str, Any]:
        parsed = parse_reply(reply["text"], n, outputs)
        answers = {o: int(parsed.values[j, position]) for j, o in enumerate(outputs)}
        cost = (
            reply["prompt_tokens"] / 1e6 * DEFAULT_PRICE_INPUT + reply["completion_tokens"] / 1e6 * DEFAULT_PRICE_OUTPUT
        )
        return {**reply, "answers": answers, "issues": list(parsed.issues), "cost_usd": cost}

    def joint_states(self, traj_id: int) -> tuple[np.ndarray, int, int]:
        """A trajectory's joint states, the control steps between them and its terrain type; KeyError if none."""
        meta = self.store.trajectory_meta(traj_id)
        states = self.store.joint_states(traj_id) if meta is not None else None
        if states is None:
            raise KeyError(traj_id)
        return states[0], states[1], int(meta["terrain_type"])

    # --- agreement ---------------------------------------------------------------------------------------

    def agreement(self) -> dict[str, Any]:
        """Per objective: each pair of teacher settings' agreement, and each one's accuracy against the expert.

        Accuracy against the expert is :func:`mapl.eval.ranking.agreement`'s (an "equal" answer disagrees), over
        all the pairs a setting labelled and over the pairs a person labelled too.
        """
        table: dict[str, dict[str, dict[int, float]]] = defaultdict(dict)
        for row in self.store.labels():
            table[row["objective"]].setdefault(source_name(row), {})[row["pair_id"]] = row["label"]
        out = {}
        for objective, sources in sorted(table.items()):
            human = set().union(*(ids for s, ids in sources.items() if s.startswith(HUMAN_TEACHER + ":")))
            pairs = []
            for s, t in combinations(sorted(sources), 2):
                common = sorted(sources[s].keys() & sources[t].keys())
                agree = sum(_agrees(sources[s][p], sources[t][p]) for p in common)
                pairs.append({"a": s, "b": t, "common": len(common), "agree": agree,
                              "accuracy": agree / len(common) if common else None})  # fmt: skip
            expert = self.expert.get(objective, {})
            vs_expert = []
            if expert:
                from mapl.eval.ranking import agreement  # imports torch: only when there is an expert split
            for s in sorted(sources) if expert else ():
                row = {"source": s}
                for name, keep in (("all", None), ("human_pairs", human)):
                    ids = [p for p in sources[s] if p in expert and (keep is None or p in keep)]
                    got = agreement(np.array([sources[s][p] for p in ids]), np.array([expert[p] for p in ids]))
                    row[name] = got
                vs_expert.append(row)
            out[objective] = {"pairs": pairs, "expert": vs_expert if expert else []}
        return {"objectives": out, "has_expert": bool(self.expert)}

    # --- the one write -----------------------------------------------------------------------------------

    def add_label(self, body: Any) -> dict[str, Any]:
        """Validate a POSTed label strictly and store it as this person's; ValueError when it is not valid."""
        if not isinstance(body, dict) or set(body) != {"pair_id", "objective", "answer"}:
            raise ValueError("the body must be an object with exactly pair_id, objective and answer")
        pair_id, objective, answer = body["pair_id"], body["objective"], body["answer"]
        if type(pair_id) is not int or not self.store.has_pair(pair_id):
            raise ValueError("pair_id is not a pair of this store")
        if not isinstance(objective, str) or objective not in self.objectives():
            raise ValueError("unknown objective")
        if type(answer) is not int or answer not in (0, 1, 2):
            raise ValueError("answer must be 0, 1 or 2")
        written = self.store.add_human_label(pair_id, objective, answer, self.who)
        return {"written": written, "pair_id": pair_id, "objective": objective, "answer": answer}
