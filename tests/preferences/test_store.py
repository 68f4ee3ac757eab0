import sqlite3

import numpy as np
import pytest

from mapl.errors import ConfigError
from mapl.store.label_store import APPLICATION_ID, LabelRows, LabelStore
from mapl.teachers.teacher import Reply

from .helpers import batch, filled_store


def test_a_new_store_is_wal_with_the_application_id(tmp_path):
    path = tmp_path / "labels.sqlite"
    LabelStore.open(path).close()
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_trajectories_and_pairs_round_trip(store):
    traj = batch(30, seed=4)
    assert store.add_trajectories(traj, "x") == 30
    assert store.add_trajectories(traj, "x") == 0  # idempotent
    pair_ids = store.add_pairs(np.array([0, 5, 7]), np.array([1, 6, 29]))
    assert pair_ids.tolist() == [0, 1, 2]
    pb = store.pair_batch(np.array([2, 0]))
    assert pb.traj_a.tolist() == [7, 0] and pb.traj_b.tolist() == [29, 1]
    for name, values in traj.features.items():
        np.testing.assert_array_equal(pb.a[name], values[[7, 0]])
    assert pb.horizon == 60 and pb.states == 6


def test_conflicting_ids_and_unknown_trajectories_are_refused(store):
    store.add_trajectories(batch(5, seed=0))
    with pytest.raises(ConfigError, match="other data"):
        store.add_trajectories(batch(5, seed=1))
    with pytest.raises(ConfigError, match="already in the store"):
        store.add_pairs(np.array([0]), np.array([99]))


def test_reply_cache(store):
    assert store.get_reply("m", "h", 0) is None
    store.put_reply("m", "h", 0, Reply("[0]", 10, 2, "stop"))
    assert store.get_reply("m", "h", 0) == Reply("[0]", 10, 2, "stop")
    assert store.get_reply("m", "h", 1) is None and store.get_reply("other", "h", 0) is None


def rows(pair_ids, label, objective="velocity"):
    n = len(pair_ids)
    counts = np.tile([3, 0, 0], (n, 1))
    return LabelRows(pair_ids, objective, "momq", "m", np.asarray(label, float), np.asarray(label, float), counts,
                     3, "rule", "hash", None)  # fmt: skip


def test_labels_keep_the_first_unless_overwritten(store):
    pair_ids = filled_store(store, n_pairs=4)
    assert store.write_labels([rows(pair_ids, [0, 1, 0.5, np.nan])]) == 3  # no vote, no label
    assert store.labeled(pair_ids, "velocity", "momq", "m").tolist() == [True, True, True, False]
    store.write_labels([rows(pair_ids, [1, 1, 1, 1])])
    assert [r["label"] for r in store.labels()] == [0.0, 1.0, 0.5, 1.0]  # only the missing one is added
    store.write_labels([rows(pair_ids, [1, 1, 1, 1])], overwrite=True)
    assert [r["label"] for r in store.labels()] == [1.0] * 4
    row = store.labels()[0]
    assert {"traj_a", "traj_b", "prompt_hash", "teacher", "votes_0", "created"} <= set(row)


def test_writes_in_a_batch_commit_together_and_a_failed_one_leaves_the_others(store):
    pair_ids = filled_store(store, n_pairs=4)
    with store.batch():
        store.write_labels([rows(pair_ids[:2], [0, 1])])
        with pytest.raises(sqlite3.IntegrityError):  # a pair the store does not hold: that write is undone
            store.write_labels([rows(np.array([pair_ids[2], 999]), [1, 1])])
        store.write_labels([rows(pair_ids[3:], [0.5])])
        reader = LabelStore.open(store.path)
        assert reader.labels() == []  # another reader sees nothing before the commit
        reader.close()
    assert [(r["pair_id"], r["label"]) for r in store.labels()] == [(0, 0.0), (1, 1.0), (3, 0.5)]
    with pytest.raises(RuntimeError), store.batch():
        store.write_labels([rows(pair_ids[2:3], [1])])
        raise RuntimeError("the run stops inside the batch")
    assert len(store.labels()) == 3  # the whole batch rolled back


def test_preference_data_lines_up_objectives(store):
    pair_ids = filled_store(store, n_pairs=3)
    store.write_labels([rows(pair_ids[:2], [0, 1]), rows(pair_ids[1:], [0.5, 0.5], "stability")])
    data = store.preference_data(["velocity", "stability"])
    assert data.pair_ids.tolist() == pair_ids.tolist()
    assert np.array_equal(data.label, np.array([[0, np.nan], [1, 0.5], [np.nan, 0.5]]), equal_nan=True)
    assert data.a["lin_vel_xy"].shape == (3, 6, 2) and data.votes.shape == (3, 2, 3)


def test_foreign_and_damaged_files_get_clear_errors(tmp_path):
    text = tmp_path / "notes.sqlite"
    text.write_text("just some text, not a database")
    with pytest.raises(ConfigError, match="not an SQLite database"):
        LabelStore.open(text)
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    with pytest.raises(ConfigError, match="another application"):
        LabelStore.open(other)
    good = tmp_path / "good.sqlite"
    with LabelStore.open(good) as s:
        filled_store(s)
    data = bytearray(good.read_bytes())
    data[100:4000] = b"\xff" * 3900  # smash the first page's b-tree header
    broken = tmp_path / "broken.sqlite"
    broken.write_bytes(bytes(data))
    with pytest.raises(ConfigError, match="damaged|not a mapl"):
        LabelStore.open(broken)
    newer = tmp_path / "newer.sqlite"
    LabelStore.open(newer).close()
    con = sqlite3.connect(newer)
    con.execute("PRAGMA user_version = 99")
    con.close()
    with pytest.raises(ConfigError, match="newer mapl"):
        LabelStore.open(newer)
    with pytest.raises(ConfigError, match="folder"):
        LabelStore.open(tmp_path)
