"""Replies built to break the label path: deep nesting, huge or cut-off replies, a parser that fails.

Each must cost at most its own answer: the run finishes, the store is not poisoned, a rerun asks nothing it
already has and never reads a reply it has marked unusable.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapl.objectives.prompts import MAX_ECHO_CHARS, build_queries
from mapl.objectives.spec import load_objectives
from mapl.teachers import labeler as labeler_module
from mapl.teachers.labeler import UNREADABLE, Labeler, LabelSettings, LabelSummary
from mapl.teachers.parsing import MAX_REPLY_CHARS, TOO_LARGE, WRONG_LENGTH, parse_reply
from mapl.teachers.rule_teacher import RuleTeacher
from mapl.teachers.teacher import Reply, Request, TeacherError

from .helpers import filled_store

VELOCITY = build_queries("momq", load_objectives())[:1]


class Scripted(RuleTeacher):
    """The exact rule teacher, except that its first replies are the given texts (or errors)."""

    model = "scripted"
    answers = None  # replies are what these tests send: the text path, not the rule teacher's direct one

    def __init__(self, *first: str | TeacherError) -> None:
        super().__init__(error_rates={"all": 0.0}, sample_flip_rate=0.0)
        self.first, self.requests_seen = list(first), []

    def ask(self, request: Request) -> Reply:
        self.requests_seen.append(request)
        if self.first:
            text = self.first.pop(0)
            if isinstance(text, TeacherError):
                raise text
            return Reply(text)
        return super().ask(request)


def label(store, teacher, pair_ids, **settings) -> LabelSummary:
    return Labeler(store, teacher, VELOCITY, LabelSettings(votes=1, **settings)).label(pair_ids)


@pytest.mark.parametrize("hostile", ["[" * 5000, '{"velocity": ' * 3000, "[[[[" * 2000 + "]]]]" * 2000])
def test_a_deeply_nested_reply_is_reasked_and_a_rerun_asks_nothing(store, hostile):
    pair_ids = filled_store(store, n_pairs=20)
    teacher = Scripted(hostile)
    s = label(store, teacher, pair_ids)
    assert s.reasks == 1 and s.labels_written == 20 and s.pairs_without_label == 0
    again = Scripted()
    s = label(store, again, pair_ids, overwrite=True)  # re-vote from the cache: the hostile reply is read again
    assert not again.requests_seen and s.cache_hits == 2 and s.labels_written == 20


def test_a_huge_reply_is_refused_unread_and_the_reask_quotes_only_its_start(store):
    pair_ids = filled_store(store, n_pairs=20)
    teacher = Scripted("[1, " * (MAX_REPLY_CHARS // 2))
    s = label(store, teacher, pair_ids)
    assert s.reply_issues[TOO_LARGE] == 1 and s.labels_written == 20
    quoted = teacher.requests_seen[1].prompt.messages[-2]["content"]
    assert len(quoted) < MAX_ECHO_CHARS + 40 and quoted.endswith("cut ...]")
    first = teacher.requests_seen[0].prompt.hash
    assert store.unusable_reason(teacher.cache_model(VELOCITY[0]), first, 0) == TOO_LARGE


def test_a_reply_the_parser_fails_on_is_marked_and_never_read_again(store, monkeypatch):
    pair_ids = filled_store(store, n_pairs=20)
    poison, reads = "[0, 1, 2, POISON", []

    def fragile(text, n, outputs=("label",)):
        reads.append(text)
        if text == poison:
            raise ValueError("a parser bug")
        return parse_reply(text, n, outputs)

    monkeypatch.setattr(labeler_module, "parse_reply", fragile)
    s = label(store, Scripted(poison), pair_ids)
    assert s.reply_issues[UNREADABLE] == 1 and s.reasks == 1 and s.labels_written == 20
    reads.clear()
    again = Scripted()
    s = label(store, again, pair_ids, overwrite=True)
    assert poison not in reads and not again.requests_seen and s.reply_issues[UNREADABLE] == 1


def test_a_cut_reply_showing_too_many_answers_stores_no_vote(store):
    pair_ids = filled_store(store, n_pairs=4)
    cut = "[1, 0, 2, 1, 2"  # five elements begun for four pairs: no way to tell which four were meant
    assert WRONG_LENGTH in parse_reply(cut, 4).issues and not parse_reply(cut, 4).found
    assert not parse_reply("[1, 1, 1, 1,", 4).found
    s = label(store, Scripted(cut, cut, cut), pair_ids, max_reasks=2)
    assert s.labels_written == 0 and s.pairs_without_label == 4 and s.reply_issues[WRONG_LENGTH] == 3


def test_failed_batches_count_as_pairs_without_a_label(store):
    pair_ids = filled_store(store, n_pairs=30)
    s = label(store, Scripted(TeacherError("server_error")), pair_ids, batch_size=20)
    assert s.batches_failed == 1 and s.labels_written == 10
    assert s.pairs_without_label == 20
    assert any("without a label: 20" in line for line in s.lines())


@pytest.mark.parametrize("retries, words", [(0, "(0 retried)"), (3, "(3 retried)")])
def test_the_summary_says_how_many_http_errors_were_retried(retries, words):
    s = LabelSummary(teacher={"http_requests": 5.0, "retries": float(retries), "error_500": 2.0})
    line = next(line for line in s.lines() if line.startswith("HTTP errors"))
    assert line == f"HTTP errors: 500 2 {words}"


def test_votes_from_a_rerun_match_the_first_run(store):
    pair_ids = filled_store(store, n_pairs=20)
    label(store, Scripted("[" * 3000), pair_ids)
    first = np.array([row["label"] for row in store.labels()])
    label(store, Scripted(), pair_ids, overwrite=True)
    assert np.array_equal(first, [row["label"] for row in store.labels()])
