"""The labeler's direct path: a teacher that computes its answers is asked for arrays, not text.

Labels must be those of the text path (render, reply, cache, parse) for the same teacher and seed; reruns,
re-votes and failures must behave as they do there.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from mapl.objectives.prompts import build_queries
from mapl.objectives.spec import load_objectives
from mapl.store.label_store import LabelStore
from mapl.teachers import labeler as labeler_module
from mapl.teachers.labeler import Labeler, LabelSettings, answers_hash
from mapl.teachers.rule_teacher import RuleTeacher
from mapl.teachers.teacher import FatalTeacherError, TeacherError, computes_answers

from .helpers import filled_store

OBJECTIVES = load_objectives()
MOMQ = build_queries("momq", OBJECTIVES)
VOTED = ("pair_id", "objective", "query", "model", "teacher", "label", "soft", "votes_0", "votes_1", "votes_2")


class TextRule(RuleTeacher):
    """The same rule teacher, answering through reply text only."""

    answers = None


class Failing(RuleTeacher):
    """The rule teacher, except that the calls numbered in ``fail`` raise ``error``."""

    def __init__(self, error: Exception, *fail: int) -> None:
        super().__init__(sample_flip_rate=0.2, seed=1)
        self.error, self.fail, self.calls = error, set(fail), 0

    def answers(self, query, batch, sample):
        self.calls += 1
        if self.calls in self.fail:
            raise self.error
        return super().answers(query, batch, sample)


def label(store, teacher, pair_ids, queries=MOMQ, **settings):
    return Labeler(store, teacher, queries, LabelSettings(**settings)).label(pair_ids)


def voted(store) -> list[tuple]:
    return [tuple(row[c] for c in VOTED) for row in store.labels()]


@pytest.fixture
def twin(tmp_path):
    """A second store holding the same trajectories and pairs as ``store``."""
    with LabelStore.open(tmp_path / "twin.sqlite") as s:
        yield s


@pytest.mark.parametrize("strategy", ["momq", "mosq", "sosq"])
@pytest.mark.parametrize("votes", [1, 3, 5])
def test_labels_match_the_text_path(store, twin, strategy, votes):
    pair_ids = filled_store(store, n_pairs=45)
    assert np.array_equal(filled_store(twin, n_pairs=45), pair_ids)
    queries = build_queries(strategy, OBJECTIVES)
    direct = label(store, RuleTeacher(sample_flip_rate=0.2, seed=7), pair_ids, queries, votes=votes)
    text = label(twin, TextRule(sample_flip_rate=0.2, seed=7), pair_ids, queries, votes=votes, batch_size=7)
    assert voted(store) == voted(twin) and len(voted(store)) == 45 * len(queries[0].outputs) * len(queries)
    assert direct.labels_written == text.labels_written and text.cache_hits == 0 < text.requests
    assert {row["samples"] for row in store.labels()} == {votes}
    if votes > 1:  # the sample flips made some votes disagree, so the comparison saw soft labels too
        assert any(0 < row["soft"] < 1 and row["soft"] != 0.5 for row in store.labels())


def test_the_direct_path_asks_k_times_per_batch_and_caches_nothing(store):
    pair_ids = filled_store(store, n_pairs=40)
    teacher = RuleTeacher()
    s = label(store, teacher, pair_ids, votes=3)
    assert computes_answers(teacher) and not computes_answers(TextRule())
    assert s.batches == s.batches_done == 3 and s.requests == 9 and s.teacher == {"requests": 9}
    assert s.cache_hits == s.reasks == 0 and store.count_replies() == 0 and s.labels_written == 120
    assert "requests: 9 answered, 0 from cache, 0 re-asks" in s.lines()
    hashes = {row["objective"]: row["prompt_hash"] for row in store.labels()}
    assert len(set(hashes.values())) == 3 and all(re.fullmatch("[0-9a-f]{32}", h) for h in hashes.values())
    for query in MOMQ:
        assert hashes[query.name] == answers_hash(query, teacher.cache_model(query), pair_ids)
    assert answers_hash(MOMQ[0], RuleTeacher(seed=1).cache_model(MOMQ[0]), pair_ids) != hashes["velocity"]


def test_a_rerun_skips_labeled_pairs_and_overwrite_revotes_the_same_labels(store, twin):
    pair_ids = filled_store(store, n_pairs=40)
    filled_store(twin, n_pairs=40)
    label(store, RuleTeacher(seed=2), pair_ids[:25])  # a first run cut short
    resumed = label(store, RuleTeacher(seed=2), pair_ids)
    assert resumed.batches_done == 3 and resumed.labels_written == 120
    label(twin, RuleTeacher(seed=2), pair_ids)
    assert voted(store) == voted(twin)  # the same labels as one uninterrupted run
    skipped = label(store, RuleTeacher(seed=2), pair_ids)
    assert skipped.batches_skipped == 3 and skipped.requests == 0 and skipped.labels_written == 0
    revoted = label(store, RuleTeacher(seed=2), pair_ids, overwrite=True)
    assert revoted.batches_done == 3 and revoted.requests == 9 and voted(store) == voted(twin)
    last_run = store._con.execute("SELECT max(run_id) FROM runs").fetchone()[0]
    assert {row["run_id"] for row in store.labels()} == {last_run}  # every label was written again


def test_large_calls_are_cut_into_batches_of_direct_batch_pairs(store, twin, monkeypatch):
    monkeypatch.setattr(labeler_module, "DIRECT_BATCH", 16)
    pair_ids = filled_store(store, n_pairs=40)
    filled_store(twin, n_pairs=40)
    s = label(store, RuleTeacher(seed=4), pair_ids, votes=3)
    assert s.batches == s.batches_done == 9 and s.requests == 27
    label(twin, TextRule(seed=4), pair_ids, votes=3)
    assert voted(store) == voted(twin)
    assert len({row["prompt_hash"] for row in store.labels()}) == 9


def test_a_failed_call_fails_its_batch_only(store):
    pair_ids = filled_store(store, n_pairs=30)
    s = label(store, Failing(TeacherError("teacher_busy"), 2), pair_ids, votes=3)  # the first batch's 2nd sample
    assert s.batches_failed == 1 and s.batches_done == 2 and s.transport_failures == {"teacher_busy": 1}
    assert s.labels_written == 60 and s.pairs_without_label == 30 and s.requests == 7
    failures = store._con.execute("SELECT query, kind FROM failures").fetchall()
    assert failures == [("velocity", "teacher_busy")]
    assert label(store, RuleTeacher(), pair_ids).batches_skipped == 2  # a rerun labels the failed batch


def test_a_broken_teacher_costs_its_batch_and_a_fatal_error_stops_the_run(store):
    pair_ids = filled_store(store, n_pairs=30)
    s = label(store, Failing(ValueError("a bug"), 1), pair_ids, votes=1)
    assert s.transport_failures == {"teacher_crashed": 1} and s.batches_done == 2
    s = label(store, Failing(FatalTeacherError("budget", "spent"), 1), pair_ids, votes=1, overwrite=True)
    assert s.stopped == "budget: spent" and s.requests == 0 and s.batches_failed == 0
    assert "stopped early: budget: spent" in s.lines()


def test_answers_of_the_wrong_shape_or_undefined_give_no_label(store):
    class Odd(RuleTeacher):
        def answers(self, query, batch, sample):
            got = super().answers(query, batch, sample)
            if query.name == "velocity":
                return {k: v[:-1] for k, v in got.items()}  # one answer short
            return {k: np.where(np.arange(len(v)) < 4, -1, v) for k, v in got.items()}  # 4 pairs unanswered

    pair_ids = filled_store(store, n_pairs=10)
    s = label(store, Odd(), pair_ids, votes=3)
    assert s.transport_failures == {"teacher_crashed": 1} and s.batches_failed == 1 and s.batches_done == 2
    assert s.labels_written == 2 * 6 and s.pairs_without_label == 10 + 2 * 4
    kinds = [k for (k,) in store._con.execute("SELECT kind FROM failures ORDER BY failure_id")]
    assert kinds == ["teacher_crashed", "no_valid_answer", "no_valid_answer"]
