"""Majority vote over K answers per pair, keeping the counts as a soft label.

Answers: 0 (trajectory 0 better), 1 (trajectory 1 better), 2 (equal); -1 is a missing answer and does not vote.
Labels follow the paper: y = 0 when trajectory 0 is preferred, 1 when trajectory 1 is, 0.5 when equal. The hard
label is the most frequent answer; a tie between answers gives 0.5 (the teacher is undecided, and no side is
invented). The soft label is the mean of the votes' y values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ANSWER_Y = np.array([0.0, 1.0, 0.5])


@dataclass(frozen=True)
class Votes:
    counts: np.ndarray  # (n, 3) votes for answers 0, 1, 2
    label: np.ndarray  # (n,) hard y in {0, 0.5, 1}; NaN where nobody voted
    soft: np.ndarray  # (n,) mean y of the votes; NaN where nobody voted

    @property
    def voted(self) -> np.ndarray:
        return self.counts.sum(axis=1) > 0


def vote(answers: np.ndarray) -> Votes:
    """Votes from answers (K, n) in {-1, 0, 1, 2}."""
    answers = np.asarray(answers)
    counts = np.stack([(answers == a).sum(axis=0) for a in range(3)], axis=1)
    total = counts.sum(axis=1)
    top = counts.max(axis=1, keepdims=True)
    winners = counts == top
    tie = winners.sum(axis=1) > 1
    label = ANSWER_Y[counts.argmax(axis=1)]
    label = np.where(tie, 0.5, label)
    with np.errstate(invalid="ignore", divide="ignore"):
        soft = (counts @ ANSWER_Y) / total
    label = np.where(total > 0, label, np.nan)
    return Votes(counts=counts, label=label, soft=soft)
