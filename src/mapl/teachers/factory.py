"""The teacher a run's settings name: the offline rule teacher or an LLM behind an OpenAI-compatible URL."""

from __future__ import annotations

from typing import Any

from mapl.errors import ConfigError
from mapl.teachers.rule_teacher import DEFAULT_SAMPLE_FLIP_RATE


def make_teacher(settings: dict[str, Any]):
    """A teacher from ``teachers.cli.teacher_settings`` output (or the same dict read back from a run's config)."""
    settings = dict(settings)
    kind = settings.pop("kind", "rule")
    if kind == "rule":
        from mapl.teachers.rule_teacher import RuleTeacher

        return RuleTeacher(
            settings.get("error_rates") or {},
            sample_flip_rate=settings.get("sample_flip_rate", DEFAULT_SAMPLE_FLIP_RATE),
            seed=settings.get("seed", 0),
        )
    if kind != "llm":
        raise ConfigError(f"unknown teacher {kind!r}: use 'rule' or 'llm'")
    from mapl.teachers.llm import LLMConfig, LLMTeacher

    return LLMTeacher(LLMConfig(**settings))
