"""Export a trained run's policy for deployment: ONNX, TorchScript and ``policy_spec.json``.

The exported graphs are RSL-RL's deterministic actor (observation normaliser, MLP, distribution mean): they
map the concatenated observation of the actor's groups to the raw actions, exactly as the PyTorch inference
policy does. Everything the env does around the policy (observation scales and clipping, action clipping,
the PD targets) is not in the graph; ``policy_spec.json`` describes it for the robot-side code.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import inspect
import json
import logging
import os
import warnings
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch
from tensordict import TensorDict

import mapl
from mapl.config.run import RunConfig
from mapl.errors import ConfigError, MaplError
from mapl.files import check_output_folder
from mapl.sim.config import JOINT_NAMES
from mapl.sim.locomotion import NUM_JOINTS, LocomotionEnv
from mapl.training import run_dir as rd
from mapl.training.checkpoints import load_into_runner, read_checkpoint

EXPORT_DIR = "export"
ONNX_FILE = "policy.onnx"
TORCHSCRIPT_FILE = "policy.pt"
SPEC_FILE = "policy_spec.json"
SPEC_FORMAT = "mapl-policy-spec"
SPEC_VERSION = 1
DEFAULT_OPSET = 18  # the torch.export-based exporter's lowest native opset; onnxruntime >= 1.14 runs it
INPUT_NAME, OUTPUT_NAME = "obs", "actions"
VERIFY_TOLERANCE = 1e-4

# Proprioceptive terms of LocomotionEnv._compute_observations, in order: (name, size, unit, description).
# Their scales and noise are read from the env (``obs_scale``, ``noise_vec``); tests rebuild the env's
# observations from the spec, so a change in locomotion.py that this table misses fails there.
_PROPRIO_TERMS: tuple[tuple[str, int, str, str], ...] = (
    ("base_lin_vel", 3, "m/s", "base linear velocity in the base frame (x forward, y left, z up)"),
    ("base_ang_vel", 3, "rad/s", "base angular velocity in the base frame (the IMU gyroscope)"),
    ("projected_gravity", 3, "1", "unit gravity vector (0, 0, -1) expressed in the base frame"),
    ("velocity_commands", 3, "m/s, m/s, rad/s", "commanded forward velocity, lateral velocity, yaw rate"),
    ("joint_pos", 12, "rad", "joint angles minus default_joint_angles (offset)"),
    ("joint_vel", 12, "rad/s", "joint velocities"),
    ("last_actions", 12, "1", "the previous policy output after clipping to +-actions.clip (unscaled)"),
)
_VECTOR_COMPONENTS = ["x", "y", "z"]
_COMMAND_COMPONENTS = ["lin_vel_x", "lin_vel_y", "ang_vel_yaw"]
# The height-scan term as LocomotionEnv computes it: clip(base_z - ground_z - offset, lo, hi) * scale, with
# offset and scale from the run's env config.
HEIGHT_SCAN_CLIP = (-1.0, 1.0)


@dataclass
class ExportResult:
    """Where the files went and what was exported."""

    out_dir: Path
    onnx: Path
    torchscript: Path
    spec: Path
    checkpoint: Path
    iteration: int
    obs_dim: int
    num_actions: int
    control_rate_hz: float
    onnx_max_abs_diff: float | None  # None: onnxruntime not installed, the ONNX graph was only checked
    torchscript_max_abs_diff: float


# ---------------------------------------------------------------------------------------------- inputs
def resolve_run(run_dir: Path, checkpoint: Path | None = None) -> tuple[Path, Path]:
    """(run folder, checkpoint file) with one-line errors for a missing folder, config.yaml or checkpoint.

    ``run_dir`` may also be a checkpoint file inside a run (``RUN/model_N.pt`` or ``RUN/checkpoints/latest.pt``).
    """
    run_dir = Path(run_dir)
    if run_dir.is_file() and checkpoint is None:
        checkpoint = run_dir
        candidates = (run_dir.parent, run_dir.parent.parent)
        run_dir = next((p for p in candidates if (p / rd.CONFIG_FILE).is_file()), run_dir.parent)
    if not run_dir.is_dir():
        raise MaplError(f"run folder not found: {run_dir}")
    if not (run_dir / rd.CONFIG_FILE).is_file():
        raise MaplError(f"{run_dir} is not a mapl run folder (no {rd.CONFIG_FILE})")
    if checkpoint is None:
        checkpoint = rd.latest_checkpoint(run_dir)
        if checkpoint is None:
            saves = sorted(run_dir.glob("model_*.pt"), key=_save_number)
            hint = f"; pass --checkpoint, e.g. {saves[-1]}" if saves else "; has its training finished an iteration?"
            raise MaplError(f"no checkpoint in {run_dir} (expected {rd.CHECKPOINT_DIR}/{rd.LATEST}){hint}")
    elif not Path(checkpoint).is_file():
        raise MaplError(f"checkpoint not found: {checkpoint}")
    return run_dir, Path(checkpoint)


def _save_number(path: Path) -> int:
    digits = path.stem.removeprefix("model_")
    return int(digits) if digits.isdigit() else -1


def make_spec_env(config: RunConfig) -> LocomotionEnv:
    """A one-robot env of the run's config: it fixes the observation layout and holds the simulated robot."""
    env_dict = dict(rd.env_config_to_dict(config.env), num_envs=1)
    env_dict["physics"] = dict(env_dict.get("physics") or {}, num_threads=1)
    return LocomotionEnv(rd.env_config_from_dict(env_dict), seed=0, device="cpu")


def load_actor(config: RunConfig, checkpoint: Path, env: LocomotionEnv) -> tuple[torch.nn.Module, int]:
    """The run's actor in eval mode with the checkpoint's weights, built as ``load_inference_policy`` builds it."""
    from rsl_rl.models import MLPModel
    from rsl_rl.runners import OnPolicyRunner

    with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):  # RSL-RL prints the networks
        runner = OnPolicyRunner(env, copy.deepcopy(config.train), log_dir=None, device="cpu")
    iteration = load_into_runner(runner, checkpoint, actor_only=True)
    actor = runner.get_inference_policy(device="cpu")
    # Recurrent and CNN actors take hidden states or images: their exports have other inputs than one obs row.
    if type(actor) is not MLPModel:
        raise MaplError(f"mapl export supports RSL-RL's MLPModel actors; this run's actor is {type(actor).__name__}")
    return actor, iteration


# ---------------------------------------------------------------------------------------------- spec
def _scale_value(values: np.ndarray) -> float | list[float]:
    """One number when all entries agree, else the list; rounded so 1.5 * 0.05 / 0.05 prints as 1.5."""
    values = np.round(np.asarray(values, dtype=np.float64), 12)
    return float(values[0]) if np.all(values == values[0]) else [float(v) for v in values]


def _group_terms(env: LocomotionEnv, group: str, start: int, prefix: str) -> list[dict[str, Any]]:
    """The observation terms of one group (``policy`` carries the sim noise, ``critic`` is clean)."""
    noisy = group == "policy" and env.cfg.noise.enabled
    joint_names = list(JOINT_NAMES)
    terms, offset = [], 0
    for name, size, unit, description in _PROPRIO_TERMS:
        sl = slice(offset, offset + size)
        scale = env.obs_scale[sl] if sl.stop <= len(env.obs_scale) else np.ones(size)
        if name == "velocity_commands":
            components = _COMMAND_COMPONENTS
        else:
            components = _VECTOR_COMPONENTS if size == 3 else joint_names
        term: dict[str, Any] = {
            "name": prefix + name,
            "group": group,
            "start": start + offset,
            "stop": start + offset + size,
            "size": size,
            "unit": unit,
            "scale": _scale_value(scale),
            "sim_noise": _scale_value(env.noise_vec[sl] / scale) if noisy else 0.0,
            "description": description,
            "components": components,
        }
        if name == "joint_pos":
            term["offset"] = [float(v) for v in env.default_dof_pos]
        terms.append(term)
        offset += size
    num_points = len(env.scan_points)
    if num_points:
        terms.append(
            {
                "name": prefix + "height_scan",
                "group": group,
                "start": start + offset,
                "stop": start + offset + num_points,
                "size": num_points,
                "unit": "m",
                "scale": env.cfg.height_scan_scale,
                "sim_noise": _scale_value(env.noise_vec[offset:] / env.cfg.height_scan_scale) if noisy else 0.0,
                "description": "base height above the terrain at the scan points, see observation.height_scan",
            }
        )
        offset += num_points
    if offset != env.num_obs:  # the table above no longer matches LocomotionEnv
        raise RuntimeError(f"observation layout has {offset} values but the env's observations have {env.num_obs}")
    return terms


def observation_spec(env: LocomotionEnv, groups: list[str] | tuple[str, ...] = ("policy",)) -> dict[str, Any]:
    """Layout of the exported model's input: the env groups the actor reads, concatenated in order."""
    unknown = [g for g in groups if g not in ("policy", "critic")]
    if unknown:
        raise MaplError(f"the actor reads observation groups {unknown} that the Go2 env does not provide")
    terms: list[dict[str, Any]] = []
    for group in groups:
        prefix = f"{group}." if len(groups) > 1 else ""
        terms += _group_terms(env, group, sum(t["size"] for t in terms), prefix)
    noise = env.cfg.noise
    spec: dict[str, Any] = {
        "dim": sum(t["size"] for t in terms),
        "dtype": "float32",
        "groups": list(groups),
        "formula": "obs[start:stop] = clip(scale * (value - offset), -clip, clip), offset 0 unless given",
        "clip": float(env.cfg.physics.clip_observations),
        "noise": {
            "applied_in_sim": bool(noise.enabled) and "policy" in groups,
            "distribution": "uniform in +-sim_noise (physical units) added to the policy group after clipping",
            "level": float(noise.level),
            "deploy": "add no noise on the robot: feed the measured values",
        },
        "terms": terms,
        "height_scan": None,
    }
    if len(env.scan_points):
        points = np.asarray(env.scan_points, dtype=np.float64)
        xs, ys = np.unique(points[:, 0]), np.unique(points[:, 1])
        grid = np.stack([g.ravel() for g in np.meshgrid(xs, ys, indexing="ij")], axis=1)
        first = next(t for t in terms if t["name"].endswith("height_scan"))
        spec["height_scan"] = {
            "start": first["start"],
            "stop": first["stop"],
            "num_points": len(points),
            "value": "clip(base_z - ground_z(point) - offset, clip[0], clip[1]) * scale",
            "offset": env.cfg.height_scan_offset,
            "clip": list(HEIGHT_SCAN_CLIP),
            "scale": env.cfg.height_scan_scale,
            "unit": "m",
            "frame": "base position in xy, turned by the base yaw only (no roll or pitch); x forward, y left",
            "x": [float(v) for v in xs],
            "y": [float(v) for v in ys],
            "order": "x-major: point k = (x[k // len(y)], y[k % len(y)])" if np.allclose(grid, points) else "points",
            "points": points.tolist(),
        }
    return spec


def _robot_joints(model: mujoco.MjModel) -> list[int]:
    ids = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    names = [model.joint(j).name for j in ids]
    if names != list(JOINT_NAMES):
        raise RuntimeError(f"the simulated robot's joints {names} differ from mapl's joint order {list(JOINT_NAMES)}")
    return ids


def action_spec(env: LocomotionEnv) -> dict[str, Any]:
    """What the actions mean: joint order, default angles, scale, clip, PD gains and limits of the sim robot."""
    physics, model = env.cfg.physics, env.model
    joints = _robot_joints(model)
    torque_limits: list[float | None] = []
    for j in joints:
        act = [a for a in range(model.nu) if model.actuator_trnid[a, 0] == j]
        if len(act) != 1 or not model.actuator_forcelimited[act[0]]:
            torque_limits.append(None)
        else:
            lo, hi = model.actuator_forcerange[act[0]]
            torque_limits.append(float(min(-lo, hi)))
    return {
        "dim": NUM_JOINTS,
        "joint_names": list(JOINT_NAMES),
        "default_joint_angles": [float(v) for v in env.default_dof_pos],
        "action_scale": float(physics.action_scale),
        "clip": float(physics.clip_actions),
        "target": "q_target = default_joint_angles + action_scale * clip(actions, -clip, clip)",
        "pd": {
            "kp": float(physics.kp),
            "kd": float(physics.kd),
            "law": "tau = kp * (q_target - q) - kd * dq, clipped to +-torque_limits",
            "sim_rate_hz": round(1.0 / physics.sim_dt, 9),
        },
        "torque_limits": torque_limits,
        "torque_limits_source": "actuator forcerange of the simulated model (mapl/assets/go2.xml)",
        "joint_limits": [[float(lo), float(hi)] for lo, hi in model.jnt_range[joints]],
        "unit": {"joint_angles": "rad", "torque_limits": "N m", "kp": "N m/rad", "kd": "N m s/rad"},
    }


def control_spec(env: LocomotionEnv) -> dict[str, Any]:
    """Control timing: the policy runs once every ``decimation`` physics steps."""
    physics = env.cfg.physics
    return {
        "rate_hz": round(1.0 / (physics.sim_dt * physics.decimation), 9),
        "policy_dt": round(physics.sim_dt * physics.decimation, 12),
        "sim_dt": float(physics.sim_dt),
        "decimation": int(physics.decimation),
    }


def commands_spec(env: LocomotionEnv) -> dict[str, Any]:
    """The command ranges the policy was trained on (outside them it extrapolates)."""
    c = env.cfg.commands
    return {
        "lin_vel_x": list(c.lin_vel_x),
        "lin_vel_y": list(c.lin_vel_y),
        "ang_vel_yaw": list(c.ang_vel_yaw),
        "zero_below": float(c.zero_below),
        "heading_command": bool(c.heading_command),
        "note": (
            "in heading mode the sim sets the yaw-rate command to clip(0.5 * wrap(heading_target - heading)); "
            "the policy itself only sees the yaw rate"
        ),
    }


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# ---------------------------------------------------------------------------------------------- export
def export_onnx(module: torch.nn.Module, obs_dim: int, path: Path, opset: int, metadata: dict[str, str]) -> None:
    """Write ``module`` (obs -> actions) as ONNX with a dynamic batch axis and check it with onnx.checker.

    The torch.export-based exporter (``dynamo=True``) is used: it is torch's default and maintained one, while
    the TorchScript-based exporter is deprecated and due for removal. The actor is a plain MLP without
    control flow, so torch.export captures it whole; the result is verified against PyTorch afterwards.
    """
    import onnx

    # torch.export specialises dimensions of size 0 and 1, so the example batch has 2 rows.
    example = (torch.zeros(2, obs_dim),)
    batch = torch.export.Dim("batch", min=1)
    tmp = path.with_name(path.name + ".tmp")
    registry_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registry_log.level
    registry_log.setLevel(logging.ERROR)  # "torchvision is not installed" notices, irrelevant here
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(
                module,
                example,
                str(tmp),
                input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME],
                dynamic_shapes=({0: batch},),
                opset_version=opset,
                dynamo=True,
                external_data=False,
                verbose=False,
            )
    except Exception as exc:  # the exporter raises many types; the first line names the problem
        tmp.unlink(missing_ok=True)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise MaplError(f"ONNX export at opset {opset} failed: {type(exc).__name__}: {first}") from None
    finally:
        registry_log.setLevel(level)
    model = onnx.load(str(tmp))
    onnx.helper.set_model_props(model, metadata)
    onnx.save(model, str(tmp))
    onnx.checker.check_model(str(tmp), full_check=True)
    os.replace(tmp, path)


def export_torchscript(module: torch.nn.Module, path: Path) -> None:
    """Write ``module`` as TorchScript (``torch.jit.script``: no batch size is baked in, unlike tracing)."""
    tmp = path.with_name(path.name + ".tmp")
    with warnings.catch_warnings():
        # TorchScript is deprecated in recent torch, but it is what libtorch C++ deploy code loads.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(module).save(str(tmp))
    os.replace(tmp, path)


def _reference_actions(actor: torch.nn.Module, obs: torch.Tensor, group_dims: list[int]) -> torch.Tensor:
    groups = dict(zip(actor.obs_groups, torch.split(obs, group_dims, dim=1), strict=True))
    with torch.inference_mode():
        return actor(TensorDict(groups, batch_size=[obs.shape[0]]))


def verify_exports(
    actor: torch.nn.Module, onnx_path: Path, ts_path: Path, group_dims: list[int], seed: int = 0
) -> tuple[float | None, float]:
    """Max |difference| to the PyTorch actor of the ONNX model (None without onnxruntime) and of TorchScript."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(64, sum(group_dims), generator=gen) * 2.0
    ref = _reference_actions(actor, obs, group_dims).numpy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        ts = torch.jit.load(str(ts_path), map_location="cpu")
    with torch.inference_mode():
        ts_diff = float(np.abs(ts(obs).numpy() - ref).max())
    try:
        import onnxruntime as ort
    except ImportError:
        return None, ts_diff
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    onnx_diff = float(np.abs(session.run([OUTPUT_NAME], {INPUT_NAME: obs.numpy()})[0] - ref).max())
    return onnx_diff, ts_diff


def export_policy(
    run_dir: Path, out: Path | None = None, checkpoint: Path | None = None, opset: int | None = None
) -> ExportResult:
    """Export a run's policy to ``out`` (default ``RUN/export``): ONNX, TorchScript and the JSON spec."""
    opset = DEFAULT_OPSET if opset is None else int(opset)
    if opset < DEFAULT_OPSET:
        raise ConfigError(f"--opset must be {DEFAULT_OPSET} or newer (the torch.export-based exporter), got {opset}")
    run, ckpt = resolve_run(run_dir, checkpoint)
    out = check_output_folder(out if out is not None else run / EXPORT_DIR, "--out")
    config = rd.load_config(run)
    data = read_checkpoint(ckpt)
    env = make_spec_env(config)
    try:
        actor, iteration = load_actor(config, ckpt, env)
        groups = list(actor.obs_groups)
        obs = observation_spec(env, groups)
        if obs["dim"] != actor.obs_dim:
            raise MaplError(f"{ckpt} expects {actor.obs_dim} observations but the run's env gives {obs['dim']}")
        spec = {
            "format": SPEC_FORMAT,
            "format_version": SPEC_VERSION,
            "mapl_version": mapl.__version__,
            "exported_at": datetime.now(UTC).isoformat(timespec="seconds"),
            "source": {
                "run_dir": str(run.resolve()),
                "checkpoint": str(ckpt.resolve()),
                "checkpoint_sha256": _sha256(ckpt),
                "iteration": iteration,
                "env_steps": (data.get("infos") or {}).get("env_steps"),
                "method": config.method,
                "terrain": env.cfg.terrain,
                "seed": config.seed,
            },
            "model": {
                "files": {"onnx": ONNX_FILE, "torchscript": TORCHSCRIPT_FILE},
                "input": {"name": INPUT_NAME, "shape": ["batch", obs["dim"]], "dtype": "float32"},
                "output": {"name": OUTPUT_NAME, "shape": ["batch", NUM_JOINTS], "dtype": "float32"},
                "onnx_opset": opset,
                "contents": "observation normaliser (if any), MLP, distribution mean: deterministic actions",
                "obs_normalization": bool(actor.obs_normalization),
                "hidden_dims": list(config.train.get("actor", {}).get("hidden_dims", [])),
                "activation": config.train.get("actor", {}).get("activation"),
                "torch_version": torch.__version__,
            },
            "observation": obs,
            "actions": action_spec(env),
            "control": control_spec(env),
            "commands": commands_spec(env),
        }
        out.mkdir(parents=True, exist_ok=True)
        onnx_path, ts_path, spec_path = out / ONNX_FILE, out / TORCHSCRIPT_FILE, out / SPEC_FILE
        metadata = {
            "mapl_version": mapl.__version__,
            "checkpoint": str(ckpt.resolve()),
            "iteration": str(iteration),
            "spec": SPEC_FILE,
        }
        # rsl-rl-lib 5.5.1 takes as_onnx(verbose), 5.5.2 takes no argument
        takes_verbose = "verbose" in inspect.signature(actor.as_onnx).parameters
        onnx_model = actor.as_onnx(verbose=False) if takes_verbose else actor.as_onnx()
        export_onnx(onnx_model.eval(), obs["dim"], onnx_path, opset, metadata)
        export_torchscript(actor.as_jit().eval(), ts_path)
        group_dims = [env.num_obs] * len(groups)
        onnx_diff, ts_diff = verify_exports(actor, onnx_path, ts_path, group_dims)
    finally:
        env.close()
    for label, diff in (("ONNX", onnx_diff), ("TorchScript", ts_diff)):
        if diff is not None and not diff <= VERIFY_TOLERANCE:
            raise MaplError(f"the exported {label} model differs from the PyTorch policy (max |diff| {diff:.3g})")
    spec["model"]["verification"] = {
        "random_obs_rows": 64,
        "onnxruntime_max_abs_diff": onnx_diff,
        "torchscript_max_abs_diff": ts_diff,
    }
    rd.write_atomic(spec_path, json.dumps(spec, indent=2) + "\n")
    return ExportResult(
        out_dir=out,
        onnx=onnx_path,
        torchscript=ts_path,
        spec=spec_path,
        checkpoint=ckpt,
        iteration=iteration,
        obs_dim=obs["dim"],
        num_actions=NUM_JOINTS,
        control_rate_hz=spec["control"]["rate_hz"],
        onnx_max_abs_diff=onnx_diff,
        torchscript_max_abs_diff=ts_diff,
    )
