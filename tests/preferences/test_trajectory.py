import numpy as np
import pytest

from mapl.errors import ConfigError
from mapl.sim.features import downsample, interval_edges
from mapl.sim.state_record import empty_record
from mapl.trajectories.buffer import TrajectoryBuffer
from mapl.trajectories.recorder import TrajectoryRecorder


def record(num_envs: int, t: int, episode_step: np.ndarray, done=()) -> dict[str, np.ndarray]:
    """A state record whose base_height is the global step t and commands[:, 0] the env index."""
    rec = empty_record(num_envs)
    rec["base_height"][:] = t
    rec["commands"][:, 0] = np.arange(num_envs)
    rec["action_change"][:] = 1.0
    rec["stumble"][:] = t % 2
    rec["episode_step"][:] = episode_step
    rec["done"][list(done)] = 1
    return rec


def run(recorder, num_envs, steps, dones: dict[int, list[int]]):
    episode_step = np.zeros(num_envs, np.int32)
    for t in range(steps):
        episode_step += 1
        recorder.add(record(num_envs, t, episode_step, dones.get(t, [])))
        episode_step[dones.get(t, [])] = 0


def test_windows_are_consecutive_and_never_span_a_reset():
    buf = TrajectoryBuffer(1000)
    rec = TrajectoryRecorder(3, buf, horizon=12, states=6)
    # env 0 ends episodes at steps 24 (25 steps long) and 30 (6 steps: too short); env 1 never; env 2 at 5
    run(rec, 3, 50, {24: [0], 30: [0], 5: [2]})
    got = buf.all()
    steps = got.steps["base_height"]
    assert np.all(np.diff(steps, axis=1) == 1)  # consecutive steps, oldest first
    env = got.meta["env"]
    # env 1: 4 full windows (48 steps); env 2: steps 6..49 -> 3 windows; env 0: 12, 24, tail 13..24, then 31..42
    assert sorted(np.bincount(env).tolist()) == [3, 4, 4]
    env0 = got.take(np.flatnonzero(env == 0))
    ranges = sorted((int(s[0]), int(s[-1])) for s in env0.steps["base_height"])
    assert ranges == [(0, 11), (12, 23), (13, 24), (31, 42)]
    windows = zip(env0.steps["base_height"], env0.meta["terminal"], strict=True)
    terminal = {(int(s[0]), int(s[-1])): int(m) for s, m in windows}
    assert terminal[(13, 24)] == 1 and terminal[(0, 11)] == 0
    # no window crosses a done: the only done row allowed is the last one
    assert rec.emitted == len(buf)


def test_terminal_windows_can_be_switched_off():
    buf = TrajectoryBuffer(100)
    rec = TrajectoryRecorder(1, buf, horizon=12, states=6, terminal_windows=False)
    run(rec, 1, 30, {24: [0]})
    assert len(buf) == 2


def test_short_falls_are_kept_padded_with_their_terminal_state():
    buf = TrajectoryBuffer(100)
    rec = TrajectoryRecorder(3, buf, horizon=12, states=6, short_falls=True)
    # env 0 falls after 8 steps (kept), env 1 after 4 (< M states: dropped), env 2 times out after 8 (dropped)
    episode_step = np.zeros(3, np.int32)
    for t in range(8):
        episode_step += 1
        r = record(3, t, episode_step, done=[0, 2] if t == 7 else [1] if t == 3 else [])
        if t == 7:
            r["time_out"][2] = 1
        rec.add(r)
        episode_step[r["done"].astype(bool)] = 0
    got = buf.all()
    assert got.meta["env"].tolist() == [0]
    heights = got.steps["base_height"][0]
    assert heights.tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 7, 7, 7, 7]  # the fall, then its terminal state
    assert got.meta["terminal"][0] == 1 and got.meta["start_step"][0] == 1
    assert got.features["base_height"][0, :, 0].tolist() == [1, 3, 5, 7, 7, 7]
    plain = TrajectoryBuffer(100)
    run(TrajectoryRecorder(1, plain, horizon=12, states=6), 1, 8, {7: [0]})
    assert len(plain) == 0  # the default drops it, as before


def test_downsampling_samples_interval_ends_and_sums_events():
    buf = TrajectoryBuffer(10)
    rec = TrajectoryRecorder(2, buf, horizon=60, states=6)
    run(rec, 2, 60, {})
    got = buf.all()
    assert got.features["base_height"].shape == (2, 6, 1)
    assert got.features["base_height"][0, :, 0].tolist() == [9, 19, 29, 39, 49, 59]
    assert got.features["action_change"][0, :, 0].tolist() == [10] * 6  # 10 steps per interval
    assert got.features["stumble"][0, :, 0].tolist() == [5] * 6
    assert got.features["commands"][1, 0].tolist() == [1, 0, 0]
    expected = {"lin_vel_xy": 2, "yaw_rate": 1, "commands": 3, "foot_contacts": 4, "base_height": 1,
                "lin_vel_z": 1, "roll_pitch_rate": 2, "action_change": 1, "stumble": 1}  # fmt: skip
    for name, width in expected.items():
        assert got.features[name].shape[1:] == (6, width), name


def test_uneven_intervals_cover_every_step():
    edges = interval_edges(25, 6)
    assert edges[0] == 0 and edges[-1] == 25 and np.all(np.diff(edges) >= 4)
    steps = {name: np.ones((1, 25, *shape)) for name, shape in (("base_lin_vel", (3,)), ("base_ang_vel", (3,)),
             ("commands", (3,)), ("foot_contacts", (4,)), ("base_height", ()), ("roll", ()), ("pitch", ()),
             ("action_change", ()), ("stumble", ()), ("collision", ()))}  # fmt: skip
    assert downsample(steps, 6)["action_change"].sum() == 25


def test_recorder_rejects_a_malformed_record():
    rec = TrajectoryRecorder(2, TrajectoryBuffer(10), horizon=12)
    bad = empty_record(3)
    with pytest.raises(ValueError, match="shape"):
        rec.add(bad)
    del bad["stumble"]
    with pytest.raises(ValueError, match="stumble"):
        TrajectoryRecorder(3, TrajectoryBuffer(10), horizon=12).add(bad)


def test_buffer_is_a_bounded_fifo_with_stable_ids():
    buf = TrajectoryBuffer(5)
    rec = TrajectoryRecorder(1, buf, horizon=6, states=6)
    run(rec, 1, 48, {})  # 8 trajectories
    assert len(buf) == 5 and buf.ids.tolist() == [3, 4, 5, 6, 7]
    first = buf.get(np.array([3])).steps["base_height"][0]
    assert first.tolist() == list(range(18, 24))
    with pytest.raises(KeyError):
        buf.get(np.array([2]))


def test_pairs_are_distinct_and_held():
    buf = TrajectoryBuffer(50)
    run(TrajectoryRecorder(4, buf, horizon=6), 4, 60, {})
    pairs = buf.sample_pairs(2000, np.random.default_rng(0))
    assert pairs.shape == (2000, 2)
    assert np.all(pairs[:, 0] != pairs[:, 1])
    assert set(pairs.ravel()) <= set(buf.ids.tolist())
    assert len(set(pairs.ravel())) == len(buf)  # every trajectory gets drawn


def test_save_and_load_round_trip(tmp_path):
    buf = TrajectoryBuffer(20)
    run(TrajectoryRecorder(3, buf, horizon=12), 3, 100, {40: [1]})
    path = tmp_path / "t.npz"
    buf.save(path)
    back = TrajectoryBuffer.load(path)
    a, b = buf.all(), back.all()
    assert back.next_id == buf.next_id and np.array_equal(a.ids, b.ids)
    for group in ("features", "meta", "steps"):
        for k, v in getattr(a, group).items():
            assert np.array_equal(v, getattr(b, group)[k]), (group, k)


def test_load_rejects_other_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        TrajectoryBuffer.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_text("hello")
    with pytest.raises(ConfigError, match="not a mapl trajectory file"):
        TrajectoryBuffer.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ConfigError, match="not a mapl trajectory file"):
        TrajectoryBuffer.load(tmp_path / "other.npz")


def test_a_failed_save_names_the_file_and_leaves_no_temporary_file(tmp_path):
    buf = TrajectoryBuffer(20)
    run(TrajectoryRecorder(3, buf, horizon=12), 3, 40, {})
    (tmp_path / "taken.npz").mkdir()
    with pytest.raises(ConfigError, match="cannot write trajectory file .*taken.npz"):
        buf.save(tmp_path / "taken.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken.npz"]


def test_recording_is_vectorised_across_envs():
    import time

    n, buf = 4096, TrajectoryBuffer(100_000)
    rec = TrajectoryRecorder(n, buf, horizon=60)
    records = [record(n, t, np.full(n, t + 1)) for t in range(60)]
    start = time.perf_counter()
    for r in records:
        rec.add(r)
    elapsed = time.perf_counter() - start
    assert len(buf) == n
    assert elapsed < 5.0, f"{elapsed:.2f} s for 60 steps of {n} envs"
