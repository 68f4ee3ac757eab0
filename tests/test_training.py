"""``mapl train`` end to end: run folder, checkpoints, --resume numbering, eval, bad input."""

from __future__ import annotations

import copy
import csv
import json

import numpy as np
import pytest
import torch

from mapl.cli import main

from .tiny_runs import TINY_PPO

SMALL = [*TINY_PPO, "--seed", "1"]


def iterations_logged(run):
    with (run / "metrics.csv").open() as fh:
        return [int(r["iteration"]) for r in csv.DictReader(fh)]


def test_train_writes_checkpoint_and_resume_continues(tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        main(["train", "--method", "expert", "--terrain", "plane", "--iterations", "2", "--out", str(run), *SMALL]) == 0
    )
    out = capsys.readouterr().out
    assert "lin_vel_tracking" in out and str(run) in out
    assert (run / "config.yaml").is_file() and (run / "checkpoints" / "latest.pt").is_file()
    assert list(run.glob("events.out.tfevents*"))
    ckpt = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert ckpt["iter"] == 1
    assert iterations_logged(run) == [0, 1]

    assert main(["train", "--resume", "--iterations", "2", "--out", str(run), "--no-progress"]) == 0
    assert iterations_logged(run) == [0, 1, 2, 3]  # continues at 2, nothing repeated
    assert torch.load(run / "checkpoints" / "latest.pt", weights_only=True)["iter"] == 3
    summary = json.loads((run / "summary.json").read_text())
    assert summary["iterations"] == 4 and summary["env_steps"] == 4 * 8 * 32

    # a finished run is not silently overwritten
    assert main(["train", "--iterations", "1", "--out", str(run), *SMALL]) == 2
    assert "--resume" in capsys.readouterr().err

    assert main(["eval", str(run), "--num-envs", "4", "--steps", "20", "--commands", "0.5"]) == 0
    result = json.loads((run / "eval.json").read_text())
    assert 0.0 <= result["tracking"]["lin_vel_tracking"] <= 1.0
    assert result["velocity_error"][0]["command"] == 0.5


def test_a_run_resumed_without_a_continuation_spreads_its_episode_lengths_as_a_new_one_does(tmp_path, monkeypatch):
    from rsl_rl.runners import OnPolicyRunner

    spread, lengths = [], []
    original = OnPolicyRunner.learn

    def spy(self, num_learning_iterations, init_at_random_ep_len=False):
        spread.append(init_at_random_ep_len)
        original(self, num_learning_iterations, init_at_random_ep_len)
        lengths.append(self.env.episode_length_buf.clone())

    monkeypatch.setattr(OnPolicyRunner, "learn", spy)
    run = tmp_path / "run"
    assert main(["train", "--iterations", "1", "--out", str(run), *SMALL]) == 0
    (run / "checkpoints" / "continuation.pt").unlink()  # as a run stopped mid-iteration leaves it
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert spread == [True, True]
    # such a resume resets every env: without the spread all 32 would share one episode length (8 steps in)
    assert len(set(lengths[1].tolist())) > 8


def test_train_on_uneven_terrain_logs_curriculum(tmp_path):
    run = tmp_path / "stairs"
    args = [
        "train",
        "--terrain",
        "stairs",
        "--iterations",
        "1",
        "--out",
        str(run),
        *SMALL,
        "--set",
        "env.terrain_grid.num_cols=2",
        "--set",
        "env.terrain_grid.border_size=5",
    ]
    assert main(args) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert 0.0 <= summary["lin_vel_tracking_weighted"] <= summary["lin_vel_tracking"] <= 1.0


def test_the_cpu_preset_trains_blind_off_the_plane_unless_told_otherwise(tmp_path):
    import yaml

    def scan(name, *extra):
        run = tmp_path / name
        assert main(["train", "--iterations", "0", "--num-envs", "2", "--out", str(run), "--no-progress", *extra]) == 0
        return yaml.safe_load((run / "config.yaml").read_text())["env"]["height_scan"]

    assert scan("stairs-cpu", "--terrain", "stairs") is False
    assert scan("stairs-scan", "--terrain", "stairs", "--set", "env.height_scan=true") is True
    assert scan("stairs-paper", "--terrain", "stairs", "--preset", "paper") is True  # Legged Gym's observation
    assert scan("plane-cpu", "--terrain", "plane") is False


def test_resume_continues_the_terrain_curriculum(tmp_path, monkeypatch):
    from mapl.sim.locomotion import LocomotionEnv

    run = tmp_path / "stairs"
    tiles = ["--set", "env.terrain_grid.num_cols=2", "--set", "env.terrain_grid.border_size=5"]
    assert main(["train", "--terrain", "stairs", "--iterations", "1", "--out", str(run), *SMALL, *tiles]) == 0
    info = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)["infos"]
    saved_levels, saved_cols = info["terrain_levels"], info["terrain_cols"]
    assert saved_levels.shape == saved_cols.shape == (32,) and int(saved_cols.max()) <= 1
    restored = []
    original = LocomotionEnv.reset_to_tiles

    def spy(self, levels, cols):
        obs = original(self, levels, cols)
        restored.append((self.terrain_levels.copy(), self.terrain_cols.copy(), self.env_origins.copy()))
        return obs

    monkeypatch.setattr(LocomotionEnv, "reset_to_tiles", spy)
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    assert len(restored) == 1
    levels, cols, origins = restored[0]
    assert (levels == saved_levels.numpy()).all() and (cols == saved_cols.numpy()).all()
    assert len({tuple(o) for o in origins.round(6)}) <= 2 * 10  # every env on one of the grid's tile origins


def test_reset_to_tiles_puts_each_env_on_its_tile_and_refuses_bad_tiles():
    from mapl.errors import ConfigError
    from mapl.sim.locomotion import make_vec_env

    env = make_vec_env("stairs", 4, seed=0, **{"terrain_grid.num_cols": 2, "terrain_grid.border_size": 5.0,
                                               "physics.num_threads": 1})  # fmt: skip
    levels, cols = np.array([0, 3, 9, 9]), np.array([1, 0, 1, 0])
    env.reset_to_tiles(levels, cols)
    np.testing.assert_array_equal(env.terrain_levels, levels)
    np.testing.assert_allclose(env.env_origins, env.terrain.env_origins(levels, cols))
    xy = env.base_pos[:, :2] - env.env_origins[:, :2]
    assert np.abs(xy).max() <= env.cfg.reset_xy_range + 1e-9  # placed within the reset range of the tile
    for bad_levels, bad_cols in ((levels[:3], cols[:3]), (levels + 1, cols), (levels, cols + 1), (levels * 0.5, cols)):
        with pytest.raises(ConfigError, match="terrain"):
            env.reset_to_tiles(bad_levels, bad_cols)
    env.close()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--terrain", "lava"], "invalid choice"),
        (["train", "--set", "env.nosie.enabled=false", "--iterations", "0"], "unknown config key"),
        (["train", "--set", "oops", "--iterations", "0"], "bad --set"),
        pytest.param(
            ["train", "--device", "cuda:7", "--iterations", "0"],
            "CUDA is not available",
            marks=pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA"),
        ),
        (["eval", "/nonexistent/run"], "not found"),
    ],
)
def test_bad_input_gives_one_clear_line(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) if "invalid choice" in message else _nullcontext():
        code = main(argv)
        assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_foreign_checkpoint_is_rejected(tmp_path, capsys):
    run = tmp_path / "run"
    main(["train", "--iterations", "1", "--out", str(run), *SMALL])
    (run / "checkpoints" / "latest.pt").write_bytes(b"not a checkpoint")
    assert main(["eval", str(run), "--num-envs", "2", "--steps", "20"]) == 2
    assert "is not a mapl checkpoint" in capsys.readouterr().err


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_falls_per_minute_count_terminations_but_not_time_outs():
    from types import SimpleNamespace

    from mapl.training.trainer import IterationMetrics

    n = 10
    env = SimpleNamespace(
        metrics={k: np.ones(n) for k in ("lin_vel_tracking", "ang_vel_tracking", "expert_reward")},
        terrain_levels=np.zeros(n, int),
        level_mirror=np.zeros(n, int),
        base_height=np.full(n, 0.3),
        cfg=SimpleNamespace(policy_dt=0.02),
    )
    metrics = IterationMetrics(num_rows=10, weighted=False)
    for step in range(50):  # one simulated second per robot
        done = np.full(n, step == 10)
        time_out = (step == 10) & (np.arange(n) >= 5)  # half of them timed out
        env.metrics["fell"] = done & ~time_out  # as the env sets it (tests/test_env_arrays.py checks that)
        metrics.update(env)
    assert metrics.means()["falls_per_min"] == pytest.approx(30.0)  # 5 falls in 10 robot-seconds


def test_a_run_resumes_across_versions_that_log_other_columns(tmp_path):
    from mapl.eval.plots import read_metrics

    run = tmp_path / "run"
    assert main(["train", "--iterations", "2", "--out", str(run), *SMALL]) == 0
    path = run / "metrics.csv"
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:  # written by an older version (no falls column) and a newer one (a column we do not know)
        del r["falls_per_min"]
        r["newer_metric"] = "1.5"
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
    got = read_metrics(run)
    assert got["iteration"].tolist() == [0, 1, 2]
    assert np.isnan(got["falls_per_min"][:2]).all() and np.isfinite(got["falls_per_min"][2])
    assert got["newer_metric"][:2].tolist() == [1.5, 1.5] and np.isnan(got["newer_metric"][2])


def test_activations_in_place_give_the_same_gradients_and_touch_only_elus_after_a_linear_layer():
    from rsl_rl.modules import MLP

    from mapl.training.trainer import activations_in_place

    torch.manual_seed(0)
    plain = MLP(48, 12, [128, 128, 128], activation="elu")
    fast = copy.deepcopy(plain)
    assert activations_in_place(fast) == 3
    leading = torch.nn.Sequential(torch.nn.ELU(), torch.nn.Linear(4, 4))
    assert activations_in_place(leading) == 0 and not leading[0].inplace
    x = torch.randn(512, 48)
    x0 = x.clone()
    for model in (plain, fast):
        model(x).square().sum().backward()
    for a, b in zip(plain.parameters(), fast.parameters(), strict=True):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-5, atol=1e-6)
    assert torch.equal(x, x0)  # the input itself is never overwritten
    torch.testing.assert_close(fast(x), plain(x))


@pytest.mark.parametrize("bf16", [False, True])
def test_the_trainer_runs_activations_in_place_and_the_bf16_update_when_asked(tmp_path, bf16):
    from mapl.cli import build_parser
    from mapl.sim.locomotion import LocomotionEnv
    from mapl.training.cli import build_run_config
    from mapl.training.trainer import Trainer

    argv = ["train", "--method", "expert", "--out", str(tmp_path / "run"), *SMALL]
    if bf16:
        argv += ["--set", "train.algorithm.use_mixed_precision=true"]
    config = build_run_config(build_parser().parse_args(argv))
    trainer = Trainer(tmp_path / "run", config, LocomotionEnv(config.env_config(), seed=1))
    alg = trainer.runner.alg
    assert alg.use_mixed_precision is bf16  # RSL-RL's own flag, reached through --set
    elus = [m for m in (*alg.actor.modules(), *alg.critic.modules()) if isinstance(m, torch.nn.ELU)]
    assert elus and all(m.inplace for m in elus)
    trainer.train(1, show_progress=False)
    assert iterations_logged(tmp_path / "run") == [0]


def test_asking_for_bf16_on_a_cpu_that_emulates_it_prints_one_note(tmp_path, capsys, monkeypatch):
    import mapl.training.cli as train_cli

    argv = ["train", "--method", "expert", "--iterations", "1", "--out", str(tmp_path / "run"), *SMALL,
            "--set", "train.algorithm.use_mixed_precision=true"]  # fmt: skip
    monkeypatch.setattr(train_cli, "native_bf16", lambda: False)
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "train.algorithm.use_mixed_precision on a CPU without native bfloat16" in err and len(err.splitlines()) == 1
    monkeypatch.setattr(train_cli, "native_bf16", lambda: True)
    assert main([*argv[:6], str(tmp_path / "other"), *argv[7:]]) == 0
    assert "bfloat16" not in capsys.readouterr().err
    from mapl.cli import build_parser

    monkeypatch.setattr(train_cli, "native_bf16", lambda: False)
    mapl_argv = ["train", "--method", "mapl", "--out", str(tmp_path / "m"), "--set", "mapl.reward_precision=bf16"]
    note = train_cli.slow_bf16_note(train_cli.build_run_config(build_parser().parse_args(mapl_argv)))
    assert note is not None and "mapl.reward_precision=bf16" in note


def _filled_storage(num_envs=6, steps=5):
    from rsl_rl.storage.rollout_storage import RolloutStorage
    from tensordict import TensorDict

    gen = torch.Generator().manual_seed(3)
    obs = TensorDict({"policy": torch.zeros(num_envs, 4), "critic": torch.zeros(num_envs, 7)}, batch_size=[num_envs])
    storage = RolloutStorage("rl", num_envs, steps, obs, [2])
    for _ in range(steps):
        step = RolloutStorage.Transition()
        step.observations = obs.apply(lambda t: torch.randn(t.shape, generator=gen))
        step.actions, step.rewards = torch.randn(num_envs, 2, generator=gen), torch.randn(num_envs, generator=gen)
        step.dones = torch.zeros(num_envs)
        step.values = torch.randn(num_envs, 1, generator=gen)
        step.actions_log_prob = torch.randn(num_envs, generator=gen)
        step.distribution_params = (torch.randn(num_envs, 2, generator=gen), torch.rand(num_envs, 2, generator=gen))
        storage.add_transition(step)
    storage.returns.normal_(generator=gen)
    storage.advantages.normal_(generator=gen)
    return storage


def test_mini_batches_gathered_once_are_rsl_rls_batches_bit_for_bit():
    from mapl.training.minibatches import gathered_once

    storage = _filled_storage()
    torch.manual_seed(11)
    theirs = list(storage.mini_batch_generator(num_mini_batches=4, num_epochs=3))
    torch.manual_seed(11)
    ours = list(gathered_once(storage, num_mini_batches=4, num_epochs=3))
    assert len(ours) == len(theirs) == 12
    fields = ("actions", "values", "advantages", "returns", "old_actions_log_prob")
    for mine, rsl in zip(ours, theirs, strict=True):
        assert set(mine.observations.keys()) == {"policy", "critic"}
        for key in ("policy", "critic"):
            assert torch.equal(mine.observations[key], rsl.observations[key])
        for name in fields:
            assert torch.equal(getattr(mine, name), getattr(rsl, name)), name
        for a, b in zip(mine.old_distribution_params, rsl.old_distribution_params, strict=True):
            assert torch.equal(a, b)
    with pytest.raises(ValueError, match="num_mini_batches"):
        next(gathered_once(storage, num_mini_batches=31))


def test_the_trainer_gathers_mini_batches_once_per_update(tmp_path):
    from mapl.cli import build_parser
    from mapl.sim.locomotion import LocomotionEnv
    from mapl.training.cli import build_run_config
    from mapl.training.minibatches import gathered_once
    from mapl.training.trainer import Trainer

    config = build_run_config(build_parser().parse_args(["train", "--method", "expert", *SMALL]))
    trainer = Trainer(tmp_path / "run", config, LocomotionEnv(config.env_config(), seed=1))
    assert trainer.runner.alg.storage.mini_batch_generator.__func__ is gathered_once
