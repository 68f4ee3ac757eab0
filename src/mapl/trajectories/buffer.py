"""The trajectory replay buffer B: a bounded FIFO with stable ids, pair sampling and an npz file format."""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from mapl.errors import ConfigError
from mapl.run_folder import RunFolder
from mapl.sim.state_record import REPLAY_FIELDS
from mapl.trajectories.recorder import META_FIELDS, TrajectoryBatch

FILE_FORMAT = "mapl-trajectories"
FILE_VERSION = 1
RUN_TRAJECTORY_FILE = RunFolder.TRAJECTORIES  # a run folder's buffer file
QPOS_WIDTH = REPLAY_FIELDS["qpos"][0][0]


def sample_pairs(ids: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) uniformly drawn pairs of distinct entries of ``ids``."""
    ids = np.asarray(ids)
    if len(ids) < 2:
        raise ValueError("need at least 2 trajectories to sample pairs")
    i = rng.integers(0, len(ids), n)
    j = (i + rng.integers(1, len(ids), n)) % len(ids)
    return ids[np.stack([i, j], axis=1)]


class TrajectoryBuffer:
    """Keeps the ``capacity`` most recent trajectories. Ids are consecutive ints, so an id's slot is id % capacity."""

    def __init__(self, capacity: int = 1000, first_id: int = 0) -> None:
        if capacity < 2:
            raise ValueError("a trajectory buffer needs room for at least 2 trajectories")
        self.capacity = capacity
        self.next_id = first_id
        self.size = 0
        self.horizon: int | None = None
        self._features: dict[str, np.ndarray] = {}
        self._meta: dict[str, np.ndarray] = {}
        self._steps: dict[str, np.ndarray] | None = None
        self._qpos: np.ndarray | None = None

    def __len__(self) -> int:
        return self.size

    @property
    def ids(self) -> np.ndarray:
        """Ids held, oldest first."""
        return np.arange(self.next_id - self.size, self.next_id, dtype=np.int64)

    def _allocate(self, features, meta, horizon, steps, qpos) -> None:
        def alloc(arrays):
            return {k: np.zeros((self.capacity, *v.shape[1:]), v.dtype) for k, v in arrays.items()}

        self.horizon = horizon
        self._features = alloc(features)
        self._meta = {k: np.zeros(self.capacity, dtype) for k, dtype in META_FIELDS.items()}
        self._steps = None if steps is None else alloc(steps)
        self._qpos = None if qpos is None else alloc({"q": qpos})["q"]

    def extend(self, features, meta, horizon: int, steps=None, qpos=None) -> np.ndarray:
        """Append n trajectories (features (n, M, w), meta (n,), optional raw windows and joint states);
        returns their ids. A buffer that keeps raw windows or joint states needs them on every call."""
        n = len(next(iter(features.values())))
        if self.horizon is None:
            self._allocate(features, meta, horizon, steps, qpos)
        elif horizon != self.horizon or features.keys() != self._features.keys():
            raise ValueError(f"buffer holds {self.horizon}-step trajectories, got {horizon}-step ones")
        ids = np.arange(self.next_id, self.next_id + n, dtype=np.int64)
        keep = slice(max(0, n - self.capacity), n)  # more than capacity at once: only the newest survive
        slots = ids[keep] % self.capacity
        for k, v in features.items():
            self._features[k][slots] = v[keep]
        for k in META_FIELDS:
            self._meta[k][slots] = meta[k][keep]
        if self._steps is not None:
            if steps is None:
                raise ValueError("this buffer keeps raw steps: pass them")
            for k, v in steps.items():
                self._steps[k][slots] = v[keep]
        if self._qpos is not None:
            if qpos is None:
                raise ValueError("this buffer keeps joint states: pass them")
            self._qpos[slots] = qpos[keep]
        self.next_id += n
        self.size = min(self.capacity, self.size + n)
        return ids

    def get(self, ids: np.ndarray) -> TrajectoryBatch:
        """The trajectories with these ids (all must still be held)."""
        ids = np.asarray(ids, np.int64)
        if ids.size and (ids.min() < self.next_id - self.size or ids.max() >= self.next_id):
            raise KeyError("some trajectory ids are no longer (or not yet) in the buffer")
        slots = ids % self.capacity
        steps = None if self._steps is None else {k: v[slots] for k, v in self._steps.items()}
        return TrajectoryBatch(
            ids=ids,
            features={k: v[slots] for k, v in self._features.items()},
            meta={k: v[slots] for k, v in self._meta.items()},
            horizon=int(self.horizon or 0),
            steps=steps,
            qpos=None if self._qpos is None else self._qpos[slots],
        )

    def all(self) -> TrajectoryBatch:
        """Every trajectory held, oldest first."""
        return self.get(self.ids)

    def sample_pairs(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, 2) ids of uniformly drawn pairs of distinct trajectories held."""
        return sample_pairs(self.ids, n, rng)

    # --- files -------------------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write the held trajectories to an .npz file (atomically: a crash leaves the old file)."""
        batch = self.all()
        arrays = {"ids": batch.ids}
        arrays |= {f"features/{k}": v for k, v in batch.features.items()}
        arrays |= {f"meta/{k}": v for k, v in batch.meta.items()}
        if batch.steps is not None:
            arrays |= {f"steps/{k}": v for k, v in batch.steps.items()}
        if batch.qpos is not None:
            arrays["qpos"] = batch.qpos
        info = {"format": FILE_FORMAT, "version": FILE_VERSION, "horizon": self.horizon}
        info |= {"capacity": self.capacity, "next_id": self.next_id}
        arrays["info"] = np.array(json.dumps(info))
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise ConfigError(f"cannot write trajectory file {path} ({exc.strerror or exc})") from None

    @classmethod
    def load(cls, path: str | os.PathLike, capacity: int | None = None) -> TrajectoryBuffer:
        """Read a file written by :meth:`save`."""
        try:
            with np.load(path, allow_pickle=False) as data:
                info = json.loads(str(data["info"]))
                arrays = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise ConfigError(f"trajectory file {path} does not exist") from None
        except IsADirectoryError:
            raise ConfigError(f"trajectory file {path} is a folder, not a file") from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # damaged or another format
            raise ConfigError(f"{path} is not a mapl trajectory file ({_load_failure(exc)})") from None
        if not isinstance(info, dict) or info.get("format") != FILE_FORMAT or info.get("version") != FILE_VERSION:
            raise ConfigError(f"{path} is not a mapl trajectory file of version {FILE_VERSION}")

        def group(prefix):
            return {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(prefix + "/")}

        ids = arrays["ids"]
        buf = cls(capacity or max(2, int(info["capacity"])), first_id=int(ids[0]) if len(ids) else 0)
        if len(ids):
            if np.any(np.diff(ids) != 1):
                raise ConfigError(f"{path}: trajectory ids are not consecutive")
            steps = group("steps") or None
            qpos = arrays.get("qpos")
            if qpos is not None and (qpos.ndim != 3 or len(qpos) != len(ids) or qpos.shape[2] != QPOS_WIDTH):
                raise ConfigError(f"{path}: its joint states do not match its {len(ids)} trajectories")
            buf.extend(group("features"), group("meta"), int(info["horizon"]), steps, qpos)
        else:
            buf.next_id = int(info["next_id"])
        return buf


def _load_failure(exc: Exception) -> str:
    """np.load's reason in one line, without its advice to load pickled data: that runs code from the file."""
    text = " ".join(str(exc).split())
    if isinstance(exc, EOFError) or not text:
        return "empty or truncated"
    return "not an .npz archive" if "pickle" in text else text
