"""The aggregation weights (lambda) of MAPL's objective heads: the paper's, the shipped presets, a run's own."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from mapl.errors import ConfigError

#: The paper's aggregation weights (velocity, stability, smoothness): ``--lambdas paper``.
PAPER_LAMBDAS: dict[str, dict[str, float]] = {
    "plane": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.1},
    "waves": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.1},
    "stairs": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.25},
    "obstacles": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.25},
}
#: The shipped weights, used when a run gives none: the paper's, but a tenth of its smoothness weight on stairs and
#: obstacles, where (heads z-scored, blind CPU preset) the paper's 0.25 kept MAPL from climbing: stairs 0.45 and
#: level 5.2 against 0.14 and 1.7 at 19.7 M env steps (docs/benchmarks.md, "Where it stands").
LAMBDA_PRESETS: dict[str, dict[str, float]] = {
    **PAPER_LAMBDAS,
    "stairs": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.025},
    "obstacles": {"velocity": 1.5, "stability": 1.0, "smoothness": 0.025},
}


def resolve_lambdas(objectives: Sequence[str], weights: Mapping[str, float]) -> np.ndarray:
    """Weights in head order; every head needs one (a clear error otherwise)."""
    missing = [name for name in objectives if name not in weights]
    if missing:
        raise ConfigError(f"no aggregation weight (lambda) for objective(s) {missing}; given: {dict(weights)}")
    return np.array([float(weights[name]) for name in objectives], dtype=np.float32)


def preset_weights(
    heads: Sequence[str], terrain: str, table: Mapping[str, Mapping[str, float]] = LAMBDA_PRESETS
) -> dict[str, float]:
    """A preset's weight of each head (``table``: the shipped presets, or ``PAPER_LAMBDAS``); a lone head (SOSQ,
    LAPP) weighs 1."""
    preset = table[terrain] if len(heads) > 1 else {heads[0]: 1.0}
    return {name: float(preset[name]) for name in heads if name in preset}


def aggregation_weights(heads: Sequence[str], given: Mapping[str, float] | str | None, terrain: str) -> np.ndarray:
    """A run's lambdas in head order: the ones given (each naming a head), the paper's (``"paper"``), else the
    shipped preset for the terrain."""
    if given is None or given == "paper":
        return resolve_lambdas(heads, preset_weights(heads, terrain, PAPER_LAMBDAS if given else LAMBDA_PRESETS))
    unknown = sorted(set(given) - set(heads))
    if unknown:
        raise ConfigError(f"aggregation weight (lambda) for {unknown}, not an objective of this run "
                          f"(its objectives: {list(heads)})")  # fmt: skip
    return resolve_lambdas(heads, given)
