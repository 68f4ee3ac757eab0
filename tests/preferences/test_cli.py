"""The mapl collect / label / labels export commands, including a kill -9 in the middle of labeling."""

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

import mapl
from mapl.cli import main
from mapl.dev.loopback import LoopbackLLM
from mapl.sim.state_record import empty_record
from mapl.store.label_store import LabelStore
from mapl.trajectories.buffer import TrajectoryBuffer

from .helpers import HORIZON, batch

SECRET = "sk-test-KILL-RESUME-abcdef0123456789"


class FakeEnv:
    """Just enough of the VecEnv interface: steps write a synthetic state record; env 1 falls every 70 steps."""

    num_actions = 12

    def __init__(self, num_envs):
        self.num_envs, self.t = num_envs, 0
        self.state_record = empty_record(num_envs)
        self.actions = []

    def get_observations(self):
        return {"policy": torch.zeros(self.num_envs, 48)}

    def step(self, actions):
        assert actions.shape == (self.num_envs, 12) and actions.dtype == torch.float32
        self.actions.append(actions.clone())
        self.t += 1
        rec = self.state_record
        rec["base_height"][:] = 0.3
        rec["action_change"][:] = actions.abs().sum(1).numpy()
        rec["episode_step"][:] = self.t
        rec["done"][:] = 0
        rec["done"][1] = self.t % 70 == 0
        obs = self.get_observations()
        return obs, torch.zeros(self.num_envs), torch.zeros(self.num_envs), {}


def test_collect_random_actions(tmp_path, monkeypatch, capsys):
    envs = []
    monkeypatch.setattr(mapl, "make_vec_env", lambda terrain, n, seed=0, **kw: envs.append(FakeEnv(n)) or envs[-1])
    out = tmp_path / "t.npz"
    assert main(["collect", "--num-envs", "3", "--steps", "130", "--horizon", "60", "--out", str(out)]) == 0
    buf = TrajectoryBuffer.load(out)
    assert len(buf) == 6 + 1  # 2 windows per env, plus env 1's terminal window ending at step 70
    actions = torch.cat(envs[0].actions)
    assert actions.min() >= -1 and actions.max() <= 1 and actions.std() > 0.5
    assert "trajectories recorded" in capsys.readouterr().out


def test_collect_with_a_policy_checkpoint(tmp_path, monkeypatch):
    import mapl.training.checkpoints as ckpt

    monkeypatch.setattr(mapl, "make_vec_env", lambda terrain, n, seed=0, **kw: FakeEnv(n))
    monkeypatch.setattr(ckpt, "check_checkpoint", lambda path: path)
    seen = []
    monkeypatch.setattr(ckpt, "load_inference_policy", lambda path, env: seen.append(path) or (
        lambda obs: torch.full((env.num_envs, 12), 0.5)))  # fmt: skip
    out = tmp_path / "t.npz"
    main(["collect", "--num-envs", "2", "--steps", "60", "--checkpoint", "runs/x", "--out", str(out)])
    assert seen == ["runs/x"]
    assert np.allclose(TrajectoryBuffer.load(out).all().steps["action_change"], 6.0)


@pytest.mark.slow
def test_collect_and_label_on_the_real_env(tmp_path):
    out = tmp_path / "trajectories.npz"
    assert main(["collect", "--num-envs", "4", "--steps", "130", "--out", str(out)]) == 0
    assert main(["label", "--run", str(tmp_path), "--pairs", "10", "--no-progress"]) == 0
    with LabelStore.open(tmp_path / "labels.sqlite") as store:
        assert store.counts()["labels"] == 30


def write_trajectories(path, n=60):
    buf = TrajectoryBuffer(1000)
    b = batch(n)
    buf.extend(b.features, b.meta, HORIZON)
    buf.save(path)


def test_label_with_the_rule_teacher_then_export(tmp_path, capsys):
    traj = tmp_path / "trajectories.npz"
    write_trajectories(traj)
    args = ["label", "--trajectories", str(traj), "--pairs", "30", "--votes", "3", "--no-progress"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "rule-teacher" in out and "labels written: 90" in out
    assert main(args) == 0  # a rerun does nothing
    assert "0 labeled, 3 already done" in capsys.readouterr().out  # the rule teacher: one batch per query
    store = str(tmp_path / "labels.sqlite")
    assert main(["labels", "export", "--store", store, "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == 90 and {r["objective"] for r in rows} == {"velocity", "stability", "smoothness"}
    js = tmp_path / "labels.json"
    assert main(["labels", "export", "--store", store, "--format", "json", "--out", str(js), "--objective",
                 "stability"]) == 0  # fmt: skip
    data = json.loads(js.read_text())
    assert len(data) == 30 and all(r["label"] in (0.0, 0.5, 1.0) for r in data)
    assert main(["label", "--trajectories", str(traj), "--pairs", "40", "--query", "sosq", "--no-progress"]) == 0
    assert "labels written: 40" in capsys.readouterr().out  # 30 old pairs + 10 new, one overall label each


def test_user_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "labels.sqlite"
    bad.write_text("not a database")
    traj = tmp_path / "trajectories.npz"
    write_trajectories(traj)
    assert main(["label", "--trajectories", str(traj), "--no-progress"]) == 2
    assert "not a mapl label store" in capsys.readouterr().err
    assert main(["label", "--run", str(tmp_path / "none"), "--objectives", "speed"]) == 2
    assert "unknown objective 'speed'" in capsys.readouterr().err


def label_args(run_dir, base_url):
    return ["label", "--run", str(run_dir), "--pairs", "100", "--votes", "3", "--llm-base-url", base_url,
            "--llm-model", "loop", "--llm-concurrency", "2", "--no-progress", "-v"]  # fmt: skip


def run_label(run_dir, base_url):
    env = {**os.environ, "MAPL_LLM_API_KEY": SECRET}
    cmd = [sys.executable, "-m", "mapl.cli", *label_args(run_dir, base_url)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def labels_by_key(path):
    with LabelStore.open(path) as store:
        return {(r["pair_id"], r["objective"]): (r["label"], r["created"]) for r in store.labels()}


def test_kill_during_labeling_then_resume(tmp_path, monkeypatch):
    reference, run = tmp_path / "reference", tmp_path / "run"
    for d in (reference, run):
        d.mkdir()
        write_trajectories(d / "trajectories.npz")
    with LoopbackLLM(delay=0.03) as server:
        monkeypatch.setenv("MAPL_LLM_API_KEY", SECRET)
        assert main(label_args(reference, server.base_url)) == 0  # an uninterrupted run, in this process
        want = {k: v[0] for k, v in labels_by_key(reference / "labels.sqlite").items()}
        assert len(want) == 300
        server.answered.clear()

        proc = run_label(run, server.base_url)
        deadline = time.time() + 60
        while sum(server.answered.values()) < 15 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        first = dict(server.answered)
        assert 15 <= sum(first.values()) < 45, "the kill came too late to test anything"
        before = labels_by_key(run / "labels.sqlite")
        with LabelStore.open(run / "labels.sqlite") as store:
            cached = {f"{h}:{s}" for h, s in store._con.execute("SELECT prompt_hash, sample FROM replies")}

        resumed = run_label(run, server.base_url)
        log = resumed.communicate(timeout=60)[0].decode()
        assert resumed.returncode == 0, log
    after = labels_by_key(run / "labels.sqlite")
    assert {k: v[0] for k, v in after.items()} == want  # complete, and the same labels
    assert all(after[k] == v for k, v in before.items())  # nothing stored before the kill was lost or redone
    again = {k for k in first if server.answered[k] > first[k]}
    assert not again & cached  # no stored reply was asked for again
    assert len(again) <= 2  # only requests in flight at the kill (concurrency 2) may repeat
    assert SECRET not in log
    for path in tmp_path.rglob("*"):
        if path.is_file():
            assert SECRET.encode() not in path.read_bytes(), path
