"""The teacher interface shared by the LLM and the offline rule teacher.

A teacher answers one request (a query, a batch of pairs, a sample index, the rendered prompt) with raw reply
text. Everything around it (caching, voting, re-asking, storing) is the labeler's job and works the same for
every teacher; retries of a failed transport are the LLM teacher's own business.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from mapl.prefs.prompts import PairBatch, Prompt, Query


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
