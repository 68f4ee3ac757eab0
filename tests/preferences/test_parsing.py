import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapl.teachers import parsing as P
from mapl.teachers.parsing import parse_reply

N = 5
TRUE = [0, 1, 2, 1, 0]

CORPUS = [
    # (reply, expected values (-1 missing), issue that must be reported)
    ("[0, 1, 2, 1, 0]", TRUE, None),
    ("```json\n[0, 1, 2, 1, 0]\n```", TRUE, P.FENCED),
    ("```\n[0,1,2,1,0]\n```\nDone.", TRUE, P.FENCED),
    ("Sure. After comparing the pairs:\n[0, 1, 2, 1, 0]\nLet me know.", TRUE, P.PROSE),
    ("[0, 1, 2, 1, 0,]", TRUE, P.TRAILING_COMMA),
    ('["0", "1", "2", "1", "0"]', TRUE, None),
    ("[0.0, 1.0, 2.0, 1.0, 0.0]", TRUE, None),
    ('{"preferences": [0, 1, 2, 1, 0]}', TRUE, None),
    ("[[0, 1, 2, 1, 0]]", TRUE, None),
    ("Pair [1] is close; answer: [0, 1, 2, 1, 0]", TRUE, P.PROSE),
    ("[0, 1, 2, 1, 0] and again [0, 1, 2, 1, 0]", TRUE, P.PROSE),
    ("[0, 1, 2,", [0, 1, 2, -1, -1], P.TRUNCATED),
    ("[0, 1, 2", [0, 1, -1, -1, -1], P.TRUNCATED),
    ("```json\n[0, 1", [0, -1, -1, -1, -1], P.TRUNCATED),
    ("[0, 1, 3, 1, 0]", [0, 1, -1, 1, 0], P.BAD_VALUE),
    ("[0, 1, null, true, -1]", [0, 1, -1, -1, -1], P.BAD_VALUE),
    ("[0, 1, 0.5, 1, 0]", [0, 1, -1, 1, 0], P.BAD_VALUE),
    ("[0, 1, 2, 1]", [-1] * 5, P.WRONG_LENGTH),
    ("[0, 1, 2, 1, 0, 1]", [-1] * 5, P.WRONG_LENGTH),
    ("[0, 1, 2, 1, 0] or maybe [1, 1, 2, 1, 0]", [-1] * 5, P.AMBIGUOUS),
    ("I cannot decide.", [-1] * 5, P.NO_ARRAY),
    ("", [-1] * 5, P.EMPTY),
    ("   \n", [-1] * 5, P.EMPTY),
    ('{"a": [0, 1, 2, 1, 0], "b": [1, 1, 1, 1, 1]}', [-1] * 5, P.NO_ARRAY),
    ("[[0, 1], [2, 1]]", [-1] * 5, P.NO_ARRAY),
    ("[0, 1, 2, 1, 0]" + "x" * 10_000, TRUE, P.PROSE),
]


@pytest.mark.parametrize("reply, expected, issue", CORPUS)
def test_corpus_of_bad_replies(reply, expected, issue):
    result = parse_reply(reply, N)
    assert result.values[0].tolist() == expected
    if issue is not None:
        assert issue in result.issues
    assert result.complete == (min(expected) >= 0)


OUTPUTS = ("velocity", "stability", "smoothness")


@pytest.mark.parametrize(
    "reply, expected",
    [
        ('{"velocity": [0,1,2,1,0], "stability": [1,1,1,1,1], "smoothness": [2,2,2,2,2]}',
         [TRUE, [1] * 5, [2] * 5]),
        ('{"Velocity": [0,1,2,1,0], "STABILITY": [1,1,1,1,1], "smoothness": [2,2,2,2,2]}',
         [TRUE, [1] * 5, [2] * 5]),
        ("[[0,1,2,1,0],[1,1,1,1,1],[2,2,2,2,2]]", [TRUE, [1] * 5, [2] * 5]),
        ('{"velocity": [0,1,2,1,0], "smoothness": [2,2,2,2]}', [TRUE, [-1] * 5, [-1] * 5]),
        ('{"velocity": [0,1,2,1,0], "stability": [1,1', [TRUE, [1, -1, -1, -1, -1], [-1] * 5]),
        ("[0,1,2,1,0]", [[-1] * 5] * 3),
    ],
)  # fmt: skip
def test_multi_objective_replies(reply, expected):
    assert parse_reply(reply, N, OUTPUTS).values.tolist() == expected


labels = st.lists(st.integers(0, 2), min_size=1, max_size=30)


def wrap(values, style):
    text = json.dumps(values)
    return {
        "plain": text,
        "fence": f"```json\n{text}\n```",
        "prose": f"Here you go:\n{text}\nThanks!",
        "spaces": text.replace(",", " ,  "),
        "trailing": text[:-1] + ",]",
        "strings": json.dumps([str(v) for v in values]),
    }[style]


@settings(max_examples=150, deadline=None)
@given(labels, st.sampled_from(["plain", "fence", "prose", "spaces", "trailing", "strings"]))
def test_well_meant_replies_are_read_exactly(values, style):
    result = parse_reply(wrap(values, style), len(values))
    assert result.values[0].tolist() == values


@settings(max_examples=200, deadline=None)
@given(labels, st.data())
def test_a_truncated_reply_never_invents_a_label(values, data):
    text = json.dumps(values)
    cut = data.draw(st.integers(0, len(text)))
    result = parse_reply(text[:cut], len(values))
    got = result.values[0]
    assert got.shape == (len(values),)
    known = got >= 0
    assert np.array_equal(got[known], np.array(values)[known])  # every recovered value is the true one
    if cut < len(text):
        assert not (result.complete and cut < len(text) - 1)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=300), st.integers(1, 25))
def test_arbitrary_text_never_crashes(text, n):
    result = parse_reply(text, n)
    assert result.values.shape == (1, n)
    assert set(np.unique(result.values)) <= {-1, 0, 1, 2}


@settings(max_examples=100, deadline=None)
@given(labels, st.integers(0, 29), st.integers(3, 9))
def test_one_bad_value_costs_only_its_own_position(values, where, bad):
    where %= len(values)
    broken = list(values)
    broken[where] = bad
    got = parse_reply(json.dumps(broken), len(values)).values[0]
    assert got[where] == -1
    assert np.array_equal(np.delete(got, where), np.delete(np.array(values), where))
