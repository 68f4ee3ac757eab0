"""The MAPL loop end to end on tiny settings: scheduling, run folder, kill -9 and resume."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import Future

import pytest
import torch

from mapl.cli import main
from mapl.errors import MaplError
from mapl.methods import mapl as mapl_loop
from mapl.methods.mapl import MaplLoop
from mapl.rewards.learned import LearnedReward
from mapl.sim.features import STATE_DIM
from mapl.store.label_store import LabelStore
from mapl.teachers.labeler import Labeler
from mapl.trajectories.buffer import TrajectoryBuffer

from .tiny_runs import TINY_PPO

TINY = [
    *TINY_PPO,
    "--method",
    "mapl",
    "--seed",
    "3",
    "--set",
    "mapl.initial_trajectories=64",
    "--set",
    "mapl.initial_pairs=40",
    "--set",
    "mapl.pairs_per_update=20",
    "--set",
    "mapl.buffer_size=200",
    "--set",
    "mapl.horizon=12",
    "--set",
    "mapl.scorer_train.epochs=2",
    "--set",
    "mapl.scorer={embed_dim: 16, num_heads: 2, ff_dim: 32}",
    "--update-every",
    "2",
]


def logged_iterations(run):
    with (run / "metrics.csv").open() as fh:
        return [int(r["iteration"]) for r in csv.DictReader(fh)]


def label_count(run):
    with LabelStore.open(run / "labels.sqlite") as store:
        return store.counts()


def test_mapl_run_schedules_scorer_updates_and_resumes(tmp_path):
    run = tmp_path / "mapl"
    assert main(["train", "--iterations", "3", "--out", str(run), *TINY]) == 0
    state = json.loads((run / "mapl_state.json").read_text())
    # initial round 0, then one update after iteration 1 (every 2 iterations): iterations 0, 1 | 2
    assert state == {"round": 1, "round_done": True, "iteration": 1, "last_update_iteration": 1}
    assert logged_iterations(run) == [0, 1, 2]
    for name in ("config.yaml", "labels.sqlite", "trajectories.npz", "checkpoints/scorer.pt", "checkpoints/latest.pt"):
        assert (run / name).is_file(), name
    counts = label_count(run)
    assert counts["pairs"] == 40 + 20

    assert main(["train", "--resume", "--iterations", "3", "--out", str(run), "--no-progress"]) == 0
    assert logged_iterations(run) == [0, 1, 2, 3, 4, 5]  # learn() called again: no duplicate numbers
    state = json.loads((run / "mapl_state.json").read_text())
    # an update after iteration 3; the one due after 5, the last, waits for the next resume
    assert state["round"] == 2 and state["last_update_iteration"] == 3
    assert label_count(run)["pairs"] == 40 + 20 + 20
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    state = json.loads((run / "mapl_state.json").read_text())
    assert state["round"] == 3 and state["last_update_iteration"] == 5 and logged_iterations(run)[-1] == 6
    assert label_count(run)["pairs"] == 40 + 20 + 20 + 20
    cfg = (run / "config.yaml").read_text()
    assert "teacher" in cfg and "api_key" not in cfg.lower()
    rounds = [json.loads(line) for line in (run / "rounds.jsonl").read_text().splitlines()]
    assert [r["round"] for r in rounds] == [0, 1, 2, 3] and "swap_sigma_corr" not in rounds[0]
    assert all(-1 <= r["swap_sigma_corr"] <= 1 and r["swap_sigma_change"] >= 0 for r in rounds[1:])
    with (run / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert all(float(r["explained_variance"]) <= 1 and float(r["value_loss"]) >= 0 for r in rows)


def metrics_without_wall_clock(run):
    with (run / "metrics.csv").open() as fh:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(fh)]


def test_the_same_seed_gives_the_same_run_to_the_last_digit(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for run in (a, b):
        assert main(["train", "--iterations", "3", "--out", str(run), *TINY]) == 0
    assert metrics_without_wall_clock(a) == metrics_without_wall_clock(b)
    saved = (("latest.pt", "actor_state_dict"), ("latest.pt", "critic_state_dict"), ("scorer.pt", "state_dict"))
    for name, key in saved:
        first, second = (torch.load(run / "checkpoints" / name, weights_only=True)[key] for run in (a, b))
        assert first.keys() == second.keys() and all(torch.equal(first[k], second[k]) for k in first), key


def test_a_privileged_critic_run_trains_resumes_and_evaluates_on_a_bare_env(tmp_path):
    run = tmp_path / "priv"
    flags = [*TINY, "--set", "mapl.privileged_critic=true", "--reward-mode", "potential"]
    assert main(["train", "--iterations", "2", "--out", str(run), *flags]) == 0
    assert "value_baseline: potential" in (run / "config.yaml").read_text()
    assert "PotentialBaselineCritic" in (run / "config.yaml").read_text()
    ckpt = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    actor_in = next(v for v in ckpt["actor_state_dict"].values() if v.ndim == 2).shape[1]
    critic_in = next(v for v in ckpt["critic_state_dict"].values() if v.ndim == 2).shape[1]
    assert critic_in == actor_in + STATE_DIM + 3 + 2  # scorer inputs, three heads, sigma, reset flag
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert logged_iterations(run) == [0, 1, 2]
    out = tmp_path / "eval.json"
    assert main(["eval", str(run), "--num-envs", "2", "--steps", "20", "--commands", "0.5",
                 "--posture-envs", "0", "--out", str(out)]) == 0  # fmt: skip
    assert json.loads(out.read_text())["velocity_error"]


def test_a_reward_floor_run_earns_no_negative_reward_and_resumes_with_the_same_floor(tmp_path):
    run = tmp_path / "floor"
    flags = [*TINY, "--reward-mode", "score", "--set", "mapl.reward_floor=0.2"]
    assert main(["train", "--iterations", "3", "--out", str(run), *flags]) == 0
    with (run / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert all(float(r["reward_mean"]) >= 0 for r in rows) and any(float(r["reward_mean"]) > 0 for r in rows)
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    with (run / "metrics.csv").open() as fh:
        assert float(list(csv.DictReader(fh))[-1]["reward_mean"]) >= 0  # the floor is set again on resume


def test_a_fall_quantile_run_sets_the_fall_potential_from_its_buffer_and_again_on_resume(tmp_path, monkeypatch):
    from mapl.rewards.learned import LearnedReward

    levels = []
    original = LearnedReward.set_fall_potential

    def record(self, states, quantile):
        original(self, states, quantile)
        levels.append((len(states), self.fall_potential))

    monkeypatch.setattr(LearnedReward, "set_fall_potential", record)
    run = tmp_path / "fall"
    assert main(["train", "--iterations", "2", "--out", str(run), *TINY, "--set", "mapl.fall_quantile=0.1"]) == 0
    assert levels and all(n > 0 and level < 0 for n, level in levels)  # below the buffer's mean sigma (0)
    assert "fall_quantile: 0.1" in (run / "config.yaml").read_text()
    count = len(levels)
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert len(levels) > count and levels[-1][1] < 0
    levels.clear()
    later = [*TINY, "--set", "mapl.fall_quantile=0.1", "--set", "mapl.fall_quantile_from=2"]
    assert main(["train", "--iterations", "3", "--out", str(tmp_path / "later"), *later]) == 0
    assert [level < 0 for _, level in levels] == [False, True]  # 0 at the first install, the quantile after 2
    levels.clear()
    resumed = tmp_path / "resumed"
    later = [*TINY, "--set", "mapl.fall_quantile=0.1", "--set", "mapl.fall_quantile_from=1"]
    assert main(["train", "--iterations", "1", "--out", str(resumed), *later]) == 0
    assert main(["train", "--resume", "--iterations", "2", "--out", str(resumed), "--no-progress"]) == 0
    assert [level < 0 for _, level in levels] == [False, False, True]  # a resume keeps the installed scorer's 0


def test_a_run_with_prompt_inputs_saves_and_reloads_a_scorer_whose_heads_read_their_own_features(tmp_path, capsys):
    from mapl.methods.mapl import load_scorer

    run = tmp_path / "prompt-inputs"
    assert main(["train", "--iterations", "2", "--out", str(run), *TINY, "--set", "mapl.scorer_inputs=prompt"]) == 0
    scorer = load_scorer(run / "checkpoints" / "scorer.pt")
    widths = [len(cols) for cols in scorer.cfg.head_inputs]
    assert len(widths) == 3 and all(0 < w < STATE_DIM for w in widths)
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert "scorer_inputs: prompt" in (run / "config.yaml").read_text()
    capsys.readouterr()
    bad = ["train", "--iterations", "1", "--out", str(tmp_path / "bad"), *TINY, "--set", "mapl.scorer_inputs=some"]
    assert main(bad) != 0
    assert "scorer_inputs must be 'all' or 'prompt'" in capsys.readouterr().err


def test_raw_heads_an_offset_and_a_blended_swap_reach_the_reward_ppo_sees(tmp_path):
    run = tmp_path / "variants"
    flags = [*TINY, "--reward-mode", "potential", "--set", "mapl.reward_offset=10", "--set", "mapl.swap_blend=1",
             "--set", "mapl.normalise_heads=false"]  # fmt: skip
    assert main(["train", "--iterations", "3", "--out", str(run), *flags]) == 0  # a blended swap after iteration 1
    with (run / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 and all(float(r["reward_mean"]) > 5 for r in rows)  # the offset dwarfs sigma's steps
    cfg = (run / "config.yaml").read_text()
    assert "swap_blend: 1" in cfg and "normalise_heads: false" in cfg


def test_fine_tune_rounds_go_on_from_the_last_scorer_for_their_own_epochs_also_after_a_resume(tmp_path):
    run = tmp_path / "finetune"
    flags = [*TINY, "--set", "mapl.scorer_update=finetune", "--set", "mapl.finetune_epochs=1"]
    assert main(["train", "--iterations", "3", "--out", str(run), *flags]) == 0
    first = torch.load(run / "checkpoints" / "scorer.pt", weights_only=True)["state_dict"]
    assert main(["train", "--resume", "--iterations", "2", "--out", str(run), "--no-progress"]) == 0
    rounds = [json.loads(line) for line in (run / "rounds.jsonl").read_text().splitlines()]
    assert [(r["epochs"], r["fine_tuned"]) for r in rounds] == [(2, False), (1, True), (1, True)]
    last = torch.load(run / "checkpoints" / "scorer.pt", weights_only=True)["state_dict"]
    assert torch.equal(first["feature_mean"], last["feature_mean"])  # the scale round 0 was trained on
    assert not torch.equal(first["embed.weight"], last["embed.weight"])


def test_a_round_in_place_trains_on_as_many_threads_as_the_run_has_and_one_beside_ppo_on_one(tmp_path):
    for threads, lag, expected in ((2, 0, [2, 2]), (1, 0, [1, 1]), (2, 1, [2, 1])):
        run = tmp_path / f"threads-{threads}-lag-{lag}"
        flags = ["--threads", str(threads), "--set", f"mapl.round_lag={lag}", "--set", "mapl.scorer_train.threads=0"]
        flags += ["--out", str(run)]
        assert main(["train", "--iterations", "4", *flags, *TINY]) == 0
        rounds = [json.loads(line) for line in (run / "rounds.jsonl").read_text().splitlines()]
        assert [r["threads"] for r in rounds][:2] == expected, rounds


def test_a_run_that_stops_saves_the_buffer_it_ends_with_so_a_resumed_round_samples_the_newest(tmp_path, monkeypatch):
    ended, saves = {}, []
    close, save = MaplLoop.close, TrajectoryBuffer.save
    monkeypatch.setattr(MaplLoop, "close", lambda self: ended.update(next_id=self.buffer.next_id) or close(self))
    monkeypatch.setattr(TrajectoryBuffer, "save", lambda self, path: saves.append(self.next_id) or save(self, path))
    monkeypatch.setattr(mapl_loop, "BUFFER_SAVE_EVERY", 2)
    run = tmp_path / "stops"
    assert main(["train", "--iterations", "3", "--out", str(run), *TINY]) == 0  # its round after 2 waits
    saved = TrajectoryBuffer.load(run / "trajectories.npz")
    assert saved.next_id == ended["next_id"]  # not the buffer of round 0's start
    with LabelStore.open(run / "labels.sqlite") as store:
        assert saved.next_id > int(store.trajectory_ids().max()) + 1
    assert len(saves) == 4 and saves == sorted(saves)  # round 0's start, after 2 iterations, round 1's start, on exit


def test_with_a_round_lag_ppo_goes_on_with_the_last_scorer_until_the_lag_is_over(tmp_path, monkeypatch):
    swaps = []
    swap = LearnedReward.swap_scorer
    monkeypatch.setattr(LearnedReward, "swap_scorer", lambda self, *a: swaps.append(1) or swap(self, *a))
    run = tmp_path / "lag"
    flags = [*TINY, "--set", "mapl.scorer_update=finetune", "--set", "mapl.finetune_epochs=1",
             "--set", "mapl.round_lag=1"]  # fmt: skip
    assert main(["train", "--iterations", "5", "--out", str(run), *flags]) == 0
    rounds = [json.loads(line) for line in (run / "rounds.jsonl").read_text().splitlines()]
    # rounds after 2 and 4 iterations, each installed one iteration later (the last when the run ends)
    assert [(r["iteration"], r["installed_after"]) for r in rounds] == [(-1, 0), (1, 3), (3, 5)]
    assert len(swaps) == 2 and all(r["fine_tuned"] and "in_background" in r for r in rounds[1:])
    assert json.loads((run / "mapl_state.json").read_text())["round_done"]
    assert main(["train", "--resume", "--iterations", "2", "--out", str(run), "--no-progress"]) == 0
    rounds = [json.loads(line) for line in (run / "rounds.jsonl").read_text().splitlines()]
    assert [(r["iteration"], r["installed_after"]) for r in rounds][3:] == [(5, 7)]
    assert logged_iterations(run) == list(range(7))


def _metrics_but_the_clock(run) -> list[dict]:
    with (run / "metrics.csv").open() as fh:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(fh)]


def test_with_a_round_lag_the_labels_come_from_a_thread_and_the_run_is_the_one_labelling_in_place_gives(
    tmp_path, monkeypatch, capsys
):
    threads = []
    label = Labeler.label

    def slow(self, ids):  # in the thread, PPO has gone on before the labels come (its draws, the buffer)
        threads.append(threading.current_thread().name)
        time.sleep(0.0 if threading.current_thread() is threading.main_thread() else 1.5)
        return label(self, ids)

    monkeypatch.setattr(Labeler, "label", slow)
    flags = [*TINY, "--set", "mapl.round_lag=1"]  # retrained rounds: each new scorer draws its weights
    threaded, in_place = tmp_path / "threaded", tmp_path / "in-place"
    assert main(["train", "--iterations", "5", "--out", str(threaded), *flags]) == 0
    assert threads == ["MainThread", "mapl-round-1-labels", "mapl-round-2-labels"]
    said = capsys.readouterr().out  # the lag of 1 iteration was too short for 1.5 s of labelling
    assert "PPO waited" in said  # for one round at least: the second may have had its 1.5 s by the run's end
    assert "a round_lag of about" in said or "more than the 2 to the next round" in said  # rounds 2 apart

    def now(work, name):  # the same work, done at once in the calling thread
        future = Future()
        future.set_result(work())
        return future

    monkeypatch.setattr(mapl_loop, "in_background", now)
    assert main(["train", "--iterations", "5", "--out", str(in_place), *flags]) == 0
    assert threads[3:] == ["MainThread"] * 3
    assert _metrics_but_the_clock(threaded) == _metrics_but_the_clock(in_place)
    for a, b in zip(*(torch.load(r / "checkpoints" / "scorer.pt", weights_only=True)["state_dict"].values()
                      for r in (threaded, in_place)), strict=True):  # fmt: skip
        assert torch.equal(a, b)
    rounds = [json.loads(line) for line in (threaded / "rounds.jsonl").read_text().splitlines()]
    assert all(0.0 <= r["labels_wait_seconds"] <= r["wait_seconds"] for r in rounds[1:])


def test_a_teacher_that_fails_in_the_labelling_thread_stops_the_run_with_its_error(tmp_path, monkeypatch, capsys):
    label = Labeler.label

    def failing(self, ids):
        if threading.current_thread() is not threading.main_thread():
            raise MaplError("the teacher's server went away")
        return label(self, ids)

    monkeypatch.setattr(Labeler, "label", failing)
    run = tmp_path / "fails"
    flags = [*TINY, "--set", "mapl.scorer_update=finetune", "--set", "mapl.finetune_epochs=1",
             "--set", "mapl.round_lag=1"]  # fmt: skip
    assert main(["train", "--iterations", "5", "--out", str(run), *flags]) == 2
    assert "mapl: error: the teacher's server went away" in capsys.readouterr().err
    assert not json.loads((run / "mapl_state.json").read_text())["round_done"]  # --resume redoes the round


def test_a_spent_budget_is_said_and_a_refused_key_stops_the_run_in_place_or_in_its_thread(
    tmp_path, monkeypatch, capsys
):
    label, calls = Labeler.label, []

    def stopping(self, ids):  # round 0 labels; later rounds stop as the teacher's error would stop them
        summary = label(self, ids)
        calls.append(1)
        if len(calls) > 1:
            summary.stopped = stop
        return summary

    monkeypatch.setattr(Labeler, "label", stopping)
    flags = [*TINY, "--set", "mapl.scorer_update=finetune", "--set", "mapl.finetune_epochs=1"]
    stop = "budget_exhausted: request budget of 10 spent"  # labelled in place
    assert main(["train", "--iterations", "3", "--out", str(tmp_path / "budget"), *flags]) == 0
    assert "labelling stopped early (budget_exhausted: request budget of 10 spent): round 1 trains on" in (
        capsys.readouterr().out
    )
    calls.clear()
    stop = "auth: the endpoint refused the API key"  # labelled in the lag's thread
    run = tmp_path / "refused"
    assert main(["train", "--iterations", "3", "--out", str(run), *flags, "--set", "mapl.round_lag=1"]) == 2
    assert "mapl: error: the teacher stopped round 1: auth: the endpoint refused" in capsys.readouterr().err
    assert not json.loads((run / "mapl_state.json").read_text())["round_done"]


def test_early_rounds_run_before_the_regular_schedule_and_resume_on_it(tmp_path):
    run = tmp_path / "early"
    flags = [*TINY, "--update-every", "3", "--set", "mapl.early_updates=[1, 2, 9]"]  # the last flag wins
    assert main(["train", "--iterations", "4", "--out", str(run), *flags]) == 0
    rounds = [json.loads(line) for line in (run / "rounds.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rounds] == [-1, 0, 1, 2]  # after 1 and 2 iterations (early), after 3 (T_P)
    assert main(["train", "--resume", "--iterations", "6", "--out", str(run), "--no-progress"]) == 0
    rounds = [json.loads(line) for line in (run / "rounds.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rounds] == [-1, 0, 1, 2, 5, 8]  # T_P after 6 and 9 (9 is also early: one round)
    assert logged_iterations(run) == list(range(10))


@pytest.mark.slow
def test_kill_minus_nine_then_resume_relabels_nothing(tmp_path):
    run = tmp_path / "killed"
    cmd = [sys.executable, "-m", "mapl.cli", "train", "--iterations", "40", "--out", str(run), *TINY]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ})
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until a few iterations and at least one scorer update are done
        state_file = run / "mapl_state.json"
        if (
            state_file.is_file()
            and json.loads(state_file.read_text())["round"] >= 2
            and (run / "metrics.csv").is_file()
        ):
            if len(logged_iterations(run)) >= 5:
                break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = label_count(run)
    done = logged_iterations(run)
    ckpt_iter = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)["iter"]
    assert ckpt_iter >= done[-1] - 1  # at most the iteration in flight is lost

    assert main(["train", "--resume", "--iterations", "2", "--out", str(run), "--no-progress"]) == 0
    after = label_count(run)
    iters = logged_iterations(run)
    assert iters == list(range(len(iters)))  # contiguous, nothing repeated
    assert iters[-1] == ckpt_iter + 2
    # nothing re-labelled: every stored reply and label of the first process is still there, none asked again
    assert after["replies"] >= before["replies"] and after["labels"] >= before["labels"]
    with LabelStore.open(run / "labels.sqlite") as store:
        rows = store.labels()
    keys = [(r["pair_id"], r["objective"]) for r in rows]
    assert len(keys) == len(set(keys))


def test_a_new_run_starts_from_another_runs_labels_a_persons_first(tmp_path):
    """--initial-labels: round 0 is the other store's labelled pairs, a person's label wins, ids never clash."""
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["train", "--iterations", "1", "--out", str(first), *TINY]) == 0
    with LabelStore.open(first / "labels.sqlite") as store:
        teacher = {r["pair_id"]: r["label"] for r in store.labels("velocity")}
        overruled = sorted(teacher)[:5]
        for pid in overruled:  # the opposite of the rule teacher's answer ("equal" becomes "first")
            store.add_human_label(pid, "velocity", 1 if teacher[pid] == 0.0 else 0, "tester")
        source_labels = len(store.labels())
        source_trajectories = store.trajectory_ids()

    assert main(["train", "--iterations", "3", "--out", str(second), *TINY,
                 "--initial-labels", str(first / "labels.sqlite")]) == 0  # fmt: skip
    with LabelStore.open(second / "labels.sqlite") as store:
        imported, _, _ = store.pairs(round=0)
        assert len(imported) == len(teacher)
        rows = [r for r in store.labels() if r["pair_id"] in set(imported.tolist())]
        assert len(rows) == source_labels and {r["model"] for r in rows if r["teacher"] == "human"} == {"human:tester"}
        data = store.preference_data(["velocity", "stability", "smoothness"], query="momq")
        humans = {r["pair_id"]: r["label"] for r in rows if r["teacher"] == "human"}
        got = dict(zip(data.pair_ids.tolist(), data.label[:, 0].tolist(), strict=True))
        assert all(got[p] == y for p, y in humans.items())  # the person's answer, not the teacher's
        _, a, b = store.pairs(round=1)  # this run's own trajectories, numbered after the imported ones
        assert min(a.min(), b.min()) > source_trajectories.max()
        assert store.joint_states(int(a[0])) is not None
    state = json.loads((second / "mapl_state.json").read_text())
    assert state["round"] == 1 and state["round_done"]

    assert main(["train", "--resume", "--iterations", "1", "--out", str(second), "--no-progress"]) == 0
    with LabelStore.open(second / "labels.sqlite") as store:
        assert len(store.pairs(round=0)[0]) == len(teacher)  # nothing imported twice


def test_initial_labels_that_do_not_exist_are_refused_before_any_work(tmp_path, capsys):
    code = main(["train", "--iterations", "1", "--out", str(tmp_path / "r"), *TINY,
                 "--initial-labels", str(tmp_path / "missing.sqlite")])  # fmt: skip
    assert code != 0 and "--initial-labels" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_a_round_due_when_a_run_stopped_runs_before_ppo_goes_on(tmp_path):
    """Stopped after a block's last iteration was checkpointed but before its round: resume runs that round."""
    import yaml

    run = tmp_path / "due"
    assert main(["train", "--iterations", "2", "--out", str(run), *TINY[:-2], "--update-every", "100"]) == 0
    assert json.loads((run / "mapl_state.json").read_text())["last_update_iteration"] == -1
    config = yaml.safe_load((run / "config.yaml").read_text())
    config["mapl"]["update_every"] = 2  # as if the run had stopped in the window after iteration 1
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    state = json.loads((run / "mapl_state.json").read_text())
    assert state == {"round": 1, "round_done": True, "iteration": 1, "last_update_iteration": 1}
    assert logged_iterations(run) == [0, 1, 2]


def test_a_run_folder_from_before_the_critic_settings_resumes_as_it_was_started(tmp_path):
    import yaml

    run = tmp_path / "old"
    assert main(["train", "--iterations", "1", "--out", str(run), *TINY, "--set", "mapl.privileged_critic=false",
                 "--set", "mapl.terminal_potential=state"]) == 0  # fmt: skip
    path = run / "config.yaml"
    config = yaml.safe_load(path.read_text())
    for key in ("privileged_critic", "value_baseline", "terminal_potential"):
        del config["mapl"][key]  # what an older mapl wrote
    path.write_text(yaml.safe_dump(config))
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert logged_iterations(run) == [0, 1]
