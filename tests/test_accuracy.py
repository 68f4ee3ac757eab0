"""``mapl accuracy`` (paper Table II): the expert split, the agreement count, window alignment and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mapl.cli import main
from mapl.dev.loopback import LoopbackLLM
from mapl.eval import ranking
from mapl.sim.features import FEATURES
from mapl.sim.state_record import empty_record
from mapl.store.label_store import LabelStore
from mapl.teachers.labeler import LabelSettings
from mapl.teachers.rule_teacher import RuleTeacher
from mapl.trajectories.buffer import TrajectoryBuffer
from mapl.trajectories.recorder import META_FIELDS, TrajectoryBatch

EXACT = ["--rule-error-rate", "all=0", "--rule-sample-flip-rate", "0"]
SMALL = ["--pairs", "20", "--num-envs", "40", "--no-progress"]

# Per-trajectory expert term sums of 4 pairs, (pairs, 2): column 0 is trajectory 0.
TERM_SUMS = {
    "tracking_lin_vel": np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),  # velocity: 0, 0, 0, 1
    "tracking_ang_vel": np.zeros((4, 2)),
    "feet_air_time": np.zeros((4, 2)),
    "lin_vel_z": np.array([[-0.1, -0.2], [-0.5, -0.1], [-0.5, -0.1], [-0.2, -0.2]]),  # stability: 0, 1, 1, tie
    "ang_vel_xy": np.zeros((4, 2)),
    "action_rate": np.tile([-0.1, -0.3], (4, 1)),  # smoothness: trajectory 0 in every pair
    "torques": np.zeros((4, 2)),
    "dof_acc": np.zeros((4, 2)),
    "collision": np.zeros((4, 2)),
    "dof_pos_limits": np.zeros((4, 2)),
}  # overall (r0 - r1): 1.3, 0.8, 0.8, -0.8 -> 0, 0, 0, 1


def test_expert_split_and_preference():
    parts = ranking.expert_parts(TERM_SUMS)
    assert set(parts) == {"velocity", "stability", "smoothness", "overall"}
    np.testing.assert_allclose(parts["overall"][:, 0] - parts["overall"][:, 1], [1.3, 0.8, 0.8, -0.8])
    np.testing.assert_allclose(parts["stability"][:, 0], [-0.1, -0.5, -0.5, -0.2])
    pref = {k: ranking.expert_preference(v[:, 0], v[:, 1]).tolist() for k, v in parts.items()}
    assert pref == {
        "velocity": [0, 0, 0, 1],
        "stability": [0, 1, 1, 0.5],
        "smoothness": [0, 0, 0, 0],
        "overall": [0, 0, 0, 1],
    }
    assert ranking.expert_preference([1.0, 1.0], [1.05, 1.2], tolerance=0.1).tolist() == [0.5, 1.0]
    # the decomposition is complete: every term in exactly one part
    assert sorted(t for terms in ranking.EXPERT_SPLIT.values() for t in terms) == sorted(TERM_SUMS)
    with pytest.raises(ValueError, match="belong to no objective"):
        ranking.expert_parts({**TERM_SUMS, "base_height": np.zeros((4, 2))})
    moved = ranking.reassign(ranking.EXPERT_SPLIT, {"collision": "stability"})
    assert "collision" in moved["stability"] and "collision" not in moved["smoothness"]


def test_agreement_counts_ties_and_failures():
    expert = np.array([0.0, 1.0, 0.5, 0.5, 1.0, 0.0])
    labels = np.array([0.0, 0.5, 0.5, 1.0, np.nan, 1.0])  # right, equal vs side, equal on a tie, side on a tie
    got = ranking.agreement(labels, expert)
    assert got == {"accuracy": 2 / 5, "agree": 2, "labeled": 5, "failed": 1, "equal_answers": 2, "expert_ties": 2}
    assert ranking.agreement(np.full(3, np.nan), expert[:3])["accuracy"] is None


def hand_built_pairs() -> TrajectoryBatch:
    """4 pairs where trajectory 0 is better on every objective by the rule teacher's scores."""
    n, m = 8, 6
    feats = {name: np.zeros((n, m, f.width), np.float32) for name, f in FEATURES.items()}
    good = np.arange(n) % 2 == 0  # trajectories 0, 2, 4, 6 are trajectory 0 of pairs 0-3
    feats["commands"][:, :, 0] = 0.5
    feats["lin_vel_xy"][good, :, 0] = 0.5  # tracks the command; the others stand still
    feats["base_height"][:] = np.where(good, 0.34, 0.25)[:, None, None]
    feats["action_change"][:] = np.where(good, 1.0, 10.0)[:, None, None]
    meta = {k: np.zeros(n, d) for k, d in META_FIELDS.items()}
    return TrajectoryBatch(np.arange(n, dtype=np.int64), feats, meta, 60)


def test_labels_of_an_exact_rule_teacher_scored_against_known_expert_sums(tmp_path):
    teacher = RuleTeacher(error_rates={"all": 0.0}, sample_flip_rate=0.0)
    parts = ranking.expert_parts(TERM_SUMS)
    parts0, parts1 = {k: v[:, 0] for k, v in parts.items()}, {k: v[:, 1] for k, v in parts.items()}
    with LabelStore.open(tmp_path / "labels.sqlite") as store:
        store.add_trajectories(hand_built_pairs())
        pair_ids = store.add_pairs(np.arange(0, 8, 2), np.arange(1, 8, 2))
        results = {}
        for name, strategy in ranking.STRATEGIES.items():
            labels, summary = ranking.label_strategy(store, teacher, strategy, pair_ids, LabelSettings(votes=3))
            assert all((y == 0).all() for y in labels.values()), (name, labels)  # trajectory 0 every time
            results[name] = ranking.score_strategy(strategy, labels, parts0, parts1)
    acc = {(s, c): cell["accuracy"] for s, row in results.items() for c, cell in row.items()}
    want = {"velocity": 3 / 4, "stability": 1 / 4, "smoothness": 1.0}
    assert acc == {
        ("sosq", "overall"): 3 / 4,
        ("lapp", "overall"): 3 / 4,
        **{(s, c): v for s in ("momq", "mosq") for c, v in want.items()},
    }
    assert results["momq"]["stability"]["expert_ties"] == 1
    assert results["momq"]["velocity"]["paper"] == 0.88 and results["sosq"]["overall"]["paper"] == 0.63
    lines = ranking.format_table(results)
    assert lines[1].split() == ["SOSQ", "75%", "(63%)", "x", "x", "x"]


class FakeEnv:
    """Two envs; term ``a`` is the step number, ``b`` the env index. Env 1 ends episodes at steps 9 and 13."""

    def __init__(self) -> None:
        self.num_envs, self.t = 2, 0
        self.state_record = empty_record(2)
        self.reward_fn = type("R", (), {"last_terms": {}})()
        self.episode = np.zeros(2, np.int64)

    def step(self) -> None:
        self.t += 1
        self.episode += 1
        done = np.array([False, self.t in (9, 13)])
        self.reward_fn.last_terms = {"a": np.full(2, float(self.t)), "b": np.array([0.0, 1.0])}
        self.state_record["episode_step"][:] = self.episode
        self.state_record["done"][:] = done
        self.episode[done] = 0


def test_expert_sums_cover_exactly_the_recorded_windows():
    env = FakeEnv()
    windows = ranking.ExpertWindows(2, ("a", "b"), TrajectoryBuffer(100), horizon=6, states=3)
    for _ in range(20):
        env.step()
        windows(env)
    envs = windows.buffer.all().meta["env"].tolist()
    # env 0: steps 1-6, 7-12, 13-18; env 1: 1-6, its terminal window 4-9, then 10-13 is cut by a reset, 14-19
    assert list(zip(envs, windows.sums[:, 0].tolist(), strict=True)) == [
        (0, 21.0),
        (1, 21.0),
        (1, 39.0),
        (0, 57.0),
        (0, 93.0),
        (1, 99.0),
    ]
    np.testing.assert_array_equal(windows.sums[:, 1], 6.0 * np.array(envs))
    np.testing.assert_array_equal(windows.ids, windows.buffer.ids)


def read(out):
    return json.loads((out / "accuracy.json").read_text())


def test_cli_end_to_end_with_the_exact_rule_teacher(tmp_path, capsys):
    out = tmp_path / "acc"
    assert main(["accuracy", *SMALL, *EXACT, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Ranking accuracy" in text and "not an LLM" in text and "MOMQ (MAPL)" in text
    result = read(out)
    assert result["pairs"] == 20 and result["teacher"] == "rule-teacher"
    assert result["rollout"]["trajectories"] >= 40 and result["rollout"]["policy"].startswith("a fresh RSL-RL")
    cells = {(s, c): cell for s, row in result["results"].items() for c, cell in row.items()}
    assert set(cells) == set(ranking.PAPER_ACCURACY)
    for cell in cells.values():
        assert 0.0 <= cell["accuracy"] <= 1.0 and cell["labeled"] == 20 and cell["failed"] == 0
    for objective in ranking.OBJECTIVES:  # no mistakes: one prompt or three give the same labels
        assert cells["momq", objective]["agree"] == cells["mosq", objective]["agree"]
    with np.load(out / "rollout.npz") as f:
        assert f["sums"].shape == (20, 2, 10) and f["traj"].shape == (20, 2)


def test_llm_replies_are_cached_so_a_rerun_asks_nothing(tmp_path, capsys):
    out = tmp_path / "acc"
    with LoopbackLLM() as server:
        args = ["accuracy", *SMALL, "--strategies", "momq,sosq", "--llm-base-url", server.base_url, "--out", str(out)]
        assert main(args) == 0
        asked = server.counts["requests"]
        assert asked == 4 * 3  # one batch of 20 pairs x (3 momq prompts + 1 sosq prompt) x K = 3
        first = read(out)
        assert main(args) == 0
        assert server.counts["requests"] == asked  # everything came from the store
    second = read(out)
    assert second["requests"] == 0 and second["cache_hits"] == asked and second["rollout"]["reused"]
    assert second["results"] == first["results"] and first["teacher_kind"] == "llm"
    assert "LLM gpt-5-mini at http://127.0.0.1" in capsys.readouterr().out


def test_expert_windows_read_a_torch_env_as_they_read_a_numpy_one():
    from mapl.sim.locomotion import make_vec_env

    sums = {}
    for arrays in ("numpy", "torch"):
        env = make_vec_env("plane", 4, seed=0, arrays=arrays, **{"physics.num_threads": 1})
        batch, sums[arrays], terms = ranking.roll_out(env, lambda obs: torch.zeros(4, 12), wanted=4, horizon=10,
                                                      states=5)  # fmt: skip
        env.close()
        assert len(batch) >= 4 and sums[arrays].shape[1] == len(terms)
    np.testing.assert_allclose(sums["torch"], sums["numpy"], rtol=1e-9, atol=1e-12)
