"""Structured answers: constraining a reply to exactly the JSON a preference query asks for.

For a batch of n pairs the reply must be a JSON array of n integers in {0, 1, 2} (for ``mosq`` an object of such
arrays, one per objective). Servers offer different ways to enforce that; each mode is a set of request fields:

- ``json_schema``: OpenAI's ``response_format {"type": "json_schema", ...}`` (OpenAI, vLLM, Ollama, llama-server);
  the array is wrapped in an object (``{"preferences": [...]}``) because OpenAI's strict mode wants one at the root;
  the parser takes an object holding exactly one fitting array.
- ``response_format``: llama.cpp-style ``{"type": "json_object", "schema": ...}`` (llama-cpp-python's server).
- ``grammar``: a GBNF grammar in the body (llama.cpp servers).
- ``none``: free text, as the paper.

``auto`` tries them in that order and keeps the first one the server accepts (see ``LLMTeacher``). A generic
``extra_body`` may carry anything else; the strings ``"$schema"`` and ``"$grammar"`` in it are replaced by this
batch's schema and grammar (e.g. ``{"guided_json": "$schema"}`` for vLLM's own parameter).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

MODES = ("auto", "json_schema", "response_format", "grammar", "none")
AUTO_ORDER = ("json_schema", "response_format", "grammar")
WRAP_KEY = "preferences"  # the object key of a json_schema answer that is one array
SCHEMA_PLACEHOLDER = "$schema"
GRAMMAR_PLACEHOLDER = "$grammar"


@dataclass(frozen=True)
class Answer:
    """The shape of one request's answer: ``n`` values per output; several outputs make a JSON object."""

    n: int
    outputs: tuple[str, ...] = ()  # empty: one array

    @property
    def values(self) -> int:
        return self.n * max(1, len(self.outputs))


def array_schema(n: int) -> dict:
    item = {"type": "integer", "enum": [0, 1, 2]}
    return {"type": "array", "items": item, "minItems": n, "maxItems": n}


def schema(answer: Answer) -> dict:
    """The JSON schema of the answer as the prompt asks for it (an array, or an object of arrays)."""
    if not answer.outputs:
        return array_schema(answer.n)
    props = {name: array_schema(answer.n) for name in answer.outputs}
    return {"type": "object", "properties": props, "required": list(answer.outputs), "additionalProperties": False}


def _object_schema(answer: Answer) -> dict:
    if answer.outputs:
        return schema(answer)
    props = {WRAP_KEY: array_schema(answer.n)}
    return {"type": "object", "properties": props, "required": [WRAP_KEY], "additionalProperties": False}


def grammar(answer: Answer) -> str:
    """A GBNF grammar for the answer, compact (no whitespace), spelt out without repetition operators."""
    array = '"[" ' + ' "," '.join(["v"] * answer.n) + ' "]"'
    if not answer.outputs:
        return f"root ::= {array}\nv ::= [0-2]\n"
    keys = ' "," '.join(f"{json.dumps(json.dumps(name) + ':')} arr" for name in answer.outputs)
    return f'root ::= "{{" {keys} "}}"\narr ::= {array}\nv ::= [0-2]\n'


def request_fields(mode: str, answer: Answer) -> tuple[dict | None, dict]:
    """(``response_format``, extra body fields) that constrain a reply under ``mode`` (not ``auto``)."""
    if mode == "json_schema":
        spec = {"name": "preferences", "strict": True, "schema": _object_schema(answer)}
        return {"type": "json_schema", "json_schema": spec}, {}
    if mode == "response_format":
        return {"type": "json_object", "schema": schema(answer)}, {}
    if mode == "grammar":
        return None, {"grammar": grammar(answer)}
    if mode == "none":
        return None, {}
    raise ValueError(f"unknown structured mode {mode!r}")


def expand_extra_body(extra: dict, answer: Answer) -> dict:
    """``extra`` with the placeholder strings replaced by this answer's schema and grammar (one level deep)."""
    values = {SCHEMA_PLACEHOLDER: lambda: schema(answer), GRAMMAR_PLACEHOLDER: lambda: grammar(answer)}

    def sub(v):
        if isinstance(v, str) and v in values:
            return values[v]()
        if isinstance(v, dict):
            return {k: sub(x) for k, x in v.items()}
        return v

    return {k: sub(v) for k, v in extra.items()}


def reply_token_budget(answer: Answer) -> int:
    """Completion tokens enough for the answer with some room for whitespace (a cap for local servers)."""
    return 4 * answer.values + 16 * max(1, len(answer.outputs)) + 32


def answer_for(strategy: str, outputs: Sequence[str], n: int) -> Answer:
    return Answer(n, tuple(outputs) if strategy == "mosq" else ())
