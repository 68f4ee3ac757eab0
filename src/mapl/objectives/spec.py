"""Objectives as data: each one a YAML file with its fields, decision rules and offline-teacher score.

The paper's three (velocity, stability, smoothness) and LAPP's single overall preference ship in
``mapl/objectives/``; a user file with the same name replaces a built-in one, a new name adds one. The format is
documented in docs/preferences.md.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from mapl.errors import ConfigError
from mapl.files import read_yaml
from mapl.objectives.expressions import Expression
from mapl.sim.features import FEATURES

DEFAULT_OBJECTIVES = ("velocity", "stability", "smoothness")
#: Placeholders every text may use besides the objective's own params (filled in when a prompt is rendered).
LAYOUT_NAMES = ("states", "steps", "seconds", "interval_seconds", "pairs")
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,39}$")
_PLACEHOLDER = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")

_TOP_KEYS = {"name", "title", "summary", "role", "params", "fields", "notes", "rules", "overall", "rule_teacher"}
_RULE_KEYS = {
    "score",
    "tie_break",
    "tie_break_when",
    "tolerance",
    "tie_break_tolerance",
    "error_rate",
    "mosq_error_rate",
    "overall_weight",
}


@dataclass(frozen=True)
class FieldSpec:
    """A feature as the prompt presents it."""

    feature: str
    label: str
    text: str
    unit: str


@dataclass(frozen=True)
class RuleSpec:
    """The offline teacher's numeric reading of the decision rules (higher score = better trajectory)."""

    score: Expression
    tie_break: Expression | None = None
    tie_break_when: Expression | None = None
    atol: float = 1e-3
    rtol: float = 0.0
    tie_break_tol: float = 0.0
    error_rate: float = 0.0
    mosq_error_rate: float | None = None
    overall_weight: float = 1.0


@dataclass(frozen=True)
class Objective:
    """One preference criterion: what the teacher is shown, how it must judge, and the offline score."""

    name: str
    title: str
    summary: str
    fields: tuple[FieldSpec, ...]
    rules: tuple[tuple[str, str], ...]  # (title, text)
    overall: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    role: str | None = None
    params: Mapping[str, float] = field(default_factory=dict)
    rule: RuleSpec | None = None
    source: str = ""
    digest: str = ""

    @property
    def features(self) -> tuple[str, ...]:
        return tuple(f.feature for f in self.fields)

    def text(self, template: str, layout: Mapping[str, object]) -> str:
        """``template`` with ``{param}`` and layout placeholders filled in."""
        values = {**layout, **{k: _fmt(v) for k, v in self.params.items()}}
        return _PLACEHOLDER.sub(lambda m: str(values[m.group(1)]), template)


def _fmt(value: float) -> str:
    return f"{value:g}"


# --- loading ---------------------------------------------------------------------------------------------


def builtin_dir() -> Path:
    """Folder of the objective files shipped with mapl."""
    return Path(str(resources.files("mapl") / "objectives"))


def builtin_names() -> list[str]:
    return sorted(p.stem for p in builtin_dir().glob("*.yaml"))


def load_objectives(
    names: Sequence[str] | None = None,
    files: Sequence[str | Path] = (),
    params: Mapping[str, float] | None = None,
) -> list[Objective]:
    """Objectives ``names`` (default: velocity, stability, smoothness) from the built-ins and ``files``.

    A file's objective replaces a built-in one of the same name. ``params`` overrides parameters as
    ``{"stability.target_height": 0.30}``.
    """
    overrides: dict[str, dict[str, float]] = {}
    for key, value in (params or {}).items():
        obj, _, par = key.partition(".")
        if not par:
            raise ConfigError(f"parameter override {key!r} must look like OBJECTIVE.PARAM")
        overrides.setdefault(obj, {})[par] = float(value)
    available: dict[str, Path] = {p.stem: p for p in sorted(builtin_dir().glob("*.yaml"))}
    user: dict[str, Objective] = {}
    for path in files:
        obj = load_objective_file(path, overrides.get(_peek_name(path), {}))
        user[obj.name] = obj
    wanted = list(names) if names else list(dict.fromkeys([*DEFAULT_OBJECTIVES, *user]))
    out = []
    for name in wanted:
        if name in user:
            out.append(user[name])
        elif name in available:
            out.append(load_objective_file(available[name], overrides.get(name, {})))
        else:
            known = ", ".join(sorted({*available, *user}))
            raise ConfigError(f"unknown objective {name!r} (known: {known}; add one with an objective file)")
    unknown = set(overrides) - {o.name for o in out}
    if unknown:
        raise ConfigError(f"parameter overrides for objectives not in use: {', '.join(sorted(unknown))}")
    if len({o.name for o in out}) != len(out):
        raise ConfigError("an objective is listed twice")
    return out


def _peek_name(path: str | Path) -> str:
    try:
        data = read_yaml(path, "objective file")
    except ConfigError:
        return ""  # load_objective_file reports the problem
    return str(data.get("name", "")) if isinstance(data, dict) else ""


def load_objective_file(path: str | Path, params: Mapping[str, float] | None = None) -> Objective:
    """Read and validate one objective YAML file."""
    path = Path(path)
    return parse_objective(read_yaml(path, "objective file"), str(path), params or {})


def parse_objective(data: object, where: str, params: Mapping[str, float] | None = None) -> Objective:
    """Validate the mapping ``data`` (a parsed YAML file) into an :class:`Objective`."""
    check = _Checker(where)
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: an objective file must be a mapping of keys to values")
    check.keys(data, _TOP_KEYS, {"name", "title", "fields", "rules"}, "")
    name = check.string(data, "name")
    if not _NAME.match(name):
        raise ConfigError(f"{where}: name {name!r} must be lower-case letters, digits and _, starting with a letter")
    merged = {**_params(check, data.get("params", {})), **{k: float(v) for k, v in (params or {}).items()}}
    unknown_params = set(params or {}) - set(_params(check, data.get("params", {})))
    if unknown_params:
        raise ConfigError(f"{where}: no parameter {sorted(unknown_params)[0]!r} to override")
    fields = tuple(_field(check, i, f) for i, f in enumerate(check.list(data, "fields")))
    if len({f.feature for f in fields}) != len(fields):
        raise ConfigError(f"{where}: a feature is listed twice in fields")
    rules = tuple(_rule(check, i, r) for i, r in enumerate(check.list(data, "rules")))
    obj = Objective(
        name=name,
        title=check.string(data, "title"),
        summary=check.string(data, "summary", required=False) or check.string(data, "title"),
        fields=fields,
        rules=rules,
        overall=tuple(check.strings(data, "overall")),
        notes=tuple(check.strings(data, "notes")),
        role=check.string(data, "role", required=False) or None,
        params=merged,
        source=where,
        digest=_digest(data, merged),
    )
    _check_placeholders(obj, where)
    if "rule_teacher" in data:
        obj = _with_rule(obj, check, data["rule_teacher"])
    return obj


def _digest(data: dict, params: Mapping[str, float]) -> str:
    blob = json.dumps({"data": data, "params": dict(params)}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _params(check: _Checker, raw: object) -> dict[str, float]:
    if not isinstance(raw, dict):
        raise ConfigError(f"{check.where}: params must be a mapping of names to numbers")
    out = {}
    for key, value in raw.items():
        if not isinstance(key, str) or not _NAME.match(key) or key in LAYOUT_NAMES or key in FEATURES:
            raise ConfigError(f"{check.where}: bad parameter name {key!r}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{check.where}: parameter {key!r} must be a number, got {value!r}")
        out[key] = float(value)
    return out


def _field(check: _Checker, i: int, raw: object) -> FieldSpec:
    where = f"fields[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{check.where}: {where} must be a mapping with feature, label and text")
    check.keys(raw, {"feature", "label", "text", "unit"}, {"feature", "label", "text"}, where)
    feature = check.string(raw, "feature", where)
    if feature not in FEATURES:
        known = ", ".join(FEATURES)
        raise ConfigError(f"{check.where}: {where}: unknown feature {feature!r} (known: {known})")
    unit = check.string(raw, "unit", where, required=False) or FEATURES[feature].unit
    return FieldSpec(feature, check.string(raw, "label", where), check.string(raw, "text", where), unit)


def _rule(check: _Checker, i: int, raw: object) -> tuple[str, str]:
    where = f"rules[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(f"{check.where}: {where} must be a mapping with title and text")
    check.keys(raw, {"title", "text"}, {"title", "text"}, where)
    return check.string(raw, "title", where), check.string(raw, "text", where)


def _check_placeholders(obj: Objective, where: str) -> None:
    texts = [obj.title, obj.summary, obj.role or "", *obj.overall, *obj.notes]
    texts += [t for r in obj.rules for t in r] + [f.text for f in obj.fields] + [f.label for f in obj.fields]
    known = {*obj.params, *LAYOUT_NAMES}
    for text in texts:
        for name in _PLACEHOLDER.findall(text):
            if name not in known:
                raise ConfigError(
                    f"{where}: placeholder {{{name}}} is neither a parameter nor one of {', '.join(LAYOUT_NAMES)}"
                )


def expression_names(obj: Objective) -> frozenset[str]:
    """Names a rule expression may use: the objective's own fields (what the prompt shows) and parameters."""
    return frozenset({*obj.features, *obj.params, "steps", "states"})


def _with_rule(obj: Objective, check: _Checker, raw: object) -> Objective:
    if not isinstance(raw, dict):
        raise ConfigError(f"{check.where}: rule_teacher must be a mapping")
    check.keys(raw, _RULE_KEYS, {"score"}, "rule_teacher")
    names = expression_names(obj)

    def expr(key: str) -> Expression | None:
        if raw.get(key) is None:
            return None
        e = Expression(str(raw[key]), names, f"{check.where}: rule_teacher.{key}")
        _dry_run(e, obj)
        return e

    tol = raw.get("tolerance", {}) or {}
    if not isinstance(tol, dict) or set(tol) - {"absolute", "relative"}:
        raise ConfigError(f"{check.where}: rule_teacher.tolerance takes 'absolute' and 'relative'")
    if (raw.get("tie_break") is None) != (raw.get("tie_break_when") is None):
        raise ConfigError(f"{check.where}: rule_teacher.tie_break and tie_break_when go together")
    mosq = raw.get("mosq_error_rate")
    rule = RuleSpec(
        score=expr("score"),
        tie_break=expr("tie_break"),
        tie_break_when=expr("tie_break_when"),
        atol=check.number(tol, "absolute", 1e-3, "rule_teacher.tolerance", lo=0.0),
        rtol=check.number(tol, "relative", 0.0, "rule_teacher.tolerance", lo=0.0),
        tie_break_tol=check.number(raw, "tie_break_tolerance", 0.0, "rule_teacher", lo=0.0),
        error_rate=check.number(raw, "error_rate", 0.0, "rule_teacher", lo=0.0, hi=1.0),
        mosq_error_rate=None if mosq is None else check.number(raw, "mosq_error_rate", 0, "rule_teacher", 0, 1),
        overall_weight=check.number(raw, "overall_weight", 1.0, "rule_teacher", lo=0.0),
    )
    return replace(obj, rule=rule)


def _dry_run(e: Expression, obj: Objective, states: int = 6) -> None:
    """Evaluate on zeros so shape mistakes surface when the file is loaded, not mid-run."""
    env: dict[str, object] = {n: np.zeros((2, states, FEATURES[n].width), np.float32) for n in obj.features}
    env |= dict(obj.params) | {"steps": 60.0, "states": float(states)}
    try:
        out = e(env)
    except (ValueError, IndexError, TypeError) as exc:
        raise ConfigError(f"{e.where}: cannot be evaluated on this objective's fields: {exc}") from None
    if out.shape != (2,):
        raise ConfigError(
            f"{e.where}: must give one number per trajectory, but gives shape {out.shape[1:]} per trajectory; "
            "reduce it with mean, sum, max or min"
        )


@dataclass
class _Checker:
    where: str

    def keys(self, raw: dict, allowed: set[str], required: set[str], ctx: str) -> None:
        prefix = f"{ctx}: " if ctx else ""
        extra = set(raw) - allowed
        if extra:
            first, allowed_list = sorted(map(str, extra))[0], ", ".join(sorted(allowed))
            raise ConfigError(f"{self.where}: {prefix}unknown key {first!r} (allowed: {allowed_list})")
        missing = required - set(raw)
        if missing:
            raise ConfigError(f"{self.where}: {prefix}missing key {sorted(missing)[0]!r}")

    def string(self, raw: dict, key: str, ctx: str = "", required: bool = True) -> str:
        value = raw.get(key)
        if value is None and not required:
            return ""
        if not isinstance(value, str) or not value.strip():
            raise ConfigError(f"{self.where}: {ctx + '.' if ctx else ''}{key} must be a non-empty string")
        return " ".join(value.split())

    def strings(self, raw: dict, key: str) -> list[str]:
        value = raw.get(key, []) or []
        if not isinstance(value, list) or not all(isinstance(v, str) and v.strip() for v in value):
            raise ConfigError(f"{self.where}: {key} must be a list of non-empty strings")
        return [" ".join(v.split()) for v in value]

    def list(self, raw: dict, key: str) -> list:
        value = raw.get(key)
        if not isinstance(value, list) or not value:
            raise ConfigError(f"{self.where}: {key} must be a non-empty list")
        return value

    def number(self, raw: dict, key: str, default: float, ctx: str, lo: float | None = None, hi=None) -> float:
        value = raw.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{self.where}: {ctx}.{key} must be a number, got {value!r}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            top = "inf" if hi is None else hi
            raise ConfigError(f"{self.where}: {ctx}.{key} = {value} is outside [{lo}, {top}]")
        return float(value)
