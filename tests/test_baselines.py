"""LAPP and LLM Reward through ``mapl train``, and the ablation switches doing what they say."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
import torch
import yaml

from mapl.cli import main
from mapl.dev.loopback import LoopbackLLM
from mapl.methods.llm_reward import CodeReward
from mapl.methods.mapl import load_scorer
from mapl.methods.sandbox import RewardSandbox
from mapl.sim.state_record import FIELDS, empty_record
from mapl.store.label_store import LabelStore

from .test_mapl import TINY
from .tiny_runs import TINY_PPO

TINY_PREFS = [arg for arg in TINY if arg not in ("--method", "mapl")]


def labelled_objectives(run):
    with LabelStore.open(run / "labels.sqlite") as store:
        return {row["objective"] for row in store.labels()}


def config(run):
    return yaml.safe_load((run / "config.yaml").read_text())


def test_lapp_trains_a_single_head_reward_model_on_one_overall_preference(tmp_path, capsys):
    run = tmp_path / "lapp"
    assert main(["train", "--method", "lapp", "--iterations", "3", "--out", str(run), *TINY_PREFS]) == 0
    out = capsys.readouterr().out
    assert "held-out accuracy lapp" in out
    assert labelled_objectives(run) == {"lapp"}
    assert load_scorer(run / "checkpoints" / "scorer.pt").objectives == ["lapp"]
    cfg = config(run)["mapl"]
    assert cfg["reward_mode"] == "score" and cfg["pair_sampling"] == "random"
    assert cfg["scorer_train"]["label_noise"] == 0.1 and cfg["max_training_pairs"] == 500


def test_objective_subset_and_votes_switches_change_what_is_asked(tmp_path):
    run = tmp_path / "vel"
    args = ["--method", "mapl", "--objectives", "velocity", "--votes", "1", "--reward-mode", "score"]
    assert main(["train", "--iterations", "1", "--out", str(run), *TINY_PREFS, *args]) == 0
    assert labelled_objectives(run) == {"velocity"}  # no stability or smoothness labels were requested
    assert load_scorer(run / "checkpoints" / "scorer.pt").objectives == ["velocity"]  # one head
    with LabelStore.open(run / "labels.sqlite") as store:
        answers = store._con.execute("SELECT DISTINCT votes_0 + votes_1 + votes_2 FROM labels").fetchall()
        votes = store._con.execute("SELECT DISTINCT samples FROM labels").fetchall()
    assert answers == [(1,)] and votes == [(1,)]  # K = 1: one answer per pair, one vote per label
    assert config(run)["mapl"]["reward_mode"] == "score"


def test_every_ablation_switch_reaches_the_resolved_config(tmp_path):
    import argparse

    from mapl.training.cli import build_run_config, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    switches = [
        "--method", "mapl", "--objectives", "velocity,stability", "--lambdas", "velocity=2,stability=0.5",
        "--buffer-size", "300", "--initial-pairs", "120", "--pairs-per-update", "60", "--votes", "5",
        "--reward-mode", "score", "--update-every", "7", "--query", "mosq", "--rule-error-rate", "velocity=0.05",
        "--set", "mapl.scorer_train.soft_labels=true",
    ]  # fmt: skip
    cfg = build_run_config(parser.parse_args(["train", *switches])).to_dict()["mapl"]
    assert cfg["objectives"] == ["velocity", "stability"]
    assert cfg["lambdas"] == {"velocity": 2.0, "stability": 0.5}
    assert (cfg["buffer_size"], cfg["initial_pairs"], cfg["pairs_per_update"], cfg["votes"]) == (300, 120, 60, 5)
    assert (cfg["reward_mode"], cfg["update_every"], cfg["query"]) == ("score", 7, "mosq")
    assert cfg["teacher"]["error_rates"] == {"velocity": 0.05} and cfg["scorer_train"]["soft_labels"] is True
    llm = build_run_config(parser.parse_args(["train", "--method", "lapp", "--llm-base-url", "http://x/v1",
                                              "--llm-model", "my-model"])).to_dict()["mapl"]  # fmt: skip
    assert llm["teacher"]["kind"] == "llm" and llm["teacher"]["model"] == "my-model"
    code = build_run_config(parser.parse_args(["train", "--method", "llm-reward", "--reward-mode", "potential",
                                               "--objectives", "velocity"])).to_dict()["llm_reward"]  # fmt: skip
    assert code["reward_mode"] == "potential" and code["objectives"] == ["velocity"]


GOOD = """Here is a reward function.
```python
def compute_reward(s):
    err = np.sum(np.square(s["base_lin_vel"][:, :2] - s["commands"][:, :2]), axis=1)
    return {"tracking": np.exp(-err / 0.25), "height": -np.abs(s["base_height"] - 0.34)}
```"""
SYNTAX = "```python\ndef compute_reward(s):\n    return s['roll'] +\n```"
SHAPE = "```python\ndef compute_reward(s):\n    return s['base_lin_vel']\n```"
NAN = "```python\ndef compute_reward(s):\n    return np.log(s['roll'] * 0 - 1)\n```"
HOSTILE = "```python\nimport os\ndef compute_reward(s):\n    os.system('touch /tmp/pwned')\n    return s['roll']\n```"
CONSTANT = "```python\ndef compute_reward(s):\n    return np.ones_like(s['roll'])\n```"


def llm_args(server, run, *extra):
    return ["train", "--method", "llm-reward", "--iterations", "1", "--out", str(run),
            "--llm-base-url", server.base_url, *TINY_PPO, *extra]  # fmt: skip


def test_llm_reward_accepts_benign_code_trains_and_resumes_without_asking_again(tmp_path):
    run = tmp_path / "llm"
    with LoopbackLLM() as server:
        server.say(GOOD)
        assert main(llm_args(server, run)) == 0
        assert server.counts["requests"] == 1
        assert "def compute_reward" in (run / "reward_code.py").read_text()
        summary = json.loads((run / "reward_code.json").read_text())
        assert summary["attempts"] == [{"attempt": 1, "cached": False, "error": None}]
        assert summary["usage"]["http_requests"] == 1
        assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
        assert server.counts["requests"] == 1  # the saved function was reused: nothing asked, nothing paid
    assert (run / "metrics.csv").read_text().count("\n") == 3  # header + 2 iterations


def test_llm_reward_feeds_errors_back_until_the_code_works(tmp_path):
    run = tmp_path / "feedback"
    with LoopbackLLM() as server:
        server.say(SYNTAX, SHAPE, NAN, HOSTILE, CONSTANT, GOOD)
        assert main(llm_args(server, run, "--set", "llm_reward.max_attempts=6")) == 0
        conversation = server.bodies[-1]["messages"]
    log = json.loads((run / "reward_code.json").read_text())["attempts"]
    errors = [a["error"] for a in log]
    assert errors[-1] is None and len(errors) == 6
    for error, expected in zip(
        errors[:-1], ["syntax error", "shape", "NaN or inf", "import", "same reward"], strict=True
    ):
        assert expected in error
    feedback = [m["content"] for m in conversation if m["role"] == "user"][1:]
    assert len(feedback) == 5 and "syntax error" in feedback[0] and "import" in feedback[3]
    assert not (tmp_path / "pwned").exists()
    assert len(list((run / "reward_code").glob("attempt_*.txt"))) == 6


def test_llm_reward_stops_with_a_clear_message_after_its_attempts(tmp_path, capsys):
    run = tmp_path / "fails"
    with LoopbackLLM() as server:
        server.say(HOSTILE, SHAPE)
        assert main(llm_args(server, run, "--set", "llm_reward.max_attempts=2")) == 2
        assert server.counts["requests"] == 2
    err = capsys.readouterr().err
    assert "no usable reward function in 2 attempts; last error: " in err and "shape (32, 3)" in err
    assert not (run / "reward_code.py").exists()


def test_llm_reward_without_an_endpoint_says_it_needs_one(tmp_path, capsys):
    args = ["train", "--method", "llm-reward", "--iterations", "1", "--out", str(tmp_path / "x"), *TINY_PPO]
    assert main(args) == 2
    assert "needs an LLM endpoint: pass --llm-base-url" in capsys.readouterr().err


def test_hand_written_reward_code_runs_offline_and_bad_files_are_refused(tmp_path, capsys):
    good = tmp_path / "mine.py"
    good.write_text(GOOD.split("```python\n")[1].split("```")[0])
    assert main(["train", "--method", "llm-reward", "--reward-code", str(good), "--iterations", "1",
                 "--out", str(tmp_path / "mine"), *TINY_PPO]) == 0  # fmt: skip
    bad = tmp_path / "bad.py"
    bad.write_text("import os\ndef compute_reward(s):\n    return s['roll']\n")
    assert main(["train", "--method", "llm-reward", "--reward-code", str(bad), "--iterations", "1",
                 "--out", str(tmp_path / "bad"), *TINY_PPO]) == 2  # fmt: skip
    assert "bad.py: the reward function was refused: line 1: import" in capsys.readouterr().err


def test_code_reward_potential_mode_is_zero_across_resets_and_nonfinite_becomes_zero():
    fields = {name: shape for name, (shape, _, _) in FIELDS.items()}
    code = "def compute_reward(s):\n    return np.where(s['roll'] > 5, np.log(s['roll'] - 100), s['base_height'])\n"
    with RewardSandbox(code, fields) as sb:
        reward = CodeReward(sb, num_envs=3, mode="potential")
        rec = empty_record(3)
        out = []
        for step, heights in enumerate([(1, 2, 3), (2, 4, 3), (4, 8, 3)], 1):
            rec["base_height"][:] = heights
            rec["episode_step"][:] = [step, step, 1 if step == 3 else step]  # env 2 resets at step 3
            rec["roll"][:] = [0, 0, 9 if step == 2 else 0]  # env 2: log of a negative number at step 2
            out.append(reward(types.SimpleNamespace(state_record=rec)))
    np.testing.assert_allclose(out[0], [0, 0, 0])  # first step of the episodes
    np.testing.assert_allclose(out[1], [1, 2, -3])  # env 2: NaN -> 0, so 0 - 3
    np.testing.assert_allclose(out[2], [2, 4, 0])  # env 2 just reset: no difference across the boundary
    assert reward.nonfinite == 1


def test_label_noise_bounds_the_bradley_terry_probability():
    from mapl.scoring.train import bradley_terry_loss

    big = torch.full((1, 2, 1), 50.0)
    zero = torch.zeros((1, 2, 1))
    target = torch.zeros((1, 1))  # trajectory 0 is better, but the model says 1 by a huge margin
    plain = bradley_terry_loss(zero, big, target)
    noisy = bradley_terry_loss(zero, big, target, label_noise=0.1)
    assert plain > 50 and noisy == pytest.approx(-np.log(0.05), rel=1e-4)  # P(wrong) floors at e / 2


def test_the_loopback_command_serves_reward_code_to_the_llm_reward_method(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "reward_code_example.py"
    proc = subprocess.Popen([sys.executable, "-m", "mapl.cli", "loopback", "--port", "0", "--code-reply",
                             str(example)], stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        url = proc.stdout.readline().split(" at ")[1].split()[0]
        run = tmp_path / "served"
        args = ["train", "--method", "llm-reward", "--iterations", "1", "--out", str(run), "--llm-base-url", url]
        assert main([*args, *TINY_PPO]) == 0
        assert (run / "reward_code.py").read_text().strip() == example.read_text().strip()
    finally:
        proc.kill()
        proc.wait()


def test_lapp_runs_with_the_llm_teacher_too(tmp_path):
    run = tmp_path / "lapp-llm"
    with LoopbackLLM() as server:
        args = ["train", "--method", "lapp", "--iterations", "1", "--out", str(run), "--llm-base-url", server.base_url]
        assert main([*args, *TINY_PREFS]) == 0
        assert server.counts["answered"] >= 3  # 40 pairs in batches, K = 3 samples each
    assert labelled_objectives(run) == {"lapp"}
    assert config(run)["mapl"]["teacher"]["kind"] == "llm"
