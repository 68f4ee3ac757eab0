"""The state record kept on a torch device (the Warp backend): one packed tensor, mirrored to numpy on demand.

The env writes every field of ``sim/state_record.py`` into float64 column views of one (N, K) tensor (counts,
flags and levels are small integers, exact in float64). ``host()`` copies the tensor to the host once per step,
the first time someone reads it, and casts each field into the documented numpy dtype, in arrays that are
reused (the same objects every step, as on the numpy env).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from mapl.sim.arrays import host
from mapl.sim.state_record import FIELDS, REPLAY_FIELDS, empty_record


class DeviceRecord:
    """``record[name]``: a writable (N, *shape) view on ``device``; ``host()``: the numpy record."""

    def __init__(self, num_envs: int, device: torch.device):
        fields = FIELDS | REPLAY_FIELDS
        widths = {name: math.prod(shape) for name, (shape, _, _) in fields.items()}
        self.packed = torch.zeros((num_envs, sum(widths.values())), dtype=torch.float64, device=device)
        self.columns: dict[str, slice] = {}
        self.views: dict[str, torch.Tensor] = {}
        start = 0
        for name, (shape, _, _) in fields.items():
            cols = slice(start, start + widths[name])
            self.columns[name] = cols
            self.views[name] = self.packed[:, cols] if shape else self.packed[:, cols.start]
            start = cols.stop
        self.shapes = {name: shape for name, (shape, _, _) in fields.items()}
        self.mirror = empty_record(num_envs)
        self.fresh = True
        self.host_flags: dict[str, np.ndarray] = {}  # this step's flags the env already copied to the host

    def __getitem__(self, name: str) -> torch.Tensor:
        return self.views[name]

    def __contains__(self, name: object) -> bool:
        return name in self.views

    def written(self, **host_flags: np.ndarray) -> None:
        """The env wrote a new step: the next ``host()`` copies it; ``host_flags`` (done, time_out) are host
        copies of its flags, which readers take instead of copying the flags again."""
        self.fresh = False
        self.host_flags = host_flags

    def host(self) -> dict[str, np.ndarray]:
        if not self.fresh:
            packed = self.packed.cpu().numpy()
            for name, cols in self.columns.items():
                self.mirror[name][...] = packed[:, cols].reshape(self.mirror[name].shape)
            self.fresh = True
        return self.mirror


def host_flag(record: Mapping[str, Any], name: str) -> np.ndarray:
    """A step's boolean field as a host array: the env's copy on a device record, else the record's own."""
    if isinstance(record, DeviceRecord) and name in record.host_flags:
        return record.host_flags[name]
    return host(record[name]).astype(bool)
