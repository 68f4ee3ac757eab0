"""The label store: one SQLite file per run holding trajectories, pairs, labels with provenance, and every reply.

Replies are cached under (model, prompt hash, sample index), so re-labeling or resuming re-queries nothing that
was answered. The file is in WAL mode with ``synchronous=NORMAL``: each reply and each labeled batch is its own
transaction, so a killed process loses at most the requests in flight. The file carries an application id;
anything else (another program's database, a damaged file, a newer schema) is refused with a clear message.
Only the thread that opened the store may use it.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path

import numpy as np

from mapl.errors import ConfigError
from mapl.objectives.prompts import PairBatch
from mapl.run_folder import RunFolder
from mapl.sim.state_record import REPLAY_FIELDS
from mapl.teachers.teacher import Reply
from mapl.trajectories.recorder import META_FIELDS, REPLAY_STRIDE, TrajectoryBatch

RUN_STORE_FILE = RunFolder.STORE  # a run folder's label store
APPLICATION_ID = 0x4D41504C  # "MAPL"
SCHEMA_VERSION = 1
SQLITE_MAGIC = b"SQLite format 3\x00"
_CHUNK = 500  # ids per "IN (...)" query
HUMAN_TEACHER = "human"  # the teacher of labels given in mapl ui
HUMAN_MODEL_PREFIX = "human:"  # + who: the model part of their key
HUMAN_QUERY = "momq"
QPOS_WIDTH = REPLAY_FIELDS["qpos"][0][0]

SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE trajectories (
    traj_id INTEGER PRIMARY KEY, source TEXT NOT NULL, env INTEGER, start_step INTEGER, terminal INTEGER,
    time_out INTEGER, terrain_type INTEGER, terrain_level INTEGER, tag INTEGER, features BLOB NOT NULL);
CREATE TABLE pairs (
    pair_id INTEGER PRIMARY KEY,
    traj_a INTEGER NOT NULL REFERENCES trajectories (traj_id),
    traj_b INTEGER NOT NULL REFERENCES trajectories (traj_id),
    round INTEGER NOT NULL DEFAULT 0, created REAL NOT NULL);
CREATE TABLE labels (
    pair_id INTEGER NOT NULL REFERENCES pairs (pair_id), objective TEXT NOT NULL, query TEXT NOT NULL,
    model TEXT NOT NULL, label REAL NOT NULL, soft REAL NOT NULL,
    votes_0 INTEGER NOT NULL, votes_1 INTEGER NOT NULL, votes_2 INTEGER NOT NULL, samples INTEGER NOT NULL,
    teacher TEXT NOT NULL, prompt_hash TEXT NOT NULL, temperature REAL, created REAL NOT NULL, run_id INTEGER,
    PRIMARY KEY (pair_id, objective, query, model));
CREATE TABLE replies (
    model TEXT NOT NULL, prompt_hash TEXT NOT NULL, sample INTEGER NOT NULL, text TEXT NOT NULL,
    prompt_tokens INTEGER NOT NULL, completion_tokens INTEGER NOT NULL, finish_reason TEXT, created REAL NOT NULL,
    PRIMARY KEY (model, prompt_hash, sample));
CREATE TABLE failures (
    failure_id INTEGER PRIMARY KEY, run_id INTEGER, query TEXT NOT NULL, prompt_hash TEXT NOT NULL,
    pair_ids TEXT NOT NULL, kind TEXT NOT NULL, detail TEXT, created REAL NOT NULL);
CREATE TABLE runs (
    run_id INTEGER PRIMARY KEY, started REAL NOT NULL, finished REAL, settings TEXT NOT NULL, summary TEXT);
"""
# Added after schema 1 shipped; created on open, so older stores gain them without a version bump.
ADDED_TABLES = """
CREATE TABLE IF NOT EXISTS unusable_replies (
    model TEXT NOT NULL, prompt_hash TEXT NOT NULL, sample INTEGER NOT NULL, reason TEXT NOT NULL,
    created REAL NOT NULL, PRIMARY KEY (model, prompt_hash, sample));
CREATE TABLE IF NOT EXISTS trajectory_qpos (
    traj_id INTEGER PRIMARY KEY REFERENCES trajectories (traj_id), stride INTEGER NOT NULL,
    frames INTEGER NOT NULL, qpos BLOB NOT NULL);
"""

LABEL_COLUMNS = (
    "pair_id",
    "traj_a",
    "traj_b",
    "objective",
    "query",
    "model",
    "label",
    "soft",
    "votes_0",
    "votes_1",
    "votes_2",
    "samples",
    "teacher",
    "prompt_hash",
    "temperature",
    "created",
    "run_id",
)


@dataclass
class LabelRows:
    """Labels for one batch and one output, as arrays over its pairs (what the labeler writes)."""

    pair_ids: np.ndarray
    objective: str
    query: str
    model: str
    label: np.ndarray
    soft: np.ndarray
    counts: np.ndarray  # (n, 3)
    samples: int
    teacher: str
    prompt_hash: str
    temperature: float | None
    run_id: int | None = None


@dataclass
class PreferenceData:
    """Labeled pairs ready for a scorer: features of both sides and, per objective, y (NaN where unlabeled)."""

    objectives: tuple[str, ...]
    pair_ids: np.ndarray
    traj_a: np.ndarray
    traj_b: np.ndarray
    a: dict[str, np.ndarray]
    b: dict[str, np.ndarray]
    label: np.ndarray  # (n, k) hard y in {0, 0.5, 1}
    soft: np.ndarray  # (n, k) vote-mean y
    votes: np.ndarray  # (n, k, 3)
    horizon: int

    def __len__(self) -> int:
        return len(self.pair_ids)


class LabelStore:
    """A run's label database. Open with :meth:`open`; use as a context manager to close it."""

    def __init__(self, path: Path, con: sqlite3.Connection) -> None:
        self.path = path
        self._con = con
        self._features: dict[int, np.ndarray] = {}
        self._layout: list[tuple[str, int]] | None = None
        self._states = 0
        self.horizon = 0
        self._read_layout()

    # --- opening -----------------------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | Path) -> LabelStore:
        """Open (or create) the store at ``path``; ConfigError if it is not a mapl label store."""
        path = Path(path)
        if path.is_dir():
            raise ConfigError(f"{path} is a folder, not a label store file")
        if path.exists() and path.stat().st_size > 0:
            with open(path, "rb") as fh:
                if fh.read(16) != SQLITE_MAGIC:
                    raise ConfigError(f"{path} is not a mapl label store (not an SQLite database)")
        path.parent.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(path, isolation_level=None, timeout=10.0)
        try:
            cls._prepare(con, path)
        except sqlite3.DatabaseError as exc:
            con.close()
            raise ConfigError(f"{path} is damaged or not a mapl label store ({exc})") from None
        except ConfigError:
            con.close()
            raise
        return cls(path, con)

    @staticmethod
    def _prepare(con: sqlite3.Connection, path: Path) -> None:
        app = con.execute("PRAGMA application_id").fetchone()[0]
        tables = con.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
        if app == 0 and tables == 0:
            con.execute("PRAGMA journal_mode=WAL")
            con.executescript(
                f"BEGIN; {SCHEMA} PRAGMA application_id={APPLICATION_ID}; PRAGMA user_version={SCHEMA_VERSION}; COMMIT;"
            )
        elif app != APPLICATION_ID:
            raise ConfigError(f"{path} is an SQLite database of another application, not a mapl label store")
        version = con.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise ConfigError(f"{path} was written by a newer mapl (schema {version} > {SCHEMA_VERSION})")
        check = con.execute("PRAGMA quick_check").fetchone()[0]
        if check != "ok":
            raise ConfigError(f"{path} is damaged: {check}")
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=NORMAL")
        con.execute("PRAGMA foreign_keys=ON")
        con.executescript(ADDED_TABLES)

    def close(self) -> None:
        self._con.close()

    def __enter__(self) -> LabelStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One transaction; inside another (``batch``), a savepoint: all or nothing either way."""
        con = self._con
        begin, commit, rollback = "BEGIN IMMEDIATE", "COMMIT", ("ROLLBACK",)
        if con.in_transaction:
            begin, commit, rollback = "SAVEPOINT tx", "RELEASE tx", ("ROLLBACK TO tx", "RELEASE tx")
        con.execute(begin)
        try:
            yield con
        except BaseException:
            for statement in rollback:
                con.execute(statement)
            raise
        con.execute(commit)

    @contextmanager
    def batch(self) -> Iterator[None]:
        """Several writes in one transaction (one commit instead of one each: the labeler's direct path)."""
        with self._tx():
            yield

    def _rows(self, sql: str, ids: Sequence[int]) -> list[tuple]:
        """``sql`` with one ``{}`` for a list of placeholders, run over ``ids`` in chunks."""
        out: list[tuple] = []
        ids = [int(i) for i in ids]
        for i in range(0, len(ids), _CHUNK):
            part = ids[i : i + _CHUNK]
            out += self._con.execute(sql.format(",".join("?" * len(part))), part).fetchall()
        return out

    # --- trajectories ------------------------------------------------------------------------------------

    def _read_layout(self) -> None:
        row = self._con.execute("SELECT value FROM meta WHERE key = 'layout'").fetchone()
        if row:
            info = json.loads(row[0])
            self._layout = [tuple(x) for x in info["features"]]
            self._states, self.horizon = int(info["states"]), int(info["horizon"])

    def _set_layout(self, batch: TrajectoryBatch) -> None:
        layout = [(k, int(v.shape[2])) for k, v in batch.features.items()]
        if self._layout is None:
            info = {"features": layout, "states": batch.states, "horizon": batch.horizon}
            self._con.execute("INSERT INTO meta VALUES ('layout', ?)", (json.dumps(info),))
            self._layout, self._states, self.horizon = layout, batch.states, batch.horizon
        elif layout != self._layout or batch.states != self._states or batch.horizon != self.horizon:
            raise ConfigError(
                f"{self.path} holds {self.horizon}-step trajectories of {self._states} states with other features; "
                "use a new store for these"
            )

    def _blob(self, batch: TrajectoryBatch) -> np.ndarray:
        flat = [batch.features[k].reshape(len(batch), -1).astype(np.float32) for k, _ in self._layout or []]
        return np.concatenate(flat, axis=1)

    def add_trajectories(self, batch: TrajectoryBatch, source: str = "") -> int:
        """Register trajectories (features, metadata and joint states when the batch has them); returns how
        many were new.

        An id already stored with different features is an error: ids must be unique within a run.
        """
        if not len(batch):
            return 0
        with self._tx() as con:
            self._set_layout(batch)
            flat = self._blob(batch)
            known = dict(self._rows("SELECT traj_id, features FROM trajectories WHERE traj_id IN ({})", batch.ids))
            rows = []
            for i, tid in enumerate(batch.ids.tolist()):
                blob = flat[i].tobytes()
                if tid in known:
                    if known[tid] != blob:
                        raise ConfigError(f"trajectory id {tid} is already in {self.path} with other data")
                    continue
                meta = [int(batch.meta[k][i]) for k in META_FIELDS]
                rows.append((tid, source, *meta, blob))
            con.executemany(f"INSERT INTO trajectories VALUES ({','.join('?' * 10)})", rows)
            if batch.qpos is not None:
                qpos = np.ascontiguousarray(batch.qpos, np.float32)
                frames = qpos.shape[1]
                qrows = [(tid, REPLAY_STRIDE, frames, qpos[i].tobytes()) for i, tid in enumerate(batch.ids.tolist())]
                con.executemany("INSERT OR IGNORE INTO trajectory_qpos VALUES (?, ?, ?, ?)", qrows)
        if not con.in_transaction:  # committed: the run labels what it just recorded without reading it back
            for row in rows:
                self._features[row[0]] = np.frombuffer(row[-1], np.float32)
        return len(rows)

    def joint_states(self, traj_id: int) -> tuple[np.ndarray, int] | None:
        """A trajectory's joint states (frames, 19) and the control steps between frames; None if not kept."""
        row = self._con.execute(
            "SELECT stride, frames, qpos FROM trajectory_qpos WHERE traj_id = ?", (int(traj_id),)
        ).fetchone()
        if row is None:
            return None
        stride, frames, blob = row
        if not isinstance(blob, bytes) or frames < 1 or stride < 1 or len(blob) != frames * QPOS_WIDTH * 4:
            raise ConfigError(f"{self.path}: the joint states of trajectory {traj_id} are damaged")
        return np.frombuffer(blob, np.float32).reshape(frames, QPOS_WIDTH), int(stride)

    def trajectory_meta(self, traj_id: int) -> dict[str, int] | None:
        """A trajectory's metadata columns (``META_FIELDS``), or None if it is not stored."""
        cols = ", ".join(META_FIELDS)
        row = self._con.execute(f"SELECT {cols} FROM trajectories WHERE traj_id = ?", (int(traj_id),)).fetchone()
        return None if row is None else dict(zip(META_FIELDS, row, strict=True))

    def trajectory_ids(self) -> np.ndarray:
        rows = self._con.execute("SELECT traj_id FROM trajectories ORDER BY traj_id").fetchall()
        return np.array([r[0] for r in rows], np.int64)

    def _flat_features(self, ids: np.ndarray) -> np.ndarray:
        missing = [i for i in dict.fromkeys(ids.tolist()) if i not in self._features]
        if missing:
            for tid, blob in self._rows("SELECT traj_id, features FROM trajectories WHERE traj_id IN ({})", missing):
                self._features[tid] = np.frombuffer(blob, np.float32)
        try:
            return np.stack([self._features[i] for i in ids.tolist()])
        except KeyError as exc:
            raise ConfigError(f"trajectory {exc.args[0]} is not in {self.path}") from None

    def features(self, ids: np.ndarray) -> dict[str, np.ndarray]:
        """Stored features (n, M, width) of the trajectories ``ids``."""
        ids = np.asarray(ids, np.int64)
        if not len(ids) or self._layout is None:
            return {}
        flat = self._flat_features(ids)
        out, col = {}, 0
        for name, width in self._layout:
            size = self._states * width
            out[name] = flat[:, col : col + size].reshape(len(ids), self._states, width)
            col += size
        return out

    # --- pairs -------------------------------------------------------------------------------------------

    def add_pairs(self, traj_a: np.ndarray, traj_b: np.ndarray, round: int = 0) -> np.ndarray:
        """Add pairs of stored trajectories; returns their new pair ids, in order."""
        now = time.time()
        rows = [(int(a), int(b), int(round), now) for a, b in zip(traj_a, traj_b, strict=True)]
        with self._tx() as con:
            start = con.execute("SELECT coalesce(max(pair_id), -1) + 1 FROM pairs").fetchone()[0]
            try:
                con.executemany(
                    "INSERT INTO pairs (pair_id, traj_a, traj_b, round, created) VALUES (?, ?, ?, ?, ?)",
                    [(start + i, *r) for i, r in enumerate(rows)],
                )
            except sqlite3.IntegrityError:
                raise ConfigError("pairs must join trajectories already in the store") from None
        return np.arange(start, start + len(rows), dtype=np.int64)

    def pairs(self, round: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pair_ids, traj_a, traj_b) of all pairs (or one round's), in pair-id order."""
        sql, args = "SELECT pair_id, traj_a, traj_b FROM pairs", ()
        if round is not None:
            sql, args = sql + " WHERE round = ?", (round,)
        rows = np.array(self._con.execute(sql + " ORDER BY pair_id", args).fetchall(), np.int64).reshape(-1, 3)
        return rows[:, 0], rows[:, 1], rows[:, 2]

    def pair_batch(self, pair_ids: np.ndarray) -> PairBatch:
        """The pairs ``pair_ids`` with both trajectories' features, in the given order."""
        pair_ids = np.asarray(pair_ids, np.int64)
        found = dict((r[0], r[1:]) for r in self._rows("SELECT * FROM pairs WHERE pair_id IN ({})", pair_ids))
        try:
            ab = np.array([found[int(p)][:2] for p in pair_ids], np.int64).reshape(-1, 2)
        except KeyError as exc:
            raise ConfigError(f"pair {exc.args[0]} is not in {self.path}") from None
        return PairBatch(pair_ids, ab[:, 0], ab[:, 1], self.features(ab[:, 0]), self.features(ab[:, 1]), self.horizon)

    def import_labelled(self, source: LabelStore, objectives: Sequence[str], round: int = 0) -> np.ndarray:
        """Copy ``source``'s pairs that have a label for one of ``objectives`` into this store as pairs of
        ``round``: their trajectories (ids kept, with joint states), every teacher's and person's labels for
        those objectives, and the replies behind them. One transaction; returns the new pair ids."""
        if source.path.resolve() == self.path.resolve():
            raise ConfigError(f"{self.path} cannot import its own labels")
        wanted = [r for r in source.labels() if r["objective"] in objectives]
        old_pairs = sorted({r["pair_id"] for r in wanted})
        if not old_pairs:
            return np.zeros(0, np.int64)
        if source._layout is None or (self._layout is not None and source._layout != self._layout):
            raise ConfigError(f"{source.path} holds trajectories with other features than {self.path}")
        if self._layout is not None and (source._states, source.horizon) != (self._states, self.horizon):
            raise ConfigError(f"{source.path} holds {source.horizon}-step trajectories, {self.path} others")
        pairs = source._rows("SELECT pair_id, traj_a, traj_b FROM pairs WHERE pair_id IN ({})", old_pairs)
        traj_ids = sorted({t for _, a, b in pairs for t in (a, b)})
        trajectories = source._rows("SELECT * FROM trajectories WHERE traj_id IN ({})", traj_ids)
        qpos = source._rows("SELECT * FROM trajectory_qpos WHERE traj_id IN ({})", traj_ids)
        hashes = sorted({r["prompt_hash"] for r in wanted})
        replies = source._con.execute(
            f"SELECT * FROM replies WHERE prompt_hash IN ({','.join('?' * len(hashes))})", hashes
        ).fetchall() if hashes else []  # fmt: skip
        with self._tx() as con:
            if self._layout is None:
                info = {"features": source._layout, "states": source._states, "horizon": source.horizon}
                con.execute("INSERT INTO meta VALUES ('layout', ?)", (json.dumps(info),))
            known = dict(self._rows("SELECT traj_id, features FROM trajectories WHERE traj_id IN ({})", traj_ids))
            clash = [row[0] for row in trajectories if row[0] in known and known[row[0]] != row[-1]]
            if clash:
                raise ConfigError(f"trajectory id {clash[0]} is already in {self.path} with other data")
            con.executemany(f"INSERT OR IGNORE INTO trajectories VALUES ({','.join('?' * 10)})", trajectories)
            con.executemany("INSERT OR IGNORE INTO trajectory_qpos VALUES (?, ?, ?, ?)", qpos)
            start = con.execute("SELECT coalesce(max(pair_id), -1) + 1 FROM pairs").fetchone()[0]
            new_id = {old: start + i for i, (old, _, _) in enumerate(sorted(pairs))}
            now = time.time()
            con.executemany(
                "INSERT INTO pairs (pair_id, traj_a, traj_b, round, created) VALUES (?, ?, ?, ?, ?)",
                [(new_id[p], a, b, int(round), now) for p, a, b in sorted(pairs)],
            )
            columns = [c for c in LABEL_COLUMNS if c not in ("traj_a", "traj_b")]
            con.executemany(
                f"INSERT INTO labels ({', '.join(columns)}) VALUES ({','.join('?' * len(columns))})",
                [tuple(new_id[r[c]] if c == "pair_id" else None if c == "run_id" else r[c] for c in columns)
                 for r in wanted],
            )  # fmt: skip
            con.executemany(f"INSERT OR IGNORE INTO replies VALUES ({','.join('?' * 8)})", replies)
        self._read_layout()
        return np.array(sorted(new_id.values()), np.int64)

    # --- replies -----------------------------------------------------------------------------------------

    def get_reply(self, model: str, prompt_hash: str, sample: int) -> Reply | None:
        row = self._con.execute(
            "SELECT text, prompt_tokens, completion_tokens, finish_reason FROM replies "
            "WHERE model = ? AND prompt_hash = ? AND sample = ?",
            (model, prompt_hash, sample),
        ).fetchone()
        return None if row is None else Reply(*row)

    def put_reply(self, model: str, prompt_hash: str, sample: int, reply: Reply) -> None:
        with self._tx() as con:
            con.execute(
                "INSERT OR REPLACE INTO replies VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (model, prompt_hash, sample, reply.text, reply.prompt_tokens, reply.completion_tokens,
                 reply.finish_reason, time.time()),
            )  # fmt: skip

    def mark_unusable(self, model: str, prompt_hash: str, sample: int, reason: str) -> None:
        """Remember that a cached reply cannot be read, so that a rerun re-asks instead of reading it again."""
        with self._tx() as con:
            con.execute(
                "INSERT OR REPLACE INTO unusable_replies VALUES (?, ?, ?, ?, ?)",
                (model, prompt_hash, sample, reason[:200], time.time()),
            )

    def unusable_reason(self, model: str, prompt_hash: str, sample: int) -> str | None:
        """Why a cached reply was marked unusable, or None."""
        row = self._con.execute(
            "SELECT reason FROM unusable_replies WHERE model = ? AND prompt_hash = ? AND sample = ?",
            (model, prompt_hash, sample),
        ).fetchone()
        return None if row is None else row[0]

    def count_replies(self) -> int:
        return self._con.execute("SELECT count(*) FROM replies").fetchone()[0]

    # --- labels ------------------------------------------------------------------------------------------

    def labeled(self, pair_ids: np.ndarray, objective: str, query: str, model: str) -> np.ndarray:
        """Which of ``pair_ids`` already have a label for (objective, query, model)."""
        have = set()
        ids = [int(p) for p in pair_ids]
        for i in range(0, len(ids), _CHUNK):
            part = ids[i : i + _CHUNK]
            sql = (
                "SELECT pair_id FROM labels WHERE objective = ? AND query = ? AND model = ? "
                f"AND pair_id IN ({','.join('?' * len(part))})"
            )
            have |= {r[0] for r in self._con.execute(sql, (objective, query, model, *part))}
        return np.array([p in have for p in ids], bool)

    def write_labels(self, rows: Sequence[LabelRows], overwrite: bool = False) -> int:
        """Write the voted labels of one batch atomically; pairs without votes are skipped. Returns rows written."""
        verb = "INSERT OR REPLACE" if overwrite else "INSERT OR IGNORE"
        now, count = time.time(), 0
        with self._tx() as con:
            for r in rows:
                ok = ~np.isnan(r.label)
                counts = np.asarray(r.counts)[ok]
                # columns as Python lists (.tolist(): one call per column, not one per value), zipped into rows
                varying = (r.pair_ids[ok], r.label[ok], r.soft[ok], counts[:, 0], counts[:, 1], counts[:, 2])
                p, y, s, v0, v1, v2 = (np.asarray(col).tolist() for col in varying)
                head = [repeat(x) for x in (r.objective, r.query, r.model)]
                tail = [repeat(x) for x in (r.samples, r.teacher, r.prompt_hash, r.temperature, now, r.run_id)]
                values = zip(p, *head, y, s, v0, v1, v2, *tail, strict=False)  # the repeats end with p
                con.executemany(f"{verb} INTO labels VALUES ({','.join('?' * 15)})", values)
                count += len(p)
        return count

    def record_failure(self, run_id, query: str, prompt_hash: str, pair_ids, kind: str, detail: str = "") -> None:
        with self._tx() as con:
            con.execute(
                "INSERT INTO failures (run_id, query, prompt_hash, pair_ids, kind, detail, created) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (run_id, query, prompt_hash, json.dumps([int(p) for p in pair_ids]), kind, detail, time.time()),
            )

    def labels(self, objective: str | None = None) -> list[dict]:
        """All labels joined with their pairs, as dicts with :data:`LABEL_COLUMNS` keys."""
        cols = ", ".join(f"p.{c}" if c in ("traj_a", "traj_b") else f"l.{c}" for c in LABEL_COLUMNS)
        sql = f"SELECT {cols} FROM labels l JOIN pairs p USING (pair_id)"
        args: tuple = ()
        if objective:
            sql, args = sql + " WHERE l.objective = ?", (objective,)
        rows = self._con.execute(sql + " ORDER BY l.pair_id, l.objective, l.query, l.model", args).fetchall()
        return [dict(zip(LABEL_COLUMNS, r, strict=True)) for r in rows]

    def preference_data(
        self, objectives: Sequence[str], query: str | None = None, model: str | None = None, human: bool = True
    ) -> PreferenceData:
        """Pairs with a label for at least one of ``objectives``, from teachers asked with ``query`` and ``model``
        (None: any) and, with ``human``, from people whatever the query (a person answers per objective, as
        momq and mosq ask). Of several labels for one pair and objective a person's wins, then the newest."""
        where, args = "1", []
        for col, val in (("query", query), ("model", model)):
            if val is not None:
                where, args = where + f" AND {col} = ?", [*args, val]
        sql = "SELECT pair_id, objective, label, soft, votes_0, votes_1, votes_2 FROM labels WHERE "
        if human:
            where, args = f"({where}) OR teacher = ?", [*args, HUMAN_TEACHER]
        else:
            where, args = f"({where}) AND teacher != ?", [*args, HUMAN_TEACHER]
        order = " ORDER BY teacher = ?, created"
        rows = self._con.execute(sql + where + order, [*args, HUMAN_TEACHER])
        rows = [r for r in rows if r[1] in objectives]
        pair_ids = np.array(sorted({r[0] for r in rows}), np.int64)
        k, pos = len(objectives), {p: i for i, p in enumerate(pair_ids.tolist())}
        label = np.full((len(pair_ids), k), np.nan)
        soft = np.full((len(pair_ids), k), np.nan)
        votes = np.zeros((len(pair_ids), k, 3), np.int64)
        col = {o: j for j, o in enumerate(objectives)}
        for p, o, y, s, *c in rows:
            label[pos[p], col[o]], soft[pos[p], col[o]], votes[pos[p], col[o]] = y, s, c
        batch = self.pair_batch(pair_ids)
        return PreferenceData(
            tuple(objectives), pair_ids, batch.traj_a, batch.traj_b, batch.a, batch.b, label, soft, votes, self.horizon
        )

    # --- runs --------------------------------------------------------------------------------------------

    def start_run(self, settings: dict) -> int:
        with self._tx() as con:
            cur = con.execute(
                "INSERT INTO runs (started, settings) VALUES (?, ?)", (time.time(), json.dumps(settings, default=str))
            )
            return int(cur.lastrowid)

    def finish_run(self, run_id: int, summary: dict) -> None:
        with self._tx() as con:
            con.execute(
                "UPDATE runs SET finished = ?, summary = ? WHERE run_id = ?",
                (time.time(), json.dumps(summary, default=str), run_id),
            )

    def counts(self) -> dict[str, int]:
        """Rows per table."""
        tables = ("trajectories", "pairs", "labels", "replies", "failures", "runs")
        return {t: self._con.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in tables}

    # --- inspection and human labels (mapl ui) -----------------------------------------------------------

    def pair_rows(self) -> list[dict]:
        """Every pair with its round, oldest first."""
        rows = self._con.execute("SELECT pair_id, traj_a, traj_b, round, created FROM pairs ORDER BY pair_id")
        return [dict(zip(("pair_id", "traj_a", "traj_b", "round", "created"), r, strict=True)) for r in rows]

    def has_pair(self, pair_id: int) -> bool:
        return self._con.execute("SELECT 1 FROM pairs WHERE pair_id = ?", (int(pair_id),)).fetchone() is not None

    def replies_for(self, prompt_hash: str) -> list[dict]:
        """Every cached reply to one prompt (all models and samples), as dicts."""
        keys = ("model", "sample", "text", "prompt_tokens", "completion_tokens", "finish_reason", "created")
        rows = self._con.execute(
            f"SELECT {', '.join(keys)} FROM replies WHERE prompt_hash = ? ORDER BY model, sample", (prompt_hash,)
        )
        return [dict(zip(keys, r, strict=True)) for r in rows]

    def prompt_pairs(self, prompt_hash: str) -> np.ndarray:
        """The pair ids labelled from one prompt (its batch), in pair-id order."""
        rows = self._con.execute(
            "SELECT DISTINCT pair_id FROM labels WHERE prompt_hash = ? ORDER BY pair_id", (prompt_hash,)
        )
        return np.array([r[0] for r in rows], np.int64)

    def add_human_label(self, pair_id: int, objective: str, answer: int, who: str) -> bool:
        """Store a person's answer (0, 1 or 2 = equal) for one pair and objective; returns whether it was written.

        The row is keyed under model ``human:WHO`` and query ``momq`` (one question per objective, so the MAPL
        loop reads it like any teacher's label). It replaces only this person's earlier answer, never a row of
        another teacher.
        """
        if answer not in (0, 1, 2):
            raise ConfigError(f"answer must be 0, 1 or 2, got {answer!r}")
        y = (0.0, 1.0, 0.5)[answer]
        votes = [int(answer == v) for v in range(3)]
        row = (int(pair_id), objective, HUMAN_QUERY, HUMAN_MODEL_PREFIX + who, y, y, *votes, 1, HUMAN_TEACHER,
               HUMAN_TEACHER, None, time.time(), None)  # fmt: skip
        with self._tx() as con:
            try:
                cur = con.execute(
                    f"INSERT INTO labels VALUES ({','.join('?' * 15)}) "
                    "ON CONFLICT (pair_id, objective, query, model) DO UPDATE SET label = excluded.label, "
                    "soft = excluded.soft, votes_0 = excluded.votes_0, votes_1 = excluded.votes_1, "
                    "votes_2 = excluded.votes_2, created = excluded.created WHERE labels.teacher = 'human'",
                    row,
                )
            except sqlite3.IntegrityError:
                raise ConfigError(f"pair {pair_id} is not in {self.path}") from None
            return cur.rowcount == 1

    def label_objectives(self) -> list[str]:
        """The objectives that have at least one label, sorted."""
        return [r[0] for r in self._con.execute("SELECT DISTINCT objective FROM labels ORDER BY objective")]

    def rounds(self) -> list[int]:
        """The rounds that drew pairs, sorted."""
        return [r[0] for r in self._con.execute("SELECT DISTINCT round FROM pairs ORDER BY round")]
