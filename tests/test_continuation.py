"""An exact ``--resume``: a run stopped at iterations' ends and resumed is, bit for bit, the run that never stopped."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from mapl.cli import main
from mapl.sim.locomotion import make_vec_env

from .test_mapl import TINY
from .tiny_runs import TINY_PPO

EXPERT = [*TINY_PPO, "--method", "expert", "--seed", "4"]
CODE = ["--set", "llm_reward.code_file=examples/reward_code_example.py", "--set", "llm_reward.reward_mode=potential"]
LLM_REWARD = [*TINY_PPO, "--method", "llm-reward", "--seed", "5", *CODE]


def metrics_but_the_clock(run) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as fh:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(fh)]


def networks(run) -> dict[str, torch.Tensor]:
    data = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    return {f"{part}.{k}": v for part in ("actor_state_dict", "critic_state_dict") for k, v in data[part].items()}


def rounds_of(run) -> list[tuple]:
    """Each scorer round's iteration, final loss and held-out accuracy (none for a method without rounds)."""
    path = run / "rounds.jsonl"
    if not path.is_file():
        return []
    return [
        (r["iteration"], r["final_loss"], r["val_accuracy"]) for r in map(json.loads, path.read_text().splitlines())
    ]


def train_in_chunks(run, args: list[str], chunks: tuple[int, ...]) -> None:
    assert main(["train", "--iterations", str(chunks[0]), "--out", str(run), *args]) == 0
    for n in chunks[1:]:
        assert main(["train", "--resume", "--iterations", str(n), "--out", str(run), "--no-progress"]) == 0


@pytest.mark.parametrize(
    ("args", "chunks"),
    [
        (EXPERT, (2, 1, 2)),
        # rounds after iterations 2 and 4: the stop after 2 leaves its round to the resume, the one after 3 is mid-block
        (TINY, (2, 1, 2)),
        (LLM_REWARD, (3, 2)),
        ([*TINY, "--set", "mapl.swap_blend=2"], (3, 2)),  # the stop after 3 is in the blend of round 1's scorer
    ],
    ids=["expert", "mapl", "llm-reward", "mapl-blend"],
)
def test_a_run_stopped_and_resumed_at_iteration_ends_is_the_run_that_never_stopped(tmp_path, args, chunks):
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert main(["train", "--iterations", str(sum(chunks)), "--out", str(whole), *args]) == 0
    train_in_chunks(split, args, chunks)
    assert metrics_but_the_clock(split) == metrics_but_the_clock(whole)
    a, b = networks(whole), networks(split)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert rounds_of(split) == rounds_of(whole) and len(rounds_of(whole)) == (3 if "mapl" in args else 0)


def test_without_a_continuation_a_resume_starts_new_episodes_and_says_so(tmp_path, capsys):
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert main(["train", "--iterations", "3", "--out", str(whole), *EXPERT]) == 0
    assert main(["train", "--iterations", "2", "--out", str(split), *EXPERT]) == 0
    (split / "checkpoints" / "continuation.pt").unlink()  # as a run stopped mid-iteration leaves it
    capsys.readouterr()
    assert main(["train", "--resume", "--iterations", "1", "--out", str(split), "--no-progress"]) == 0
    assert "no continuation of it" in capsys.readouterr().out
    assert metrics_but_the_clock(split)[:2] == metrics_but_the_clock(whole)[:2]
    assert metrics_but_the_clock(split)[2] != metrics_but_the_clock(whole)[2]


def test_a_continuation_is_used_once_so_a_run_stopped_after_it_resumes_with_new_episodes(tmp_path, monkeypatch, capsys):
    from mapl.training.trainer import Trainer

    run = tmp_path / "run"
    assert main(["train", "--iterations", "1", "--out", str(run), *EXPERT]) == 0
    continuation = run / "checkpoints" / "continuation.pt"
    assert torch.load(continuation, weights_only=True)["iteration"] == 0
    # stopped mid-iteration: the checkpoint stays that of iteration 0, whose envs the continuation no longer holds
    monkeypatch.setattr(Trainer, "_finish_iteration", lambda self, iteration, fit: (_ for _ in ()).throw(
        KeyboardInterrupt))  # fmt: skip
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) != 0
    assert not continuation.exists()
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert "no continuation of it" in capsys.readouterr().out
    assert torch.load(continuation, weights_only=True)["iteration"] == 1


def test_a_continuation_that_does_not_fit_the_run_is_refused_in_one_line(tmp_path, capsys):
    run, other = tmp_path / "run", tmp_path / "other"
    assert main(["train", "--iterations", "1", "--out", str(run), *EXPERT]) == 0
    assert main(["train", "--iterations", "1", "--out", str(other), *EXPERT, "--num-envs", "16"]) == 0
    (other / "checkpoints" / "continuation.pt").replace(run / "checkpoints" / "continuation.pt")
    capsys.readouterr()
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not fit this run" in err[0] and "Traceback" not in err[0]
    (run / "checkpoints" / "continuation.pt").write_bytes(b"not a torch file")  # unreadable: resumed without it
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert "no continuation of it" in capsys.readouterr().out


def test_faults_before_the_stop_are_counted_once(tmp_path, monkeypatch):
    from mapl.sim.locomotion import LocomotionEnv

    step = LocomotionEnv.step

    def faulting(self, actions):
        if self.common_step_counter == 5:  # in iteration 0 (8 steps an iteration)
            self.inject_fault([0, 1])
        return step(self, actions)

    monkeypatch.setattr(LocomotionEnv, "step", faulting)
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert main(["train", "--iterations", "3", "--out", str(whole), *EXPERT]) == 0
    train_in_chunks(split, EXPERT, (1, 2))
    faults = [float(row["faults"]) for row in metrics_but_the_clock(split)]
    assert faults == [2.0, 0.0, 0.0] and metrics_but_the_clock(split) == metrics_but_the_clock(whole)


@pytest.mark.parametrize(
    ("where", "value"),
    [
        (("env", "env", "common_step_counter"), -1),  # a MAPL run's env is its reward wrapper's
        (("env", "env", "fault_count"), "many"),
        (("env", "env", "rng", "state", "state"), 2**200),
        (("env", "env", "terrain_levels"), torch.zeros(3, dtype=torch.int64)),
        (("method", "recorder", "_t"), -5),
        (("method", "reward", "features", "ptr"), 10**9),
        (("trainer", "spread_due"), None),
    ],
    ids=[
        "negative-count",
        "wrong-type",
        "huge-generator-state",
        "wrong-shape",
        "negative-step",
        "index-out-of-range",
        "not-a-bool",
    ],  # fmt: skip
)
def test_a_crafted_continuation_is_refused_in_one_line(tmp_path, capsys, where, value):
    run = tmp_path / "run"
    assert main(["train", "--iterations", "1", "--out", str(run), *TINY]) == 0
    path = run / "checkpoints" / "continuation.pt"
    data = torch.load(path, weights_only=True)
    part = data
    for key in where[:-1]:
        part = part[key]
    assert where[-1] in part
    part[where[-1]] = value
    torch.save(data, path)
    capsys.readouterr()
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not fit this run" in err[0]


@pytest.mark.parametrize("arrays", ["auto", "torch"])
@pytest.mark.parametrize("terrain", ["plane", "stairs"])
def test_envs_continued_from_a_continuation_step_as_the_envs_it_was_taken_from(terrain, arrays):
    g = torch.Generator().manual_seed(0)
    actions = [2.0 * torch.randn(8, 12, generator=g) for _ in range(160)]  # large: robots fall, envs reset
    source = make_vec_env(terrain, 8, seed=3, arrays=arrays)
    for a in actions[:20]:
        source.step(a)
    part = source.continuation()
    target = make_vec_env(terrain, 8, seed=3, arrays=arrays)
    target.step(actions[0])  # another history, overwritten
    target.continue_from(part)
    dones = 0
    for a in actions[20:]:
        (obs_a, rew_a, done_a, _), (obs_b, rew_b, done_b, _) = source.step(a), target.step(a)
        assert all(torch.equal(obs_a[k], obs_b[k]) for k in obs_a.keys())
        assert torch.equal(rew_a, rew_b) and torch.equal(done_a, done_b)
        dones += int(done_a.sum())
    assert dones > 0
