"""Evaluation of a trained policy: the paper's tracking rewards, the forward-velocity error sweep and the
posture samples (base height offset, roll and pitch at random steps: the paper's Fig. 7)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDict

from mapl.sim.arrays import host
from mapl.sim.locomotion import LocomotionEnv

Policy = Callable[[TensorDict], torch.Tensor]


def tracking_rewards(env: LocomotionEnv, policy: Policy, steps: int) -> dict[str, float]:
    """Mean per-step tracking kernels (exp(-err^2 / 0.25)) under the env's random commands, plus posture.

    On uneven terrains the difficulty-weighted versions ``r * (d + 1) / D_max`` are reported too. Posture
    (base height above the terrain, roll, pitch) is averaged over steps where the xy command is non-zero.
    """
    num_rows = env.cfg.terrain_grid.num_rows
    lin, ang, lin_w, ang_w, height, roll, pitch = ([] for _ in range(7))
    obs = env.get_observations()
    for _ in range(steps):
        obs, _, _, _ = env.step(policy(obs))
        weight = (env.terrain_levels + 1) / num_rows if env.terrain is not None else np.ones(env.num_envs)
        step_lin, step_ang = host(env.metrics["lin_vel_tracking"]), host(env.metrics["ang_vel_tracking"])
        lin.append(step_lin)
        ang.append(step_ang)
        lin_w.append(step_lin * weight)
        ang_w.append(step_ang * weight)
        moving = np.linalg.norm(env.state_record["commands"][:, :2], axis=1) > 0.2
        height.append(np.where(moving, env.state_record["base_height"], np.nan))
        roll.append(np.where(moving, env.state_record["roll"], np.nan))
        pitch.append(np.where(moving, env.state_record["pitch"], np.nan))
    out = {
        "lin_vel_tracking": float(np.mean(lin)),
        "ang_vel_tracking": float(np.mean(ang)),
        "lin_vel_tracking_weighted": float(np.mean(lin_w)),
        "ang_vel_tracking_weighted": float(np.mean(ang_w)),
        "walking_base_height_mean": float(np.nanmean(height)),
        "walking_base_height_std": float(np.nanstd(height)),
        "walking_abs_roll_mean": float(np.nanmean(np.abs(roll))),
        "walking_abs_pitch_mean": float(np.nanmean(np.abs(pitch))),
    }
    if env.terrain is not None:
        out["terrain_level_mean"] = float(env.terrain_levels.mean())
    return out


def velocity_error_sweep(
    env: LocomotionEnv, policy: Policy, commands: list[float], steps: int = 500, interval: int = 20
) -> list[dict[str, float]]:
    """Forward-velocity error at fixed forward commands (the paper's velocity-error figure).

    For each command v (vy = 0, heading 0) every env is reset and rolled out ``steps`` steps; the base
    forward velocity is averaged over consecutive ``interval``-step windows and the error is the mean
    |window average - v| over windows and envs.
    """
    rows = []
    for v in commands:
        env.fix_commands(float(v), 0.0, 0.0)
        obs = env.reset()
        vx = np.zeros((steps, env.num_envs))
        for t in range(steps):
            obs, _, _, _ = env.step(policy(obs))
            vx[t] = env.state_record["base_lin_vel"][:, 0]
        windows = vx[: steps - steps % interval].reshape(-1, interval, env.num_envs).mean(axis=1)
        err = np.abs(windows - v)
        rows.append(
            {
                "command": float(v),
                "mean_vx": float(windows.mean()),
                "abs_error_mean": float(err.mean()),
                "abs_error_std": float(err.mean(axis=0).std()),
            }
        )
    env.fixed_command = None
    return rows


def terrain_level_success(env: LocomotionEnv, policy: Policy, levels: list[int], steps: int) -> list[dict[str, float]]:
    """Per fixed terrain level: the share of envs that do not fall within ``steps`` steps, and the tracking.

    Every env is reset onto difficulty row ``level`` (keeping its column) under the env's random commands;
    only each env's first episode counts. Tracking is the mean per-step kernel over the steps each env was
    up (not difficulty-weighted: the level is fixed). Build ``env`` with the curriculum off.
    """
    rows = []
    for level in levels:
        obs = env.reset_to_level(int(level))
        active = np.ones(env.num_envs, dtype=bool)  # still in its first episode
        fell = np.zeros(env.num_envs, dtype=bool)
        lin, ang, up_steps = (np.zeros(env.num_envs) for _ in range(3))
        for _ in range(steps):
            obs, _, dones, extras = env.step(policy(obs))
            lin += np.where(active, host(env.metrics["lin_vel_tracking"]), 0.0)
            ang += np.where(active, host(env.metrics["ang_vel_tracking"]), 0.0)
            up_steps += active
            done, time_out = dones.cpu().numpy(), extras["time_outs"].cpu().numpy()
            fell |= active & done & ~time_out
            active &= ~done
            if not active.any():
                break
        rows.append(
            {
                "level": int(level),
                "success": float(1.0 - fell.mean()),
                "lin_vel_tracking": float(lin.sum() / up_steps.sum()),
                "ang_vel_tracking": float(ang.sum() / up_steps.sum()),
            }
        )
    return rows


#: Reference height of the posture offsets: the stability objective's target base height (m).
POSTURE_TARGET_HEIGHT = 0.34


def posture_samples(
    env: LocomotionEnv, policy: Policy, samples: int = 20, steps: int = 200, seed: int = 0
) -> dict[str, list[float]]:
    """Base height offset (from 0.34 m), roll and pitch of every env at ``samples`` random steps of a
    ``steps``-step rollout from a fresh reset under random commands (the paper: 20 steps in 16 plane envs)."""
    rng = np.random.default_rng(seed)
    chosen = set(rng.choice(steps, size=min(samples, steps), replace=False).tolist())
    height, roll, pitch = [], [], []
    obs = env.reset()
    for t in range(steps):
        obs, _, _, _ = env.step(policy(obs))
        if t in chosen:
            rec = env.state_record
            height.append(rec["base_height"] - POSTURE_TARGET_HEIGHT)
            roll.append(rec["roll"].copy())
            pitch.append(rec["pitch"].copy())
    as_list = lambda parts: np.concatenate(parts).astype(float).round(5).tolist()  # noqa: E731
    return {"height_offset": as_list(height), "roll": as_list(roll), "pitch": as_list(pitch)}
