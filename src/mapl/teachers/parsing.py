"""Reading untrusted replies: recover the preference values that are unambiguous, never invent one.

A reply should be a JSON array of n values in {0, 1, 2} (a JSON object of such arrays for a multi-objective
query). Accepted with a note: code fences, prose around the JSON, trailing commas, values written as "1" or 1.0,
an object holding exactly one fitting array. Partly usable: truncated JSON (the values before the cut, each at
its own position) and out-of-range values (that position is missing). Unusable: no array, an array of the wrong
length (which pair is missing is unknowable), several different candidate arrays, a reply longer than
``MAX_REPLY_CHARS`` (refused before it is read).

Replies are untrusted, so reading one is linear in its size and never recurses on its nesting: one pass finds
the bracketed spans, and only spans nested at most ``MAX_DEPTH`` deep are handed to the JSON decoder.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

MISSING = -1
MAX_REPLY_CHARS = 100_000  # about 25k tokens: far above any answer, far below what hurts to scan
MAX_DEPTH = 3  # the deepest fitting answer: {"objective": [[0, 1, ...]]}

# kinds of trouble, counted in the run summary
EMPTY = "empty_reply"
FENCED = "code_fence"
PROSE = "text_around_json"
TRAILING_COMMA = "trailing_comma"
TRUNCATED = "truncated"
WRONG_LENGTH = "wrong_length"
BAD_VALUE = "bad_value"
NO_ARRAY = "no_array"
AMBIGUOUS = "ambiguous"
MISSING_OBJECTIVE = "missing_objective"
TOO_LARGE = "too_large"
RECOVERED_KINDS = (FENCED, PROSE, TRAILING_COMMA)

_FENCE = re.compile(r"```[A-Za-z0-9_+-]*[ \t]*\n?(.*?)(?:```|\Z)", re.DOTALL)
_TRAILING = re.compile(r",(\s*[\]}])")
_SPECIAL = re.compile(r'[\[\]{}"\\]')


@dataclass
class ParseResult:
    """Values (outputs, n) with -1 where missing, and the kinds of trouble met."""

    values: np.ndarray
    issues: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return bool(np.all(self.values >= 0))

    @property
    def found(self) -> int:
        return int(np.sum(self.values >= 0))

    @property
    def reason(self) -> str:
        bad = [i for i in self.issues if i not in RECOVERED_KINDS]
        return ", ".join(dict.fromkeys(bad)) or "incomplete"


def _value(v: object) -> int:
    if isinstance(v, bool):
        return MISSING
    if isinstance(v, int) and v in (0, 1, 2):
        return v
    if isinstance(v, float) and v in (0.0, 1.0, 2.0):
        return int(v)
    if isinstance(v, str) and v.strip() in ("0", "1", "2"):
        return int(v.strip())
    return MISSING


def _values(items: list, issues: list[str]) -> np.ndarray:
    out = np.array([_value(v) for v in items], dtype=np.int8)
    if np.any(out == MISSING):
        issues.append(BAD_VALUE)
    return out


def _single(obj: object, n: int, issues: list[str]) -> np.ndarray | None:
    """One output's values from a decoded JSON value, or None when it does not fit."""
    if isinstance(obj, dict):
        lists = [v for v in obj.values() if isinstance(v, list)]
        if len(lists) != 1:
            return None
        obj = lists[0]
    if isinstance(obj, list) and len(obj) == 1 and isinstance(obj[0], list) and n != 1:
        obj = obj[0]  # [[...]]
    if not isinstance(obj, list) or any(isinstance(v, list | dict) for v in obj):
        return None
    if len(obj) != n:
        issues.append(WRONG_LENGTH)
        return None
    return _values(obj, issues)


def _multi(obj: object, n: int, outputs: Sequence[str], issues: list[str]) -> np.ndarray | None:
    out = np.full((len(outputs), n), MISSING, np.int8)
    if isinstance(obj, list) and len(obj) == len(outputs) and all(isinstance(v, list) for v in obj):
        obj = dict(zip(outputs, obj, strict=True))
    if not isinstance(obj, dict):
        return None
    lowered = {str(k).strip().lower(): v for k, v in obj.items()}
    hit = False
    for i, name in enumerate(outputs):
        if name.lower() not in lowered:
            issues.append(MISSING_OBJECTIVE)
            continue
        vals = _single(lowered[name.lower()], n, issues)
        if vals is not None:
            out[i], hit = vals, True
    return out if hit else None


def _spans(text: str) -> tuple[list[int], list[int], list[int], list[int]]:
    """Every balanced ``[...]`` or ``{...}`` of ``text``, in one pass over its brackets, quotes and backslashes:
    starts, ends (-1: never closed), nesting depths and parents (-1: none), in order of their start.

    Strings are skipped only inside brackets, so a stray quote in prose hides nothing. Plain lists of ints
    keep a hostile reply of 10^5 brackets from making 10^5 objects for the garbage collector to walk.
    """
    starts: list[int] = []
    ends: list[int] = []
    depths: list[int] = []
    parents: list[int] = []
    stack: list[int] = []
    closers: list[str] = []
    in_string, skip = False, -1
    for m in _SPECIAL.finditer(text):
        i, ch = m.start(), m.group()
        if i == skip:  # the character after a backslash in a string
            continue
        if in_string:
            if ch == "\\":
                skip = i + 1
            elif ch == '"':
                in_string = False
        elif ch in "[{":
            parents.append(stack[-1] if stack else -1)
            stack.append(len(starts))
            closers.append("]" if ch == "[" else "}")
            starts.append(i)
            ends.append(-1)
            depths.append(1)
        elif not stack:
            continue
        elif ch == '"':
            in_string = True
        elif ch == closers[-1]:
            j = stack.pop()
            closers.pop()
            ends[j] = i + 1
            if stack:
                depths[stack[-1]] = max(depths[stack[-1]], depths[j] + 1)
    return starts, ends, depths, parents


def _decode(fragment: str) -> tuple[object, bool]:
    """``(value, True)`` for a JSON fragment (the caller has checked its depth), else ``(None, False)``."""
    try:
        return json.loads(fragment), True
    except (ValueError, RecursionError):
        return None, False


def _candidates(text: str) -> tuple[list[object], bool]:
    """JSON values decoded from ``text``: the whole of it (flag True), else each array/object found in it.

    The outermost spans are tried first; one nested deeper than ``MAX_DEPTH`` is not decoded, and one that is
    too deep or does not decode gives way to the spans inside it. So no character is decoded more than
    ``MAX_DEPTH`` times and the JSON decoder never recurses deeper than that.
    """
    starts, ends, depths, parents = _spans(text)
    covered = bytearray(len(starts))  # inside a span that decoded
    found: list[object] = []
    whole = False
    for j, parent in enumerate(parents):
        if parent >= 0 and covered[parent]:
            covered[j] = 1
        elif ends[j] >= 0 and depths[j] <= MAX_DEPTH:
            value, ok = _decode(text[starts[j] : ends[j]])
            if ok:
                covered[j] = 1
                found.append(value)
                whole = whole or (starts[j], ends[j]) == (0, len(text))
    return found, whole and len(found) == 1


def _prefix(text: str, n: int, issues: list[str]) -> np.ndarray | None:
    """Values before the cut of a truncated array ``[a, b, c, d`` (the last, maybe cut, token is dropped).

    Each comma promises one more element, so an array showing ``n`` commas or more is too long, however it
    would have ended: that is a wrong length, not ``n`` answers.
    """
    start = text.find("[")
    if start < 0:
        return None
    rest = text[start + 1 :]
    if "]" in rest:  # a complete array: decoding it failed for another reason
        return None
    tokens = rest.split(",")
    if len(tokens) > n:
        issues.append(WRONG_LENGTH)
        return None
    out = []
    for tok in tokens[:-1]:
        tok = tok.strip().strip('"')
        if tok not in ("0", "1", "2"):
            break
        out.append(int(tok))
    if not out:
        return None
    full = np.full(n, MISSING, np.int8)
    full[: len(out)] = out
    return full


def _multi_prefix(text: str, n: int, outputs: Sequence[str], issues: list[str]) -> np.ndarray | None:
    """A truncated object of arrays: complete arrays as they are, the cut one up to its cut."""
    out = np.full((len(outputs), n), MISSING, np.int8)
    for i, name in enumerate(outputs):
        m = re.search(rf'"{re.escape(name)}"\s*:\s*\[', text, re.IGNORECASE)
        if not m:
            continue
        rest = text[m.end() - 1 :]
        close = rest.find("]")
        if close < 0:
            vals = _prefix(rest, n, issues)
        elif rest.count("[", 0, close) + rest.count("{", 0, close) <= MAX_DEPTH:
            value, ok = _decode(rest[: close + 1])
            vals = _single(value, n, []) if ok else None
        else:
            vals = None
        if vals is not None:
            out[i] = vals
    return out if np.any(out >= 0) else None


def parse_reply(text: str | None, n: int, outputs: Sequence[str] = ("label",)) -> ParseResult:
    """Parse a reply expected to rank ``n`` pairs on ``outputs`` (more than one: a JSON object per output)."""
    k = len(outputs)
    empty = np.full((k, n), MISSING, np.int8)
    if not text or not text.strip():
        return ParseResult(empty, [EMPTY])
    if len(text) > MAX_REPLY_CHARS:
        return ParseResult(empty, [TOO_LARGE])
    notes: list[str] = []  # recoverable formatting trouble
    body = text.strip()
    fenced = [f.strip() for f in _FENCE.findall(body) if f.strip()]
    if "```" in body:
        notes.append(FENCED)
    sources = fenced or [body]
    fits: dict[bytes, tuple[np.ndarray, list[str]]] = {}
    misfits: list[str] = []
    for i, src in enumerate(sources):
        sources[i] = fixed = _TRAILING.sub(r"\1", src)
        if fixed != src:
            notes.append(TRAILING_COMMA)
        values, whole = _candidates(fixed)
        if values and not whole:
            notes.append(PROSE)
        for v in values:
            issues: list[str] = []
            got = _multi(v, n, outputs, issues) if k > 1 else _single(v, n, issues)
            if got is None:
                misfits += issues
            else:
                fits[got.tobytes()] = (got.reshape(k, n), issues)
    notes = list(dict.fromkeys(notes))
    if len(fits) > 1:
        return ParseResult(empty, [*notes, AMBIGUOUS])
    if fits:
        values, issues = next(iter(fits.values()))
        return ParseResult(values, [*notes, *issues])
    for src in sources:
        cut: list[str] = []
        part = _prefix(src, n, cut) if k == 1 else _multi_prefix(src, n, outputs, cut)
        if part is not None:
            return ParseResult(part.reshape(k, n), [*notes, TRUNCATED, *cut])
        misfits += [TRUNCATED, *cut] if cut else []
    return ParseResult(empty, [*notes, *(dict.fromkeys(misfits) or [NO_ARRAY])])
