"""Property-based fuzzing of the two readers of untrusted text: the reply parser and the reward-code validator.

The suite runs a few hundred inputs per property; ``benchmarks/fuzz_untrusted.py`` runs the same properties on
10,000 or more (``MAPL_FUZZ_EXAMPLES``) and prints the counts. Each property asserts: no exception (other than
the validator's own ``RewardCodeError``), output of the promised shape and values, and time linear in the size.
"""

from __future__ import annotations

import ast
import json
import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapl.methods.reward_code import MAX_CODE_CHARS, RewardCodeError, extract_code, validate
from mapl.teachers.parsing import MAX_REPLY_CHARS, TOO_LARGE, WRONG_LENGTH, parse_reply

EXAMPLES = int(os.environ.get("MAPL_FUZZ_EXAMPLES", "300"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
OUTPUTS = ("velocity", "stability", "smoothness")
FIELDS = ("base_lin_vel", "commands", "roll", "pitch", "base_height")
SECONDS_PER_CHAR = 50e-6  # the measured worst case is about 3 us per character; this leaves room for a busy CPU
STATS: dict[str, dict] = {}  # per function: inputs, characters, worst time and its input size


def timed(fn, text: str, *args):
    """``fn(text, *args)``, its CPU time (this thread's, so other processes on the cores do not count) checked
    against a linear bound and recorded."""
    started = time.thread_time()
    try:
        return fn(text, *args)
    finally:
        seconds = time.thread_time() - started
        stats = STATS.setdefault(fn.__name__, {"inputs": 0, "chars": 0, "worst_s": 0.0, "worst_chars": 0})
        stats["inputs"] += 1
        stats["chars"] += len(text)
        if seconds > stats["worst_s"]:
            stats["worst_s"], stats["worst_chars"] = seconds, len(text)
        assert seconds < 1.0 + SECONDS_PER_CHAR * len(text), f"{seconds:.3f} s for {len(text)} characters"


# --- replies ---------------------------------------------------------------------------------------------
answer = st.lists(st.integers(0, 2), min_size=1, max_size=25)
scalar = st.one_of(st.integers(-3, 5), st.sampled_from(["0", "1", "2", "x", ""]), st.none(), st.booleans())
json_value = st.recursive(
    scalar,
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.sampled_from([*OUTPUTS, "a"]), inner, max_size=4),
    max_leaves=30,
)
noise = st.text(alphabet='[]{}",:012 \\\n`xjson', max_size=400)


@st.composite
def replies(draw) -> str:
    """Texts an LLM (or an attacker behind one) might send: answers, JSON of any shape, brackets, prose, cuts."""
    kind = draw(st.sampled_from(["answer", "json", "noise", "deep", "repeat", "text"]))
    if kind == "answer":
        text = json.dumps(draw(answer))
    elif kind == "json":
        text = json.dumps(draw(json_value))
    elif kind == "noise":
        text = draw(noise)
    elif kind == "deep":
        depth = draw(st.integers(1, 20_000))
        text = draw(st.sampled_from(["[", "{", '["', '{"a":', "[1,"])) * depth + draw(noise)
    elif kind == "repeat":
        text = draw(st.sampled_from(["[1]", "[0,1,2]", '"', "[", "]", "```\n", ", "])) * draw(st.integers(1, 30_000))
    else:
        text = draw(st.text(max_size=300))
    if draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]  # cut off, as a reply stopped by the token limit
    if draw(st.booleans()):
        text = draw(st.sampled_from(["", "Sure:\n", "```json\n", "Pair [1]: "])) + text + draw(noise)
    return text


def check_reply(text: str, n: int, outputs: tuple[str, ...]) -> None:
    result = timed(parse_reply, text, n, outputs)
    assert result.values.shape == (len(outputs), n)
    assert set(np.unique(result.values).tolist()) <= {-1, 0, 1, 2}
    assert result.complete == bool(np.all(result.values >= 0))


@FUZZ
@given(replies(), st.integers(1, 25), st.sampled_from([("label",), OUTPUTS]))
def test_any_reply_parses_to_the_promised_shape_in_linear_time(text, n, outputs):
    check_reply(text, n, outputs)


@FUZZ
@given(answer, st.integers(1, 5), st.data())
def test_an_array_of_another_length_is_never_an_answer(values, extra, data):
    n = len(values)
    longer = values + [1] * extra
    assert (parse_reply(json.dumps(longer), n).values == -1).all()
    if n > extra:
        assert (parse_reply(json.dumps(values[:-extra]), n).values == -1).all()
    cut = json.dumps(longer)[: -data.draw(st.integers(1, 3))]  # cut after n + 1 elements began
    if cut.count(",") >= n:
        result = parse_reply(cut, n)
        assert (result.values == -1).all() and WRONG_LENGTH in result.issues


@FUZZ
@given(st.integers(MAX_REPLY_CHARS + 1, 4 * MAX_REPLY_CHARS), st.sampled_from(["[", "[0,1,2]", '"', "x"]))
def test_a_reply_too_large_is_refused_before_it_is_read(size, unit):
    text = (unit * (size // len(unit) + 1))[:size]
    started = time.thread_time()
    result = parse_reply(text, 3)
    assert time.thread_time() - started < 0.05
    assert result.issues == [TOO_LARGE] and (result.values == -1).all()


# --- reward code -----------------------------------------------------------------------------------------
atoms = st.sampled_from(
    ['s["roll"]', 's["commands"][:, 0]', "1", "2.5", "9", "x", "np.pi", "np.exp(x)", "abs(x)", "True", "'a'",
     "__import__('os')", "open('f')", "x.__class__", "np.load", "y", "s[0]", "(lambda: 1)()", "[i for i in x]"]
)  # fmt: skip
ops = st.sampled_from([" + ", " - ", " * ", " / ", " ** ", " < ", " and ", " if x else ", " @ ", " % ", " // "])


@st.composite
def expressions(draw) -> str:
    parts = [draw(atoms)]
    for _ in range(draw(st.integers(0, 8))):
        parts += [draw(ops), draw(atoms)]
    expr = "".join(parts)
    for _ in range(draw(st.integers(0, 3))):
        expr = draw(st.sampled_from(["({})", "-{}", "np.sqrt({})", "{} ** 2", "9 ** {}", "not {}"])).format(expr)
    return expr


@st.composite
def programs(draw) -> str:
    """Reward programs: valid ones, near misses, hostile ones, and pathological sizes and nestings."""
    kind = draw(st.sampled_from(["function", "chain", "unary", "parens", "powers", "text"]))
    if kind == "function":
        lines = [f"    x = {draw(expressions())}" for _ in range(draw(st.integers(0, 4)))]
        body = "\n".join(["def compute_reward(s):", '    x = s["roll"]', *lines, f"    return {draw(expressions())}"])
    elif kind == "chain":
        body = "def compute_reward(s):\n    return " + draw(st.sampled_from(["+", "*", " and "])).join(
            ["1"] * draw(st.integers(1, 6000))
        )
    elif kind == "unary":
        body = (
            "def compute_reward(s):\n    return "
            + draw(st.sampled_from(["-", "~", "not "])) * draw(st.integers(1, 12_000))
            + "1"
        )
    elif kind == "parens":
        depth = draw(st.integers(1, 400))
        body = "def compute_reward(s):\n    return " + "(" * depth + "1" + ")" * depth
    elif kind == "powers":
        body = "def compute_reward(s):\n    return " + " ** ".join(["9"] * draw(st.integers(1, 40)))
    else:
        body = draw(st.text(max_size=500))
    if draw(st.booleans()):
        body = body[: draw(st.integers(0, len(body)))]
    return body


FORBIDDEN = (ast.Import, ast.ImportFrom, ast.Lambda, ast.ListComp, ast.GeneratorExp, ast.For, ast.While, ast.With)


def check_code(source: str) -> None:
    try:
        timed(extract_code, source)
    except RewardCodeError as exc:
        assert "\n" not in str(exc).strip()
    try:
        tree = timed(validate, source, FIELDS)
    except RewardCodeError as exc:
        assert str(exc) and len(str(exc)) < 2000
        return
    assert len(source) <= MAX_CODE_CHARS
    for node in ast.walk(tree):  # what was accepted holds none of what the allow-list promises to refuse
        assert not isinstance(node, FORBIDDEN), ast.dump(node)[:200]
        assert not (isinstance(node, ast.Attribute) and node.attr.startswith("_"))
        assert not (isinstance(node, ast.Name) and node.id.startswith("_"))
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            assert not any(
                isinstance(side, ast.BinOp) and isinstance(side.op, ast.Pow) for side in (node.left, node.right)
            )


@FUZZ
@given(programs())
def test_the_validator_refuses_or_accepts_any_program_without_crashing(source):
    check_code(source)


def fastest(fn, *args, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        started = time.thread_time()
        fn(*args)
        best = min(best, time.thread_time() - started)
    return best


@pytest.mark.parametrize("unit", ["[", '["', "[1,", "x[", "[1]", "```\n", '{"velocity": [', "[[]]", '"\\'])
def test_parsing_time_grows_linearly_with_the_reply(unit):
    small, large = (unit * (size // len(unit)) for size in (MAX_REPLY_CHARS // 8, MAX_REPLY_CHARS))
    ratio = fastest(parse_reply, large, 20, OUTPUTS) / max(fastest(parse_reply, small, 20, OUTPUTS), 1e-4)
    assert ratio < 24, f"8x the size took {ratio:.0f}x the time"  # quadratic would be 64x
