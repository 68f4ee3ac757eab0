"""The teacher interface shared by the LLM and the offline rule teacher.

A teacher answers one request (a query, a batch of pairs, a sample index, the rendered prompt) with raw reply
text. Everything around it (caching, voting, re-asking, storing) is the labeler's job and works the same for
every teacher; retries of a failed transport are the LLM teacher's own business.

A teacher that computes its answers (free, and deterministic given its settings and the pairs: the rule teacher)
may also offer ``answers`` (:class:`DirectTeacher`): the labeler then asks it for arrays directly, with no prompt,
reply text or reply cache, and votes and stores them as it does parsed replies.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mapl.objectives.prompts import PairBatch, Prompt, Query


@dataclass(frozen=True)
class Request:
    query: Query
    batch: PairBatch
    sample: int  # 0..K-1: which of the K answers to the same prompt this is
    prompt: Prompt


@dataclass(frozen=True)
class Reply:
    text: str
    prompt_tokens: int = 0
    completion_tokens: int = 0
    finish_reason: str | None = None


class TeacherError(Exception):
    """A request that got no reply; ``kind`` names why (timeout, rate_limited, server_error, ...)."""

    def __init__(self, kind: str, message: str = "") -> None:
        super().__init__(message or kind)
        self.kind = kind


class FatalTeacherError(TeacherError):
    """No further request can succeed (bad key, unknown model, spent budget): the run stops cleanly."""


class Teacher(Protocol):
    name: str  # "llm" or "rule"
    model: str
    temperature: float | None
    concurrency: int  # how many requests may be in flight at once

    def cache_model(self, query: Query) -> str:
        """The model part of the reply-cache key: whatever, besides the prompt, shapes the answer."""
        ...

    def check(self, queries: Sequence[Query]) -> None:
        """Raise ``ConfigError`` if this teacher cannot answer these queries."""
        ...

    def ask(self, request: Request) -> Reply:
        """Answer one request, or raise ``TeacherError``."""
        ...

    def usage(self) -> dict[str, float]:
        """Counters for the run summary (requests, tokens, cost...)."""
        ...


class DirectTeacher(Teacher, Protocol):
    """A teacher whose answers are computed, not written: asking it again gives the same answers at no cost."""

    def answers(self, query: Query, batch: PairBatch, sample: int) -> dict[str, np.ndarray]:
        """Per output of ``query``, answers (n,) in {0, 1, 2} (-1: none) for sample ``sample``; or raise."""
        ...


def computes_answers(teacher: Teacher) -> bool:
    """Whether ``teacher`` is a :class:`DirectTeacher` (a subclass may opt out with ``answers = None``)."""
    return callable(getattr(teacher, "answers", None))
