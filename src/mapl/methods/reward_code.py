"""Untrusted reward code (LLM-written or user-given): extraction from a reply and an AST allow-list.

The accepted language is a small, loop-free subset of Python over numpy arrays::

    def compute_reward(s):
        err = np.sum(np.square(s["base_lin_vel"][:, :2] - s["commands"][:, :2]), axis=1)
        return {"tracking": np.exp(-err / 0.25), "height": -np.abs(s["base_height"] - 0.34)}

``s`` maps state-record field names to float32 arrays with one row per env; the function returns the
reward, shape (N,), or a dict of named components (N,) each, whose sum is the reward. Allowed: arithmetic,
comparisons, boolean operators, ``x if c else y``, ``if``/``else`` statements, assignments, subscripts and
slices, dict/tuple/list displays, calls to the functions in ``NUMPY_FUNCTIONS`` (as ``np.NAME``), a few
safe builtins and array methods, helper functions defined at the top level, and numeric constants.
Refused: imports, loops and comprehensions, lambdas, classes, ``try``/``with``/``raise``/``global``,
f-strings, starred arguments, any name or attribute that starts with ``_``, any other attribute, any name
not defined by the code itself. Validation is the first of two walls: the code then runs in a separate,
resource-limited process (``sandbox.py``) that never sees this process's memory, files or secrets.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable

from mapl.errors import MaplError

ENTRY_POINT = "compute_reward"
MAX_CODE_CHARS = 20_000
MAX_NODES = 5_000
MAX_STRING = 200
MAX_INT_EXPONENT = 16
MAX_NESTING = 100  # syntax-tree depth; real reward code stays below 30, and deeper trees strain the compiler

#: numpy functions the code may call as ``np.NAME`` (pure functions of arrays; none allocates from a shape).
NUMPY_FUNCTIONS = frozenset(
    """abs absolute add all any arccos arcsin arctan arctan2 argmax argmin clip cos cosh cumsum deg2rad
    divide exp expm1 fabs floor ceil fmax fmin hypot isfinite isnan linalg logical_and logical_not logical_or
    logical_xor log log1p log2 log10 max maximum mean median min minimum multiply nan_to_num negative power
    prod rad2deg reciprocal round sign sin sinh sqrt square stack std subtract sum tan tanh where var
    concatenate zeros_like ones_like full_like pi e float32 float64 sort diff""".split()
)
LINALG_FUNCTIONS = frozenset({"norm"})
#: methods and attributes of arrays (and numpy scalars) the code may use.
ARRAY_ATTRIBUTES = frozenset(
    "sum mean max min std var prod any all clip astype reshape T shape ndim size dtype argmax argmin round".split()
)
#: builtins made available (as safe stand-ins where needed; see ``sandbox.safe_namespace``).
BUILTINS = frozenset({"abs", "min", "max", "float", "int", "bool", "len", "round", "True", "False", "None"})

_FENCE = re.compile(r"```[ \t]*(?:python|py)?[ \t]*\n(.*?)(?:```|\Z)", re.DOTALL | re.IGNORECASE)

_EXPR_NODES = (
    ast.BinOp, ast.UnaryOp, ast.BoolOp, ast.Compare, ast.IfExp, ast.Call, ast.Name, ast.Constant, ast.Subscript,
    ast.Slice, ast.Tuple, ast.List, ast.Dict, ast.Attribute, ast.keyword, ast.Load, ast.Store,
)  # fmt: skip
_OPERATORS = (
    ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow, ast.MatMult, ast.USub, ast.UAdd, ast.Not,
    ast.Invert, ast.And, ast.Or, ast.Eq, ast.NotEq, ast.Lt, ast.LtE, ast.Gt, ast.GtE, ast.BitAnd, ast.BitOr,
    ast.BitXor,
)  # fmt: skip
_STATEMENTS = (ast.Assign, ast.AugAssign, ast.Return, ast.If, ast.Expr, ast.Pass)


class RewardCodeError(MaplError):
    """Reward code that was refused or failed; the message is meant to be sent back to its author."""


def extract_code(reply: str) -> str:
    """The Python source in an LLM reply: the fenced block defining the entry point, else the first fenced
    block, else the whole reply if it parses, else the text from ``def compute_reward`` on."""
    if not reply or not reply.strip():
        raise RewardCodeError("the reply is empty: reply with one ```python code block")
    blocks = [b.strip() for b in _FENCE.findall(reply)]
    for block in blocks:
        if f"def {ENTRY_POINT}" in block:
            return block
    if blocks:
        return blocks[0]
    try:
        _parse(reply)
        return reply.strip()  # bare code, constants and helpers included
    except RewardCodeError:
        start = reply.find(f"def {ENTRY_POINT}")  # prose around unfenced code: keep from the function on
        return reply[start:].strip() if start >= 0 else reply.strip()


def validate(source: str, fields: Iterable[str]) -> ast.Module:
    """Parse and check ``source`` against the allow-list; raises ``RewardCodeError`` naming the line."""
    if len(source) > MAX_CODE_CHARS:
        raise RewardCodeError(f"the code is {len(source)} characters long; the limit is {MAX_CODE_CHARS}")
    tree = _parse(source)
    nodes, depth = _size(tree)
    if nodes > MAX_NODES:
        raise RewardCodeError(f"the code has {nodes} syntax nodes; the limit is {MAX_NODES}")
    if depth > MAX_NESTING:
        raise RewardCodeError(f"the code nests {depth} levels deep; the limit is {MAX_NESTING} (split expressions)")
    _Checker(frozenset(fields)).check_module(tree)
    return tree


def _parse(source: str) -> ast.Module:
    """The syntax tree of ``source``; code too deeply nested for Python's parser is refused like bad syntax."""
    try:
        return ast.parse(source, mode="exec")
    except SyntaxError as exc:
        where = f" at line {exc.lineno}" if exc.lineno else ""
        raise RewardCodeError(f"syntax error{where}: {exc.msg}") from None
    except (RecursionError, MemoryError):  # the parser's own stack: a very long chain or deep nesting
        raise RewardCodeError("the code is nested too deeply for Python's parser (split long expressions)") from None
    except ValueError as exc:  # e.g. a null byte
        raise RewardCodeError(f"the code cannot be parsed: {exc}") from None


def _size(tree: ast.AST) -> tuple[int, int]:
    """Node count and depth of a syntax tree, without recursion (the tree may be hostile)."""
    nodes, deepest, todo = 0, 0, [(tree, 1)]
    while todo:
        node, depth = todo.pop()
        nodes, deepest = nodes + 1, max(deepest, depth)
        todo.extend((child, depth + 1) for child in ast.iter_child_nodes(node))
    return nodes, deepest


class _Checker:
    def __init__(self, fields: frozenset[str]):
        self.fields = fields
        self.module_names: set[str] = set()

    def fail(self, node: ast.AST, message: str) -> None:
        line = getattr(node, "lineno", None)
        raise RewardCodeError(f"line {line}: {message}" if line else message)

    # --- module and functions ----------------------------------------------------------------------------
    def check_module(self, tree: ast.Module) -> None:
        functions = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
        self.module_names = {f.name for f in functions}
        for node in tree.body:
            if isinstance(node, ast.FunctionDef):
                continue
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value,
                                                                                                   str):  # fmt: skip
                continue  # a docstring
            if isinstance(node, ast.Assign) and all(isinstance(t, ast.Name) for t in node.targets):
                self.constant(node.value)
                for target in node.targets:
                    self.name(target, target.id)
                    self.module_names.add(target.id)
                continue
            self.fail(node, f"{_kind(node)} is not allowed at the top level (only functions and constants)")
        if ENTRY_POINT not in {f.name for f in functions}:
            raise RewardCodeError(f"no function named {ENTRY_POINT}(s) was defined")
        for f in functions:
            self.function(f)

    def function(self, f: ast.FunctionDef) -> None:
        self.name(f, f.name)
        if f.decorator_list or f.returns is not None:
            self.fail(f, "decorators and return annotations are not allowed")
        a = f.args
        if a.vararg or a.kwarg or a.kwonlyargs or a.posonlyargs or a.defaults or a.kw_defaults:
            self.fail(f, f"{f.name}: only plain positional parameters are allowed")
        if f.name == ENTRY_POINT and len(a.args) != 1:
            self.fail(f, f"{ENTRY_POINT} must take exactly one parameter (the state dict)")
        local = {arg.arg for arg in a.args}
        for arg in a.args:
            self.name(arg, arg.arg)
            if arg.annotation is not None:
                self.fail(arg, "parameter annotations are not allowed")
        for node in ast.walk(f):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                local.add(node.id)
        self.block(f.body, local)

    def block(self, body: list[ast.stmt], local: set[str]) -> None:
        for stmt in body:
            if not isinstance(stmt, _STATEMENTS):
                self.fail(stmt, f"{_kind(stmt)} is not allowed (no loops, imports, try, with, raise, nested defs)")
            if isinstance(stmt, ast.Assign):
                for target in stmt.targets:
                    self.target(target)
                self.expr(stmt.value, local)
            elif isinstance(stmt, ast.AugAssign):
                self.target(stmt.target)
                self.operator(stmt.op, stmt)
                self.expr(stmt.value, local)
            elif isinstance(stmt, ast.Return):
                if stmt.value is not None:
                    self.expr(stmt.value, local)
            elif isinstance(stmt, ast.If):
                self.expr(stmt.test, local)
                self.block(stmt.body, local)
                self.block(stmt.orelse, local)
            elif isinstance(stmt, ast.Expr):
                if not (isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str)):
                    self.fail(stmt, "a bare expression has no effect here (only docstrings)")

    def target(self, node: ast.AST) -> None:
        if isinstance(node, ast.Name):
            self.name(node, node.id)
            if node.id in BUILTINS or node.id == "np":
                self.fail(node, f"{node.id!r} is reserved and cannot be assigned to")
        elif isinstance(node, ast.Tuple):
            for elt in node.elts:
                self.target(elt)
        else:
            self.fail(node, "only plain names can be assigned to (no item or attribute assignment)")

    # --- expressions -------------------------------------------------------------------------------------
    def expr(self, node: ast.AST, local: set[str]) -> None:
        for sub in ast.walk(node):
            if isinstance(sub, _OPERATORS) or isinstance(sub, ast.cmpop | ast.operator | ast.unaryop | ast.boolop):
                self.operator(sub, node)
                continue
            if not isinstance(sub, _EXPR_NODES):
                self.fail(sub if hasattr(sub, "lineno") else node, f"{_kind(sub)} is not allowed")
            if isinstance(sub, ast.Name):
                self.name(sub, sub.id)
                if sub.id not in local and sub.id not in self.module_names and sub.id not in BUILTINS | {"np"}:
                    self.fail(sub, f"unknown name {sub.id!r} (only np, the state dict and your own names)")
            elif isinstance(sub, ast.Attribute):
                self.attribute(sub)
            elif isinstance(sub, ast.Constant):
                self.constant(sub)
            elif isinstance(sub, ast.Call):
                self.call(sub)
            elif isinstance(sub, ast.BinOp) and isinstance(sub.op, ast.Pow):
                self.power(sub)
            elif isinstance(sub, ast.Subscript):
                self.subscript(sub)

    def operator(self, op: ast.AST, where: ast.AST) -> None:
        if not isinstance(op, _OPERATORS):
            self.fail(where, f"the operator {type(op).__name__} is not allowed")

    def attribute(self, node: ast.Attribute) -> None:
        self.name(node, node.attr)
        base = node.value
        if isinstance(base, ast.Name) and base.id == "np":
            if node.attr not in NUMPY_FUNCTIONS:
                self.fail(node, f"np.{node.attr} is not available (allowed: {', '.join(sorted(NUMPY_FUNCTIONS))})")
            return
        if isinstance(base, ast.Attribute) and isinstance(base.value, ast.Name) and base.value.id == "np":
            if base.attr == "linalg" and node.attr in LINALG_FUNCTIONS:
                return
            self.fail(node, f"np.{base.attr}.{node.attr} is not available (only np.linalg.norm)")
        if node.attr not in ARRAY_ATTRIBUTES:
            self.fail(node, f".{node.attr} is not allowed (array attributes: {', '.join(sorted(ARRAY_ATTRIBUTES))})")

    def call(self, node: ast.Call) -> None:
        for kw in node.keywords:
            if kw.arg is None:
                self.fail(node, "**kwargs in calls are not allowed")
            self.name(node, kw.arg)
        func = node.func
        if isinstance(func, ast.Name) or isinstance(func, ast.Attribute):
            return  # names and attributes are checked on their own
        self.fail(node, "only functions named directly can be called")

    def power(self, node: ast.BinOp) -> None:
        """Small literal exponents only when both sides are constants, and no power of a power: Python's
        integers never overflow, so ``9 ** 9 ** 9`` would run until the worker's time limit."""
        if any(isinstance(side, ast.BinOp) and isinstance(side.op, ast.Pow) for side in (node.left, node.right)):
            self.fail(node, "a power of a power is not allowed (compute the exponent first, or use np.power)")
        exp = node.right
        if isinstance(exp, ast.UnaryOp) and isinstance(exp.operand, ast.Constant):
            exp = exp.operand
        if isinstance(exp, ast.Constant) and isinstance(exp.value, int | float) and abs(exp.value) > MAX_INT_EXPONENT:
            self.fail(node, f"exponents above {MAX_INT_EXPONENT} are not allowed")
        if _constant(node.left) and not isinstance(exp, ast.Constant):
            self.fail(node, "a constant raised to a computed exponent is not allowed (use np.power)")

    def subscript(self, node: ast.Subscript) -> None:
        key = node.slice
        if isinstance(key, ast.Constant) and isinstance(key.value, str) and key.value not in self.fields:
            self.fail(node, f"unknown state field {key.value!r}; the fields are: {', '.join(sorted(self.fields))}")

    def constant(self, node: ast.AST) -> None:
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            node = node.operand
        if isinstance(node, ast.Tuple):
            for elt in node.elts:
                self.constant(elt)
            return
        if not isinstance(node, ast.Constant):
            self.fail(node, "top-level assignments must be numeric constants")
        value = node.value
        if isinstance(value, str) and len(value) > MAX_STRING:
            self.fail(node, f"string constants are limited to {MAX_STRING} characters")
        if not isinstance(value, bool | int | float | str) and value is not None:
            self.fail(node, f"constants of type {type(value).__name__} are not allowed")
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**12:
            self.fail(node, "integer constants are limited to 1e12")

    def name(self, node: ast.AST, name: str) -> None:
        if name.startswith("_"):
            self.fail(node, f"names starting with '_' are not allowed ({name!r})")


def _constant(node: ast.AST) -> bool:
    """True for an expression of literals only (no names, calls or subscripts)."""
    return all(isinstance(sub, ast.Constant | ast.BinOp | ast.UnaryOp | ast.operator | ast.unaryop)
               for sub in ast.walk(node))  # fmt: skip


def _kind(node: ast.AST) -> str:
    return {
        ast.Import: "import", ast.ImportFrom: "import", ast.For: "a for loop", ast.While: "a while loop",
        ast.ListComp: "a comprehension", ast.SetComp: "a comprehension", ast.DictComp: "a comprehension",
        ast.GeneratorExp: "a generator", ast.Lambda: "lambda", ast.ClassDef: "a class", ast.Try: "try",
        ast.With: "with", ast.Raise: "raise", ast.Global: "global", ast.Nonlocal: "nonlocal",
        ast.JoinedStr: "an f-string", ast.Starred: "a starred expression", ast.NamedExpr: "':='",
        ast.FunctionDef: "a nested function", ast.Delete: "del", ast.Await: "await", ast.Yield: "yield",
    }.get(type(node), type(node).__name__)  # fmt: skip
