"""The expert-reward split of a ``mapl accuracy`` folder: per pair and objective, the expert's y."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from mapl.run_folder import RunFolder

ROLLOUT_FILE = RunFolder.ROLLOUT  # written by mapl accuracy beside its label store


def expert_labels(run_dir: Path | None) -> dict[str, dict[int, float]]:
    """objective (and ``overall``) -> pair id -> expert y, or {} when the folder has no readable rollout."""
    path = None if run_dir is None else run_dir / ROLLOUT_FILE
    if path is None or not path.is_file():
        return {}
    from mapl.eval import ranking  # imports torch: only when there is something to compare with

    try:
        with np.load(path, allow_pickle=False) as f:
            pair_ids, sums, meta = f["pair_ids"], f["sums"], json.loads(str(f["meta"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return {}
    term_sums = {t: sums[:, :, j] for j, t in enumerate(meta["terms"])}
    parts = ranking.expert_parts(term_sums)
    ids = [int(p) for p in pair_ids]
    out = {}
    for name, part in parts.items():
        y = ranking.expert_preference(part[:, 0], part[:, 1])
        out[name] = dict(zip(ids, y.tolist(), strict=True))
    out["lapp"] = out[ranking.OVERALL]  # LAPP's single preference is judged against the full reward
    return out
