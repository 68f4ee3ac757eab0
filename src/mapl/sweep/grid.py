"""Experiment grids: method x terrain x seed x variant, read from a YAML file and expanded into runs.

A grid file::

    name: smoke
    runs_dir: runs/smoke              # where the run folders go (``--runs-dir`` overrides)
    iterations: 12                    # PPO iterations per run
    common: [--num-envs, "64"]        # arguments for every ``mapl train``
    method_args: {llm-reward: [--reward-code, "{examples}/reward_code_example.py"]}
    eval: {num_envs: 16, steps: 100, commands: [0.4, 0.7, 1.0]}   # ``mapl eval`` after training; omit: none
    jobs:                             # other commands, run once (``--out`` is added)
      accuracy: {command: [accuracy, --pairs, "20"], creates: accuracy.json}
    experiments:
      main: {methods: [expert, mapl], terrains: [plane, stairs], seeds: [0, 1]}
      long: {methods: [expert], terrains: [waves], iterations: 24}   # its own budget (default: the grid's)
      ablation:
        methods: [mapl]
        terrains: [plane]
        seeds: [0]
        variants:                     # each adds its arguments; "" is the base run
          - {name: vel, args: [--objectives, velocity]}

A run is named ``TERRAIN/METHOD[-VARIANT]/sSEED``; experiments that name the same run share it. ``{examples}``
in an argument is replaced by the path of the project's ``examples/`` folder.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapl.errors import ConfigError
from mapl.files import read_yaml
from mapl.methods.registry import METHODS
from mapl.sim.config import TERRAINS

GRID_KEYS = {"name", "runs_dir", "iterations", "common", "method_args", "eval", "jobs", "experiments", "notes"}
EXPERIMENT_KEYS = {"methods", "terrains", "seeds", "variants", "figure", "notes", "iterations"}
VARIANT_KEYS = {"name", "args", "methods", "label"}
EVAL_KEYS = {"num_envs", "steps", "commands", "posture_envs", "posture_samples", "levels", "level_seconds"}


@dataclass(frozen=True)
class RunSpec:
    """One training run of the grid."""

    run_id: str  # TERRAIN/METHOD[-VARIANT]/sSEED, also its folder under runs_dir
    method: str
    terrain: str
    seed: int
    variant: str
    args: tuple[str, ...]  # common + method + variant arguments for ``mapl train``
    experiments: tuple[str, ...]
    iterations: int  # PPO iterations: the experiment's budget, else the grid's

    @property
    def group(self) -> str:
        """The run without its seed: what learning curves average over."""
        return self.run_id.rsplit("/", 1)[0]


@dataclass
class Grid:
    name: str
    runs_dir: Path
    iterations: int
    runs: list[RunSpec]
    eval: dict[str, Any] | None
    jobs: dict[str, dict[str, Any]]
    experiments: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = ""


def builtin_grids_dir() -> Path:
    return Path(__file__).resolve().parents[1] / "grids"


def examples_dir() -> Path:
    return Path(__file__).resolve().parents[3] / "examples"


def resolve_grid_path(name_or_path: str | Path) -> Path:
    """A grid file, or the name of a shipped grid (``smoke``, ``smoke.yaml``, ``paper``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = builtin_grids_dir() / (path.name if path.suffix else f"{path.name}.yaml")
    if shipped.is_file():
        return shipped
    names = ", ".join(sorted(p.stem for p in builtin_grids_dir().glob("*.yaml")))
    raise ConfigError(f"grid {name_or_path} not found (neither a file nor a shipped grid: {names})")


def load_grid(name_or_path: str | Path, runs_dir: Path | None = None) -> Grid:
    """Read, validate and expand a grid file."""
    path = resolve_grid_path(name_or_path)
    return parse_grid(read_yaml(path, "grid file"), str(path), runs_dir)


def _strings(value: Any, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str | int | float) for v in value):
        raise ConfigError(f"{where} must be a list of strings")
    examples = str(examples_dir())
    return tuple(str(v).replace("{examples}", examples) for v in value)


def _keys(data: Any, allowed: set[str], where: str) -> dict:
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping")
    unknown = set(data) - allowed
    if unknown:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    return data


def format_budgets(iterations) -> str:
    """PPO budgets as a user reads them: '400', or '400/800' when experiments set their own."""
    return "/".join(str(n) for n in sorted(set(iterations)))


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{where} must be a positive integer")
    return value


def parse_grid(data: Any, where: str = "grid", runs_dir: Path | None = None) -> Grid:
    data = _keys(data, GRID_KEYS, where)
    iterations = _positive_int(data.get("iterations", 300), f"{where}: iterations")
    common = _strings(data.get("common"), f"{where}: common")
    method_args = _keys(data.get("method_args") or {}, set(METHODS), f"{where}: method_args")
    method_args = {m: _strings(a, f"{where}: method_args.{m}") for m, a in method_args.items()}
    ev = data.get("eval")
    if ev is not None:
        ev = dict(_keys(ev, EVAL_KEYS, f"{where}: eval"))
    jobs = _keys(data.get("jobs") or {}, set(data.get("jobs") or {}), f"{where}: jobs")
    for name, job in jobs.items():
        job = _keys(job, {"command", "creates"}, f"{where}: jobs.{name}")
        if not _strings(job.get("command"), f"{where}: jobs.{name}.command") or not job.get("creates"):
            raise ConfigError(f"{where}: jobs.{name} needs a command and the file it creates")
    experiments = _keys(data.get("experiments"), set(data.get("experiments") or {}), f"{where}: experiments")
    if not experiments:
        raise ConfigError(f"{where}: no experiments")
    runs: dict[str, RunSpec] = {}
    for exp_name, exp in experiments.items():
        ctx = f"{where}: experiments.{exp_name}"
        exp = _keys(exp, EXPERIMENT_KEYS, ctx)
        methods = list(exp.get("methods") or [])
        terrains = list(exp.get("terrains") or ["plane"])
        seeds = list(exp.get("seeds") or [0])
        budget = _positive_int(exp.get("iterations", iterations), f"{ctx}: iterations")
        for m in methods:
            if m not in METHODS:
                raise ConfigError(f"{ctx}: unknown method {m!r} (choose from {', '.join(METHODS)})")
        for t in terrains:
            if t not in TERRAINS:
                raise ConfigError(f"{ctx}: unknown terrain {t!r} (choose from {', '.join(TERRAINS)})")
        if not methods or not all(isinstance(s, int) for s in seeds):
            raise ConfigError(f"{ctx}: needs methods and integer seeds")
        variants = exp.get("variants") or [{"name": ""}]
        for v in variants:
            v = _keys(v, VARIANT_KEYS, f"{ctx}: variant")
            vname = str(v.get("name", ""))
            if vname and not vname.replace("-", "").replace("_", "").replace(".", "").isalnum():
                raise ConfigError(f"{ctx}: variant name {vname!r} may hold only letters, digits, '-', '_', '.'")
            vmethods = v.get("methods") or methods
            for method in vmethods:
                if method not in METHODS:
                    raise ConfigError(f"{ctx}: unknown method {method!r} in variant {vname!r}")
                args = common + method_args.get(method, ()) + _strings(v.get("args"), f"{ctx}: {vname}.args")
                for terrain in terrains:
                    for seed in seeds:
                        run_id = f"{terrain}/{method}{'-' + vname if vname else ''}/s{seed}"
                        old = runs.get(run_id)
                        if old is not None and (old.args, old.iterations) != (args, budget):
                            raise ConfigError(f"{ctx}: run {run_id} is defined twice with different arguments "
                                              "or budgets")  # fmt: skip
                        exps = (*old.experiments, exp_name) if old else (exp_name,)
                        runs[run_id] = RunSpec(run_id, method, terrain, int(seed), vname, args, exps, budget)
    out = Path(runs_dir or data.get("runs_dir") or f"runs/{data.get('name', 'sweep')}")
    return Grid(str(data.get("name", "sweep")), out, iterations, list(runs.values()), ev, jobs, experiments, where)
