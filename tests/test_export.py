"""``mapl export``: ONNX and TorchScript act like the PyTorch policy; the spec describes the env's observations."""

from __future__ import annotations

import contextlib
import io
import json
import shutil

import numpy as np
import onnx
import pytest
import torch

from mapl.cli import main
from mapl.export.policy_export import observation_spec
from mapl.sim.config import JOINT_NAMES
from mapl.sim.locomotion import LocomotionEnv, make_vec_env
from mapl.training import run_dir as rd
from mapl.training.checkpoints import load_inference_policy

from .tiny_runs import TINY_PPO

ort = pytest.importorskip("onnxruntime")
# TorchScript is deprecated in recent torch but is still the format libtorch deploy code loads.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A one-iteration run whose actor normalises its observations (so the normaliser must be exported)."""
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("export") / "run"
    args = ["train", "--iterations", "1", "--out", str(path), *TINY_PPO, "--set", "train.actor.obs_normalization=true"]
    assert main(args) == 0
    return path


@pytest.fixture(scope="module")
def exported(run):
    """The default export of ``run`` and what the command printed."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["export", str(run)]) == 0
    return run / "export", printed.getvalue()


def make_env(run, num_envs=8, **overrides) -> LocomotionEnv:
    env_dict = dict(rd.env_config_to_dict(rd.load_config(run).env), num_envs=num_envs)
    env_dict["physics"] = dict(env_dict["physics"], num_threads=1)
    for key, value in overrides.items():
        env_dict[key] = dict(env_dict[key], **value)
    return LocomotionEnv(rd.env_config_from_dict(env_dict), seed=3)


def real_observations(env, policy, steps=5) -> torch.Tensor:
    obs, rows = env.get_observations(), []
    for _ in range(steps):
        rows.append(obs["policy"].clone())
        obs, _, _, _ = env.step(policy(obs))
    return torch.cat(rows)


def test_onnx_and_torchscript_match_the_pytorch_policy(run, exported):
    exported, printed = exported
    assert all(str(exported / name) in printed for name in ("policy.onnx", "policy.pt", "policy_spec.json"))
    normaliser_mean = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)["actor_state_dict"]
    assert normaliser_mean["obs_normalizer._mean"].abs().max() > 0  # the normaliser is not the identity

    model = onnx.load(str(exported / "policy.onnx"))
    onnx.checker.check_model(model)
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["actions"]
    assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param  # dynamic batch axis

    env = make_env(run)
    try:
        policy = load_inference_policy(run, env)
        obs = torch.cat([real_observations(env, policy), torch.randn(32, env.num_obs) * 3.0])
        obs = obs.to(torch.float32)
        expected = policy({"policy": obs}).numpy()
    finally:
        env.close()
    session = ort.InferenceSession(str(exported / "policy.onnx"), providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(["actions"], {"obs": obs.numpy()})[0], expected, atol=1e-5, rtol=0)
    np.testing.assert_allclose(session.run(["actions"], {"obs": obs[:1].numpy()})[0], expected[:1], atol=1e-5, rtol=0)
    scripted = torch.jit.load(str(exported / "policy.pt"))
    with torch.inference_mode():
        np.testing.assert_allclose(scripted(obs).numpy(), expected, atol=1e-5, rtol=0)
        np.testing.assert_allclose(scripted(obs[:1]).numpy(), expected[:1], atol=1e-5, rtol=0)


def test_spec_describes_the_deployed_policy(run, exported):
    spec = json.loads((exported[0] / "policy_spec.json").read_text())
    env = make_env(run, num_envs=1)
    try:
        width = env.get_observations()["policy"].shape[1]
    finally:
        env.close()
    obs = spec["observation"]
    assert obs["dim"] == width == spec["model"]["input"]["shape"][1] == 48
    assert obs["terms"][0]["start"] == 0 and obs["terms"][-1]["stop"] == width
    assert all(a["stop"] == b["start"] for a, b in zip(obs["terms"], obs["terms"][1:], strict=False))
    assert obs["noise"]["applied_in_sim"] and obs["height_scan"] is None and obs["clip"] == 100.0
    assert spec["model"]["obs_normalization"] is True
    act = spec["actions"]
    assert act["dim"] == 12 and act["joint_names"] == list(JOINT_NAMES) and len(act["default_joint_angles"]) == 12
    assert act["pd"]["kp"] == 20.0 and act["pd"]["kd"] == 0.5 and act["action_scale"] == 0.25
    assert act["torque_limits"][:3] == [23.7, 23.7, 35.55]
    assert spec["control"] == {"rate_hz": 50.0, "policy_dt": 0.02, "sim_dt": 0.005, "decimation": 4}
    assert spec["source"]["checkpoint"] == str((run / "checkpoints" / "latest.pt").resolve())
    assert spec["source"]["iteration"] == 0 and spec["mapl_version"]


def rebuild_observations(env: LocomotionEnv, spec: dict) -> np.ndarray:
    """The env's clean observations computed from its state and nothing but the spec's layout."""
    raw = {
        "base_lin_vel": env.base_lin_vel,
        "base_ang_vel": env.base_ang_vel,
        "projected_gravity": env.projected_gravity,
        "velocity_commands": env.commands[:, :3],
        "joint_pos": env.dof_pos,
        "joint_vel": env.dof_vel,
        "last_actions": env.actions,
    }
    out = np.zeros((env.num_envs, spec["dim"]))
    for term in spec["terms"]:
        if term["name"] == "height_scan":
            continue
        value = raw[term["name"]] - np.asarray(term.get("offset", 0.0))
        out[:, term["start"] : term["stop"]] = np.asarray(term["scale"]) * value
    scan = spec["height_scan"]
    if scan is not None:
        points = np.asarray(scan["points"])
        ny = len(scan["y"])
        assert np.allclose(points, [(scan["x"][k // ny], scan["y"][k % ny]) for k in range(len(points))])
        ground = env.terrain.sample_heights(env.base_pos[:, :2], env.yaw, points)
        value = np.clip(env.base_pos[:, 2:3] - ground - scan["offset"], *scan["clip"])
        out[:, scan["start"] : scan["stop"]] = scan["scale"] * value
    return np.clip(out, -spec["clip"], spec["clip"])


def test_spec_layout_rebuilds_the_env_observations(run):
    env = make_env(run, noise={"enabled": False})
    try:
        policy = load_inference_policy(run, env)
        real_observations(env, policy, steps=3)
        spec = observation_spec(env)
        np.testing.assert_allclose(rebuild_observations(env, spec), env.get_observations()["critic"], atol=1e-5)
    finally:
        env.close()
    grid = {"terrain_grid.num_cols": 2, "terrain_grid.border_size": 5, "physics.num_threads": 1, "noise.enabled": False}
    for scan in ({}, {"height_scan_offset": 0.3, "height_scan_scale": 1.0}):  # Legged Gym's term, then another
        stairs = make_vec_env("stairs", 2, **grid, **scan)
        try:
            stairs.step(torch.zeros(2, 12))
            spec = observation_spec(stairs)
            assert spec["dim"] == stairs.num_obs == 48 + 187 and spec["height_scan"]["num_points"] == 187
            assert spec["height_scan"]["offset"] == scan.get("height_scan_offset", 0.5)
            np.testing.assert_allclose(rebuild_observations(stairs, spec), stairs.get_observations()["critic"],
                                       atol=1e-5)  # fmt: skip
        finally:
            stairs.close()


def test_export_with_a_chosen_checkpoint_and_folder(run, tmp_path, capsys):
    out = tmp_path / "deploy"
    assert main(["export", str(run), "--checkpoint", str(run / "model_0.pt"), "--out", str(out)]) == 0
    assert str(out / "policy.pt") in capsys.readouterr().out
    spec = json.loads((out / "policy_spec.json").read_text())
    assert spec["source"]["checkpoint"] == str((run / "model_0.pt").resolve())
    assert {p.name for p in out.iterdir()} == {"policy.onnx", "policy.pt", "policy_spec.json"}


def test_export_refuses_folders_without_checkpoint_or_config(run, tmp_path, capsys):
    no_ckpt = tmp_path / "untrained"
    no_ckpt.mkdir()
    shutil.copy(run / "config.yaml", no_ckpt / "config.yaml")
    assert main(["export", str(no_ckpt)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no checkpoint" in err and str(no_ckpt) in err and len(err.splitlines()) == 1
    assert not (no_ckpt / "export").exists()

    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["export", str(empty)]) == 2
    assert "no config.yaml" in capsys.readouterr().err

    assert main(["export", str(run), "--checkpoint", str(tmp_path / "missing.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nowhere")]) == 2
    assert "run folder not found" in capsys.readouterr().err
