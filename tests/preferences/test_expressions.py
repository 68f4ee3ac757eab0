import time

import numpy as np
import pytest

from mapl.errors import ConfigError
from mapl.objectives.expressions import Expression

NAMES = frozenset({"v", "c", "h", "k"})


def env(n=3):
    rng = np.random.default_rng(0)
    return {"v": rng.normal(size=(n, 6, 2)), "c": rng.normal(size=(n, 6, 3)), "h": rng.normal(size=(n, 6, 1)), "k": 2.0}


def test_arithmetic_functions_and_subscripts():
    e = env()
    got = Expression("-mean(square(norm(v - c[:, 0:2]))) / k", NAMES)(e)
    want = -np.mean(np.sum((e["v"] - e["c"][..., :2]) ** 2, axis=-1), axis=1) / 2
    np.testing.assert_allclose(got, want)
    got = Expression("max(abs(h[:, 0] - 0.34)) + min(c[:, 2]) + sum(clip(v, -1, 1))", NAMES)(e)
    want = np.abs(e["h"][..., 0] - 0.34).max(1) + e["c"][..., 2].min(1) + np.clip(e["v"], -1, 1).sum((1, 2))
    np.testing.assert_allclose(got, want)


def test_per_trajectory_values_broadcast_against_per_state_arrays():
    e = env()
    got = Expression("mean(h[:, 0] - mean(h))", NAMES)(e)
    np.testing.assert_allclose(got, 0.0, atol=1e-12)


def test_booleans_and_comparisons():
    e = env()
    got = Expression("max(abs(v)) < 10 and not (k > 3) and 0 < k <= 2", NAMES)(e)
    assert got.tolist() == [1.0, 1.0, 1.0]
    got = Expression("max(v[:, 0], v[:, 1]) == max(v[:, 1], v[:, 0])", NAMES)(e)
    assert got.all()


@pytest.mark.parametrize(
    "source, message",
    [
        ("__import__('os').system('true')", "only the functions"),
        ("v.__class__", "Attribute"),
        ("open('x')", "only the functions"),
        ("eval('1')", "only the functions"),
        ("[x for x in v]", "ListComp"),
        ("lambda: 1", "Lambda"),
        ("mean(v, axis=0)", "keyword"),
        ("'text'", "non-numeric"),
        ("True + 1", "non-numeric"),
        ("v[k]", "constant integer"),
        ("v[::2]", "slice step"),
        ("w + 1", "unknown name 'w'"),
        ("1 +", "syntax error"),
        ("x := 1", "syntax error"),
        ("1 if k else 2", "IfExp"),
        ("", "non-empty"),
        ("1" + "+1" * 1500, "longer"),
        ("mean()", "with 0 arguments"),
        ("v @ v", "BinOp"),
        ("1 in v", "comparison"),
    ],
)
def test_unsafe_or_invalid_expressions_are_refused(source, message):
    with pytest.raises(ConfigError, match=message):
        Expression(source, NAMES, "test")


def test_huge_powers_do_not_hang():
    start = time.perf_counter()
    out = Expression("9 ** 9 ** 9 + mean(v)", NAMES)(env())
    assert time.perf_counter() - start < 1.0
    assert np.all(np.isinf(out))
