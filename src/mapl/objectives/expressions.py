"""A small, safe expression language for the offline teacher's scores, evaluated on batches of trajectories.

Expressions come from user YAML files, so they are never given to ``eval``: the text is parsed with ``ast`` and
only arithmetic, comparisons, ``and``/``or``/``not``, constant subscripts and whitelisted functions on named
arrays are accepted; evaluation walks the checked tree. Every constant is a float, so ``9 ** 9 ** 9`` is ``inf``,
not a hang.

Names stand for one trajectory's arrays, shaped (M, width) as the prompt shows them (``commands[:, 2]`` is the
commanded yaw rate of each state), or for scalar parameters. Evaluation runs on n trajectories at once (arrays
get a leading batch axis that subscripts skip), and a score must reduce to one number per trajectory.
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable, Mapping

import numpy as np

from mapl.errors import ConfigError

MAX_LENGTH = 2000


def _per_trajectory(fn: Callable) -> Callable:
    def reduce(x):
        x = np.asarray(x, dtype=np.float64)
        return x if x.ndim <= 1 else fn(x.reshape(len(x), -1), axis=1)

    return reduce


def _norm(x):
    x = np.asarray(x, dtype=np.float64)
    return np.sqrt(np.sum(np.square(x), axis=-1)) if x.ndim > 1 else np.abs(x)


def _extreme(reduce: Callable, pairwise: Callable) -> Callable:
    def fn(*args):
        return _per_trajectory(reduce)(args[0]) if len(args) == 1 else pairwise(*_align(*args))

    return fn


#: name -> (min args, max args, implementation). mean/sum/max/min of one argument reduce each trajectory to a
#: number; max/min of two are elementwise; norm is the Euclidean norm over a state's components.
FUNCTIONS: dict[str, tuple[int, int, Callable]] = {
    "abs": (1, 1, np.abs),
    "sqrt": (1, 1, np.sqrt),
    "exp": (1, 1, np.exp),
    "log": (1, 1, np.log),
    "square": (1, 1, np.square),
    "clip": (3, 3, lambda x, lo, hi: np.clip(x, lo, hi)),
    "norm": (1, 1, _norm),
    "mean": (1, 1, _per_trajectory(np.mean)),
    "sum": (1, 1, _per_trajectory(np.sum)),
    "max": (1, 2, _extreme(np.max, np.maximum)),
    "min": (1, 2, _extreme(np.min, np.minimum)),
}

_BINARY = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
    ast.Mod: operator.mod,
}
_COMPARE = {
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos, ast.Not: np.logical_not}


def _align(a, b):
    """Let a per-trajectory value (n,) combine with per-state arrays (n, M[, w]): pad trailing axes."""
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim and b.ndim and a.ndim != b.ndim:
        if a.ndim < b.ndim:
            a = a.reshape(a.shape + (1,) * (b.ndim - a.ndim))
        else:
            b = b.reshape(b.shape + (1,) * (a.ndim - b.ndim))
    return a, b


Env = Mapping[str, object]
Node = Callable[[Env], object]


class Expression:
    """A checked expression; call it with a mapping of names to arrays (n, M, w) or floats."""

    def __init__(self, source: str, names: set[str] | frozenset[str], where: str = "expression") -> None:
        self.source = source
        self.where = where
        if not isinstance(source, str) or not source.strip():
            raise ConfigError(f"{where}: must be a non-empty string")
        if len(source) > MAX_LENGTH:
            raise ConfigError(f"{where}: longer than {MAX_LENGTH} characters")
        try:
            tree = ast.parse(source.strip(), mode="eval")
        except SyntaxError as exc:
            raise ConfigError(f"{where}: syntax error in {source!r}: {exc.msg}") from None
        self.names = set(names)
        self._fn = self._compile(tree.body)

    def __call__(self, env: Env) -> np.ndarray:
        with np.errstate(all="ignore"):
            return np.asarray(self._fn(env), dtype=np.float64)

    def _fail(self, node: ast.AST, what: str) -> ConfigError:
        snippet = ast.get_source_segment(self.source.strip(), node) or type(node).__name__
        return ConfigError(f"{self.where}: {what} ({snippet!r}) is not allowed in {self.source!r}")

    def _compile(self, node: ast.AST) -> Node:  # noqa: C901 - one branch per node type
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise self._fail(node, "a non-numeric constant")
            value = float(node.value)
            return lambda env: value
        if isinstance(node, ast.Name):
            if node.id not in self.names:
                known = ", ".join(sorted(self.names))
                raise ConfigError(f"{self.where}: unknown name {node.id!r} in {self.source!r} (known: {known})")
            name = node.id
            return lambda env: env[name]
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            op, left, right = _BINARY[type(node.op)], self._compile(node.left), self._compile(node.right)
            return lambda env: op(*_align(left(env), right(env)))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            op, operand = _UNARY[type(node.op)], self._compile(node.operand)
            return lambda env: op(operand(env))
        if isinstance(node, ast.BoolOp):
            combine = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
            parts = [self._compile(v) for v in node.values]

            def boolop(env):
                out = parts[0](env)
                for part in parts[1:]:
                    out = combine(*_align(out, part(env)))
                return out

            return boolop
        if isinstance(node, ast.Compare):
            if not all(type(op) in _COMPARE for op in node.ops):
                raise self._fail(node, "this comparison")
            terms = [self._compile(node.left)] + [self._compile(c) for c in node.comparators]
            ops = [_COMPARE[type(op)] for op in node.ops]

            def compare(env):
                values = [t(env) for t in terms]
                out = True
                for op, a, b in zip(ops, values, values[1:], strict=False):
                    out = np.logical_and(*_align(out, op(*_align(a, b))))
                return out

            return compare
        if isinstance(node, ast.Call):
            return self._compile_call(node)
        if isinstance(node, ast.Subscript):
            value, index = self._compile(node.value), (slice(None), *self._index(node.slice))
            return lambda env: np.asarray(value(env))[index]
        raise self._fail(node, f"a {type(node).__name__} expression")

    def _compile_call(self, node: ast.Call) -> Node:
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            allowed = ", ".join(sorted(FUNCTIONS))
            raise ConfigError(f"{self.where}: only the functions {allowed} may be called, in {self.source!r}")
        if node.keywords or any(isinstance(a, ast.Starred) for a in node.args):
            raise self._fail(node, "keyword or starred arguments")
        lo, hi, fn = FUNCTIONS[node.func.id]
        if not lo <= len(node.args) <= hi:
            raise self._fail(node, f"{node.func.id} with {len(node.args)} arguments")
        args = [self._compile(a) for a in node.args]
        return lambda env: fn(*(a(env) for a in args))

    def _index(self, node: ast.AST) -> tuple:
        items = node.elts if isinstance(node, ast.Tuple) else [node]
        return tuple(self._index_item(item) for item in items)

    def _index_item(self, node: ast.AST):
        if isinstance(node, ast.Slice):
            if node.step is not None:
                raise self._fail(node, "a slice step")
            return slice(self._int(node.lower), self._int(node.upper))
        value = self._int(node)
        if value is None:
            raise self._fail(node, "an empty index")
        return value

    def _int(self, node: ast.AST | None) -> int | None:
        if node is None:
            return None
        sign = 1
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            sign, node = -1, node.operand
        if isinstance(node, ast.Constant) and type(node.value) is int:
            return sign * node.value
        raise self._fail(node, "an index that is not a constant integer")
