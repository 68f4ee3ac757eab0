"""A run's TensorBoard scalars, read with TensorBoard's own event reader (the benchmarks' shared helper)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


def read_scalars(run: Path, keep: Callable[[str], bool]) -> dict[str, dict[int, float]]:
    """``{tag: {iteration: value}}`` for the tags ``keep`` accepts, over every training event file of ``run``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    values: dict[str, dict[int, float]] = {}
    for path in sorted(run.glob("events.out.tfevents.*")):
        if path.suffix == ".rounds":
            continue
        events = EventAccumulator(str(path), size_guidance={"scalars": 0})
        events.Reload()
        for tag in filter(keep, events.Tags()["scalars"]):
            values.setdefault(tag, {}).update({e.step: e.value for e in events.Scalars(tag)})
    return values
