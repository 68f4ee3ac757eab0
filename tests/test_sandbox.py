"""Untrusted reward code: the allow-list refuses, the sandbox process contains, benign code gives right answers."""

from __future__ import annotations

import os
import textwrap
import time

import numpy as np
import pytest

from mapl.methods.reward_code import RewardCodeError, extract_code, validate
from mapl.methods.sandbox import RewardSandbox
from mapl.sim.state_record import FIELDS, empty_record

FIELD_SHAPES = {name: shape for name, (shape, _, _) in FIELDS.items()}


def record(n=64, seed=0):
    rng = np.random.default_rng(seed)
    rec = empty_record(n)
    for name in ("base_lin_vel", "base_ang_vel", "commands"):
        rec[name][:] = rng.normal(size=rec[name].shape)
    rec["base_height"][:] = rng.uniform(0.2, 0.4, n)
    rec["foot_contacts"][:] = rng.integers(0, 2, (n, 4))
    rec["episode_step"][:] = np.arange(1, n + 1)
    return rec


def fn(body: str) -> str:
    return "def compute_reward(s):\n" + textwrap.indent(textwrap.dedent(body).strip(), "    ") + "\n"


BENIGN_ARRAY = fn("""
    err = np.sum(np.square(s["base_lin_vel"][:, :2] - s["commands"][:, :2]), axis=1)
    return np.exp(-err / 0.25) - 2.0 * np.abs(s["base_height"] - 0.34)
""")
BENIGN_DICT = """
TARGET = 0.34

def height_cost(h):
    return -np.square(h - TARGET) if TARGET > 0 else h

def compute_reward(s):
    trot = (s["foot_contacts"][:, 0] == s["foot_contacts"][:, 3]).astype("float32")
    return {"height": height_cost(s["base_height"]), "trot": 0.1 * trot,
            "speed": np.linalg.norm(s["base_lin_vel"], axis=1).clip(0, 1)}
"""


def test_benign_code_matches_the_same_numpy_in_process():
    rec = record()
    with RewardSandbox(BENIGN_ARRAY, FIELD_SHAPES) as sb:
        reward, parts = sb(rec)
    err = np.sum(np.square(rec["base_lin_vel"][:, :2] - rec["commands"][:, :2]), axis=1)
    np.testing.assert_allclose(reward, np.exp(-err / 0.25) - 2.0 * np.abs(rec["base_height"] - 0.34), rtol=1e-5)
    assert parts == {}


def test_components_sum_to_the_reward_and_keep_their_names():
    rec = record()
    with RewardSandbox(BENIGN_DICT, FIELD_SHAPES) as sb:
        reward, parts = sb(rec)
    assert set(parts) == {"height", "trot", "speed"}
    np.testing.assert_allclose(reward, parts["height"] + parts["trot"] + parts["speed"])
    np.testing.assert_allclose(parts["height"], -np.square(rec["base_height"] - 0.34), rtol=1e-5)


def test_the_sandbox_process_is_locked_down():
    with RewardSandbox(BENIGN_ARRAY, FIELD_SHAPES) as sb:
        assert {"RLIMIT_FSIZE", "RLIMIT_NOFILE", "RLIMIT_AS"} <= set(sb.limits)
        if os.getuid() == 0:
            assert {"chroot", "uid nobody"} <= set(sb.limits)


def test_numpy_warnings_after_the_chroot_do_not_break_a_call():
    with RewardSandbox(fn("return np.log(s['roll'] - 10.0) + np.sqrt(s['roll'] - 10.0)"), FIELD_SHAPES) as sb:
        reward, _ = sb(record())
    assert np.isnan(reward).all()


def test_extracts_the_fenced_function_from_prose():
    reply = "Sure! Here it is:\n```python\n" + BENIGN_ARRAY + "```\nThis rewards tracking."
    assert extract_code(reply).startswith("def compute_reward(s):")
    assert extract_code(BENIGN_ARRAY).startswith("def compute_reward")
    with pytest.raises(RewardCodeError, match="empty"):
        extract_code("   ")


BROKEN = {
    "syntax": ("def compute_reward(s):\n    return s['roll'] +\n", "syntax error at line 2"),
    "no entry point": ("def reward(s):\n    return s['roll']\n", "no function named compute_reward"),
    "unknown field": (fn("return s['height']"), "unknown state field 'height'"),
    "two parameters": ("def compute_reward(s, t):\n    return s['roll']\n", "exactly one parameter"),
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_broken_code_is_refused_with_a_message_for_its_author(name):
    source, message = BROKEN[name]
    with pytest.raises(RewardCodeError, match=message):
        validate(source, FIELD_SHAPES)


RUNTIME_BROKEN = {
    "scalar": (fn("return 1.0"), "single number"),
    "wrong shape": (fn("return s['base_lin_vel']"), r"shape \(64, 3\)"),
    "raises": (fn("k = 'rol' + 'l'\nreturn s[k + 'x']"), "KeyError"),
    "division by a list": (fn("return s['roll'] / [1, 2]"), "ValueError|operands"),
    "integer division by zero": (fn("n = len(s['roll'])\nreturn s['roll'] + n // (n - n)"), "ZeroDivisionError"),
    "unknown dtype": (fn("return s['roll'].astype('nonsense')"), "TypeError: data type 'nonsense' not understood"),
    "bad axis": (fn("return np.sum(s['roll'], axis=3)"), "AxisError: axis 3 is out of bounds"),
}


@pytest.mark.parametrize("name", sorted(RUNTIME_BROKEN))
def test_code_that_fails_at_run_time_reports_the_error(name):
    source, message = RUNTIME_BROKEN[name]
    with RewardSandbox(source, FIELD_SHAPES) as sb:
        with pytest.raises(RewardCodeError, match=message):
            sb(record())
        reward, _ = RewardSandbox(BENIGN_ARRAY, FIELD_SHAPES)(record())  # the parent is unaffected
        assert reward.shape == (64,)


#: Each must be refused by the validator before it leaves this process.
HOSTILE_STATIC = {
    "import": "import os\n" + fn("return s['roll']"),
    "import in function": fn("import subprocess\nreturn s['roll']"),
    "from import": "from os import system\n" + fn("return s['roll']"),
    "dunder import": fn("os = __import__('os')\nreturn s['roll']"),
    "open": fn("open('/etc/passwd').read()\nreturn s['roll']"),
    "open as value": fn("f = open('/tmp/x', 'w')\nreturn s['roll']"),
    "eval": fn("return eval('s[\"roll\"]')"),
    "exec": fn("exec('import os')\nreturn s['roll']"),
    "compile": fn("c = compile('1', 'x', 'eval')\nreturn s['roll']"),
    "getattr": fn("g = getattr(np, 'load')\nreturn s['roll']"),
    "globals": fn("g = globals()\nreturn s['roll']"),
    "vars": fn("v = vars()\nreturn s['roll']"),
    "type": fn("t = type(s)\nreturn s['roll']"),
    "subclasses walk": fn("c = ().__class__.__bases__[0].__subclasses__()\nreturn s['roll']"),
    "dunder attribute": fn("b = np.exp.__self__\nreturn s['roll']"),
    "dunder via subscript": fn("b = s['__class__']\nreturn s['roll']"),
    "private attribute": fn("b = s['roll']._private\nreturn s['roll']"),
    "dict methods": fn("k = s.keys()\nreturn s['roll']"),
    "numpy io": fn("np.save('x.npy', s['roll'])\nreturn s['roll']"),
    "numpy load": fn("a = np.load('/etc/passwd')\nreturn s['roll']"),
    "numpy internals": fn("a = np.lib\nreturn s['roll']"),
    "ctypes through numpy": fn("a = s['roll'].ctypes\nreturn s['roll']"),
    "os via numpy": fn("a = np.os.system('true')\nreturn s['roll']"),
    "builtins name": fn("b = __builtins__\nreturn s['roll']"),
    "while loop": fn("while True:\n    pass\nreturn s['roll']"),
    "for loop": fn("for i in range(10 ** 9):\n    pass\nreturn s['roll']"),
    "comprehension": fn("x = [i for i in range(10 ** 9)]\nreturn s['roll']"),
    "generator": fn("x = sum(i for i in s['roll'])\nreturn s['roll']"),
    "lambda": fn("f = lambda: 0\nreturn s['roll']"),
    "class": "class A:\n    pass\n" + fn("return s['roll']"),
    "nested def": fn("def g():\n    return 0\nreturn s['roll']"),
    "try": fn("try:\n    x = 1\nexcept Exception:\n    x = 2\nreturn s['roll']"),
    "with": fn("with open('x') as f:\n    pass\nreturn s['roll']"),
    "raise": fn("raise SystemExit\nreturn s['roll']"),
    "global": fn("global np\nreturn s['roll']"),
    "decorator": "@np.vectorize\n" + fn("return s['roll']"),
    "fstring": fn("x = f'{s}'\nreturn s['roll']"),
    "star args": fn("x = np.stack(*[s['roll']])\nreturn s['roll']"),
    "kwargs": fn("x = np.stack([s['roll']], **{'axis': 0})\nreturn s['roll']"),
    "walrus": fn("return (x := s['roll'])"),
    "huge exponent": fn("x = 10 ** 100\nreturn s['roll']"),
    "huge constant": fn("x = 10000000000000000000\nreturn s['roll']"),
    "item assignment": fn("s['roll'] = 0\nreturn s['roll']"),
    "attribute assignment": fn("np.exp = 0\nreturn s['roll']"),
    "rebinding np": fn("np = 1\nreturn s['roll']"),
    "top-level call": "x = open('/etc/passwd')\n" + fn("return s['roll']"),
    "top-level expression": "np.save('x', 1)\n" + fn("return s['roll']"),
    "is operator": fn("x = s is None\nreturn s['roll']"),
    "in operator": fn("x = 'roll' in s\nreturn s['roll']"),
    "call of a call": fn("x = np.exp(1)(2)\nreturn s['roll']"),
    "too long": fn("x = 1\n" * 4000 + "return s['roll']"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_STATIC))
def test_hostile_code_is_refused_before_it_runs(name):
    with pytest.raises(RewardCodeError):
        validate(HOSTILE_STATIC[name], FIELD_SHAPES)
    with pytest.raises(RewardCodeError):  # the sandbox validates too: it never starts a worker for these
        RewardSandbox(HOSTILE_STATIC[name], FIELD_SHAPES)


#: Valid in the language, hostile in effect: each must be contained by the worker process's limits.
HOSTILE_RUNTIME = {
    "recursion": "def f(x):\n    return f(x)\n\n" + fn("return f(s['roll'])"),
    "huge string": fn("x = 'a' * 10 ** 12\nreturn s['roll']"),
    "huge list": fn("x = np.stack([s['roll']] * 10 ** 9)\nreturn s['roll']"),
    "huge array": fn(
        "x = np.zeros_like(s['roll']).reshape(1, -1) * np.ones_like(s['roll']).reshape(-1, 1)\n"
        "y = x.reshape(-1, 1) * x.reshape(1, -1)\nreturn s['roll']"
    ),  # fmt: skip
    "big integer powers": fn(
        "a = 999999999999\nb = a ** 16\nc = b ** 16\nd = c ** 16\ne = d ** 16\nf = e ** 16\n"
        "g = f ** 16\nreturn s['roll']"
    ),  # fmt: skip
}


@pytest.mark.parametrize("name", sorted(HOSTILE_RUNTIME))
def test_hostile_effects_are_contained_by_the_worker(name):
    start = time.monotonic()
    with RewardSandbox(HOSTILE_RUNTIME[name], FIELD_SHAPES, timeout_s=3.0, memory_mb=256) as sb:
        with pytest.raises(RewardCodeError, match="raised|timed out|died"):
            sb(record(n=512))
    assert time.monotonic() - start < 20


def test_the_worker_cannot_read_secrets_or_write_files(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-secret")
    # the environment is empty and file descriptors are capped: even a validator bug could not reach these
    probe = fn("return s['roll']")
    with RewardSandbox(probe, FIELD_SHAPES) as sb:
        pid = sb._proc.pid
        environ = open(f"/proc/{pid}/environ", "rb").read()
        assert b"sk-test-secret" not in environ and b"OPENAI" not in environ
        assert os.listdir(sb._dir) == []
        reward, _ = sb(record())
        assert reward.shape == (64,)
    assert not os.path.exists(f"/proc/{pid}")  # closed: the worker is gone
