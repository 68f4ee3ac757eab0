"""The batched Go2 locomotion env: N independent robots, as an RSL-RL VecEnv.

One physics call per policy step advances every env by ``decimation`` substeps (``sim/physics.py``: C
MuJoCo's ``mujoco.rollout`` on a persistent thread pool, or MuJoCo Warp); everything else (observations,
rewards, terminations, resets, commands) is array arithmetic over the whole batch: numpy beside C MuJoCo, torch
on the physics device beside MuJoCo Warp (``sim/arrays.py``), the same code. Random draws (resets, commands,
pushes) are numpy's on the host for both and cross as small arrays; the host reads two flag vectors per step
(faults, dones) to find the envs to reset. Legged Gym's task conventions throughout (see docs/environment.md).
The order inside ``step``:

1. clip actions, PD targets ``q0 + 0.25 a``, physics substeps;
2. read the new state and sensors; detect simulation faults;
3. terminations (base contact, roll/pitch, faults) and time-outs;
4. the state record (terminal states included); reward: the expert terms (always computed and logged)
   with the commands that were active during the step, or a learned reward replacing them;
5. terminal observations;
6. curriculum and reset of finished envs; command resampling and heading; pushes;
7. observations.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import mujoco
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from mapl.continuation import (
    ContinuationMismatch,
    carried,
    check_range,
    generator_state,
    restore,
    restored,
    set_generator_state,
)
from mapl.errors import ConfigError
from mapl.rewards.expert import ExpertReward, tracking_ang_vel, tracking_lin_vel
from mapl.sim import state_record as sr
from mapl.sim.arrays import ARRAY_KINDS, Array, ArraySpace, fill_masked, fill_rows, host, norm, skip_uniform_draws
from mapl.sim.config import DEFAULT_JOINT_ANGLES, EnvConfig, make_env_config
from mapl.sim.device_record import DeviceRecord
from mapl.sim.physics import ST_QPOS, ST_QVEL, ST_TIME, make_physics
from mapl.sim.rotations import euler_rpy, rotate, rotate_inverse, wrap_to_pi
from mapl.sim.scene import SENSORS, build_model, set_ground_friction
from mapl.sim.terrain import Terrain, assign_tiles, column_types, scan_points, update_levels

NUM_JOINTS = 12
QPOS_BASE, QPOS_JOINTS = slice(0, 7), slice(7, 19)
QVEL_BASE, QVEL_JOINTS = slice(0, 6), slice(6, 18)
# mjSTATE_FULLPHYSICS layout for this model: [time, qpos (19), qvel (18)]
ROLLOUT_CLOCK = 100.0  # every rollout starts at this sim time; MuJoCo's own reset after a fault sets it to 0
MAX_FINITE_QVEL = 1e3
# columns of the proprioceptive blocks: lin vel, ang vel, gravity, commands, joint pos, joint vel
OBS_SLICES = ((0, 3), (3, 6), (6, 9), (9, 12), (12, 24), (24, 36))


def resolve_device(device: str) -> torch.device:
    """Validate a torch device string with a clear error."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ConfigError(f"invalid device {device!r}: {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {device!r} requested but CUDA is not available on this machine")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"unsupported device {device!r}: use 'cpu' or 'cuda[:N]'")
    if dev.type == "cuda" and dev.index is None:  # one index for torch and Warp, whose "cuda" may differ
        dev = torch.device("cuda", torch.cuda.current_device())
    return dev


class LocomotionEnv(VecEnv):
    """Legged Gym's Go2 velocity-tracking task on MuJoCo, batched, with auto-reset."""

    def __init__(self, cfg: EnvConfig, seed: int = 0, device: str = "cpu", arrays: str = "auto"):
        """``arrays``: the namespace of the env's arithmetic ("auto": numpy for C MuJoCo, torch on the device
        for Warp; "torch" also runs C MuJoCo's env on CPU tensors, to test that both give the same numbers)."""
        self.cfg = cfg
        self.device = resolve_device(device)
        self.arr = _array_space(arrays, cfg.physics.backend, self.device)
        self.num_envs = n = cfg.num_envs
        self.num_actions = NUM_JOINTS
        self.max_episode_length = cfg.max_episode_length
        self.dt = cfg.policy_dt
        self.seed = seed
        self.rng = np.random.default_rng(seed)

        self._build_world()
        self._allocate(n)
        self.reward_fn = ExpertReward(cfg.rewards.scales, self.dt, cfg.rewards.only_positive_rewards)
        self.step_faults = np.zeros(self.num_envs, bool)  # envs whose physics faulted on the last step
        self.fixed_command: tuple[float, float, float] | None = None  # set by fix_commands()
        self.step_hooks: list = []  # callables(env) run at the end of every step (trainers, recorders)
        self.reset()

    # ------------------------------------------------------------------------------------------ setup
    def _build_world(self) -> None:
        cfg = self.cfg
        self.terrain = None if cfg.terrain == "plane" else Terrain(cfg.terrain_grid, seed=self.rng)
        base_model = build_model(cfg.physics, self.terrain)
        dr = cfg.domain_rand
        num_models = min(max(1, dr.num_friction_models), self.num_envs) if dr.randomize_friction else 1
        frictions = self.rng.uniform(*dr.friction_range, size=num_models) if dr.randomize_friction else [1.0]
        self.model_pool = []
        for mu in frictions:
            model = base_model if not self.model_pool else copy.copy(base_model)
            set_ground_friction(model, float(mu))
            self.model_pool.append(model)
        self.pool_friction = np.asarray(frictions, dtype=np.float64)
        self.env_model = self.rng.permutation(np.arange(self.num_envs) % num_models)
        self.models = [self.model_pool[i] for i in self.env_model]
        self.model = base_model
        self.physics = make_physics(cfg.physics.backend, base_model, self.models, self.pool_friction[self.env_model],
                                    cfg.physics.num_threads, cfg.physics.decimation, str(self.device),
                                    self.arr.is_torch)  # fmt: skip
        self.nstate = mujoco.mj_stateSize(base_model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        if self.nstate != 38:
            raise RuntimeError(f"unexpected state size {self.nstate}")
        self.default_dof_pos_host = np.asarray(DEFAULT_JOINT_ANGLES, dtype=np.float64)
        self.default_dof_pos = self.arr.asarray(self.default_dof_pos_host)
        jnt_range = base_model.jnt_range[1 : 1 + NUM_JOINTS]
        mid, half = jnt_range.mean(axis=1), 0.5 * (jnt_range[:, 1] - jnt_range[:, 0])
        soft = half * cfg.rewards.soft_dof_pos_limit
        self.dof_limits = jnt_range.copy()
        self.soft_dof_limits = self.arr.asarray(np.stack([mid - soft, mid + soft], axis=1))
        self.scan_points = scan_points() if cfg.height_scan else np.zeros((0, 2))
        if self.terrain is not None:
            grid = cfg.terrain_grid
            self.column_codes = column_types(cfg.terrain, grid.num_cols)
        self.num_obs = 48 + len(self.scan_points)
        self._obs_buffer = self.arr.zeros((self.num_envs, self.num_obs))
        self._gravity = self.arr.asarray(np.broadcast_to([0.0, 0.0, -1.0], (self.num_envs, 3)))
        self._forward = self.arr.asarray(np.broadcast_to([1.0, 0.0, 0.0], (self.num_envs, 3)))
        placeholder = base_model.qpos0.copy()  # a faulted env's state until its reset in the same step
        placeholder[2] = cfg.physics.init_base_height
        self._qpos_placeholder = self.arr.asarray(placeholder)
        self._scan_points = self.arr.asarray(self.scan_points)  # on the device once, not at every step

    def _allocate(self, n: int) -> None:
        d, z = self.cfg.physics.decimation, self.arr.zeros
        self.state = z((n, self.nstate))
        self.ctrl = z((n, d, NUM_JOINTS))
        self.sensor = z((n, self.model.nsensordata))
        self.actions = z((n, NUM_JOINTS))
        self.last_actions = z((n, NUM_JOINTS))
        self.dof_vel = z((n, NUM_JOINTS))
        self.last_dof_vel = z((n, NUM_JOINTS))
        self.commands = z((n, 4))  # vx, vy, yaw rate, heading
        self.feet_air_time = z((n, 4))
        self.last_contacts = z((n, 4), dtype=bool)
        self.air_time_at_touchdown = z((n, 4))
        self.first_contact = z((n, 4), dtype=bool)
        self.episode_length = np.zeros(n, dtype=np.int64)  # host: resets and command resampling are found there
        self.episode_step = self._counters_in_space()
        self.episode_sums = {name: z(n) for name in self.reward_term_names()}
        # terrain tiles: host arrays (the curriculum runs there), mirrored in the env's space (_mirror_tiles)
        self.terrain_levels = np.zeros(n, dtype=np.int64)
        self.terrain_cols = np.zeros(n, dtype=np.int64)
        self.env_origins = np.zeros((n, 3))
        self.terrain_types = np.zeros(n, dtype=np.int16)
        self.level_mirror, self.type_mirror = z(n, dtype=np.int64), z(n, dtype=np.int16)
        self.common_step_counter = 0
        self.fault_count = 0
        self.record = DeviceRecord(n, self.arr.device) if self.arr.is_torch else sr.empty_record(n)
        self.terminal_obs: TensorDict | None = None
        self.terminal_env_ids = np.zeros(0, dtype=np.int64)
        push_steps = self.cfg.domain_rand.push_interval_s / self.dt
        self.push_interval = max(1, int(math.ceil(push_steps)))
        self.resample_interval = max(1, int(self.cfg.commands.resampling_time_s / self.dt))
        self._init_noise_vec()
        self._mirror_tiles()

    def reward_term_names(self) -> list[str]:
        return [k for k, v in self.cfg.rewards.scales.items() if v != 0.0]

    def _init_noise_vec(self) -> None:
        nz = self.cfg.noise
        vec = np.zeros(self.num_obs)
        vec[0:3] = nz.lin_vel * 2.0
        vec[3:6] = nz.ang_vel * 0.25
        vec[6:9] = nz.gravity
        vec[12:24] = nz.dof_pos
        vec[24:36] = nz.dof_vel * 0.05
        vec[48:] = nz.height * self.cfg.height_scan_scale
        self.noise_vec = self.arr.asarray(vec * nz.level)
        self.obs_scale = self.arr.asarray(np.concatenate(
            [np.full(3, 2.0), np.full(3, 0.25), np.ones(3), [2.0, 2.0, 0.25], np.ones(12), np.full(12, 0.05)]
        ))  # fmt: skip
        # observation noise on a torch space is drawn there; numpy's generator skips the same number of draws so
        # that resets and commands stay the same as on the numpy env
        self.noise_gen = torch.Generator(self.arr.device).manual_seed(self.seed) if self.arr.is_torch else None

    # ------------------------------------------------------------------------------------------ VecEnv
    @property
    def episode_length_buf(self) -> torch.Tensor:
        return torch.from_numpy(self.episode_length.copy())

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # RSL-RL's init_at_random_ep_len writes random lengths here to desynchronise time-outs.
        self.episode_length[:] = np.asarray(value.cpu(), dtype=np.int64)
        self.episode_step = self._counters_in_space()

    def _counters_in_space(self) -> Array:
        """The episode-step counters in the env's space: numpy's are the host counters themselves; torch's are a
        copy, kept in step by the env (on the CPU, a tensor made from the host array would share its memory)."""
        steps = self.arr.asarray(self.episode_length)
        return self.arr.copy(steps) if self.arr.is_torch else steps

    def get_observations(self) -> TensorDict:
        return self.obs_buf

    def reset(self) -> TensorDict:
        """Reset every env (new episode, new commands) and return the observations."""
        if self.terrain is not None:
            grid = self.cfg.terrain_grid
            self._place_on_tiles(*assign_tiles(self.num_envs, grid.num_cols, self.rng, self.cfg.max_init_level,
                                               grid.num_rows))  # fmt: skip
        return self._reset_all()

    def _place_on_tiles(self, levels: np.ndarray, cols: np.ndarray) -> None:
        self.terrain_levels[:], self.terrain_cols[:] = levels, cols
        self.terrain_types[:] = self.column_codes[self.terrain_cols]
        self.env_origins[:] = self.terrain.env_origins(self.terrain_levels, self.terrain_cols)
        self._mirror_tiles()

    def _mirror_tiles(self) -> None:
        """Copy the host's terrain levels and types into the env's space (the same arrays on numpy)."""
        if self.arr.is_torch:
            self.level_mirror.copy_(torch.from_numpy(self.terrain_levels))
            self.type_mirror.copy_(torch.from_numpy(self.terrain_types))
        else:
            self.level_mirror, self.type_mirror = self.terrain_levels, self.terrain_types

    @property
    def state_record(self) -> dict[str, np.ndarray]:
        """The record of the last step as numpy arrays (``sim/state_record.py``); on a torch space, mirrored
        from the device in one copy the first time it is read after a step."""
        return self.record.host() if self.arr.is_torch else self.record

    def _reset_all(self) -> TensorDict:
        self._reset_envs(np.arange(self.num_envs), curriculum=False)
        self._refresh_state()
        self._apply_heading()
        self.obs_buf = self._compute_observations()
        return self.obs_buf

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        clip, xp = self.cfg.physics.clip_actions, self.arr.xp
        a = self.arr.from_torch(actions)
        self.last_actions[:] = self.actions
        self.actions[:] = xp.clip(xp.nan_to_num(a, nan=0.0, posinf=clip, neginf=-clip), -clip, clip)
        self.ctrl[:] = (self.default_dof_pos + self.cfg.physics.action_scale * self.actions)[:, None, :]
        self._simulate()

        faults = self._detect_faults()
        self._refresh_state()
        self.episode_length += 1
        if self.arr.is_torch:  # kept in step on the device instead of copied over every step
            self.episode_step += 1
        self.common_step_counter += 1

        terminated = (
            self.base_contact | (xp.abs(self.roll) > self.cfg.max_roll) | (xp.abs(self.pitch) > self.cfg.max_pitch)
        )
        time_outs = (self.episode_step >= self.max_episode_length) | faults
        terminated &= ~faults
        dones = terminated | time_outs
        self._flags_to_host(dones, time_outs, faults)

        self._write_state_record(dones, time_outs)
        rewards = self._compute_rewards()
        self.metrics["fell"] = terminated & ~time_outs
        fill_masked(rewards, faults, 0.0)
        self.step_faults = self.host_faults

        extras: dict[str, Any] = {"log": {}}
        done_ids = np.flatnonzero(self.host_dones)
        if done_ids.size:
            self.terminal_obs = self._compute_observations(done_ids, noise=False)
            extras["log"] = self._episode_log(done_ids)
            self._reset_envs(done_ids, curriculum=self.terrain is not None and self.cfg.curriculum)
        else:
            self.terminal_obs = None
        self.terminal_env_ids = done_ids
        self._update_commands()
        self._push_robots()
        if done_ids.size or self.pushed:
            self._refresh_state()
        self.last_dof_vel[:] = self.dof_vel
        self.obs_buf = self._compute_observations()

        extras["time_outs"] = self.arr.to_torch(time_outs, self.device, torch.bool)
        num_faults = int(self.host_faults.sum())
        extras["log"]["Sim/faults"] = float(num_faults)
        self.fault_count += num_faults
        for hook in self.step_hooks:
            hook(self)
        rew = self.arr.to_torch(rewards, self.device)
        return self.obs_buf, rew, self.arr.to_torch(dones, self.device, torch.bool), extras

    # ------------------------------------------------------------------------------------------ physics
    def _simulate(self) -> None:
        self.state[:, ST_TIME] = ROLLOUT_CLOCK
        state, self.sensor = self.physics.step(self.state, self.ctrl)
        self.state[:] = state

    def _detect_faults(self) -> np.ndarray:
        """Envs whose state went non-finite or huge, or that MuJoCo itself reset after a bad QACC warning."""
        expected_time = ROLLOUT_CLOCK + self.cfg.physics.decimation * self.cfg.physics.sim_dt
        xp, state = self.arr.xp, self.state
        finite = xp.isfinite(state).all(axis=1) & xp.isfinite(self.sensor).all(axis=1)
        bounded = xp.amax(xp.abs(xp.nan_to_num(state[:, ST_QVEL], nan=math.inf)), axis=1) < MAX_FINITE_QVEL
        clock_ok = xp.abs(state[:, ST_TIME] - expected_time) < 1e-6
        faults = ~(finite & bounded & clock_ok)
        # Give faulted envs a harmless placeholder state; they are reset in this step. On a device the rows are
        # written by mask, without asking the host which ones (the step reads its flags once, _flags_to_host).
        if self.arr.is_torch:
            qpos = state[:, ST_QPOS]
            qpos.copy_(torch.where(faults[:, None], self._qpos_placeholder, qpos))
            state[:, ST_QVEL].masked_fill_(faults[:, None], 0.0)
            self.sensor.masked_fill_(faults[:, None], 0.0)
        elif faults.any():
            state[faults, ST_QPOS] = self._qpos_placeholder
            state[faults, ST_QVEL] = 0.0
            self.sensor[faults] = 0.0
        return faults

    def _flags_to_host(self, dones: Array, time_outs: Array, faults: Array) -> None:
        """The step's done, time-out and fault flags as host arrays: one copy from a device, where each read
        waits for all the work queued before it."""
        if self.arr.is_torch:
            self.host_dones, self.host_time_outs, self.host_faults = host(torch.stack([dones, time_outs, faults]))
        else:
            self.host_dones, self.host_time_outs, self.host_faults = dones, time_outs, faults

    def _refresh_state(self) -> None:
        """Derive the base frame quantities and contacts from the state and sensors."""
        qpos, qvel = self.state[:, ST_QPOS], self.state[:, ST_QVEL]
        self.base_pos = qpos[:, 0:3]
        self.base_quat = qpos[:, 3:7]
        self.dof_pos = qpos[:, QPOS_JOINTS]
        self.dof_vel = self.arr.copy(qvel[:, QVEL_JOINTS])
        self.base_lin_vel = rotate_inverse(self.base_quat, qvel[:, 0:3])
        self.base_ang_vel = self.arr.copy(qvel[:, 3:6])  # MuJoCo's free-joint angular velocity: body frame
        self.projected_gravity = rotate_inverse(self.base_quat, self._gravity)
        self.roll, self.pitch, self.yaw = euler_rpy(self.base_quat)
        sensor = self.sensor
        self.foot_forces = -sensor[:, SENSORS.foot_force].reshape(-1, 4, 3)  # force on the foot
        body_forces = sensor[:, SENSORS.body_force].reshape(-1, 8, 3)
        self.collision_count = (norm(body_forces, axis=2) > 0.1).sum(axis=1)
        self.base_contact = norm(sensor[:, SENSORS.base_force], axis=1) > 1.0
        self.torques = sensor[:, SENSORS.actuator_force]
        self.foot_contact = self.foot_forces[:, :, 2] > 1.0
        fxy = norm(self.foot_forces[:, :, :2], axis=2)
        self.stumbles = (fxy > 5.0 * self.arr.xp.abs(self.foot_forces[:, :, 2])).sum(axis=1)
        ground = self.terrain.height_at(self.base_pos[:, :2]) if self.terrain is not None else 0.0
        self.base_height = self.base_pos[:, 2] - ground

    # ------------------------------------------------------------------------------------------ rewards
    def _update_air_time(self) -> None:
        contact_filt = self.foot_contact | self.last_contacts
        self.last_contacts = self.arr.copy(self.foot_contact)
        self.first_contact = (self.feet_air_time > 0.0) & contact_filt
        self.feet_air_time += self.dt
        self.air_time_at_touchdown = self.arr.copy(self.feet_air_time)
        self.feet_air_time *= ~contact_filt

    def _compute_rewards(self) -> Array:
        self._update_air_time()
        self.metrics = {
            "lin_vel_tracking": tracking_lin_vel(self),
            "ang_vel_tracking": tracking_ang_vel(self),
        }
        total = self.reward_fn(self)
        self.metrics["expert_reward"] = total  # per step, dt-scaled: the paper's "eval reward", whatever PPO sees
        for name, value in self.reward_fn.last_terms.items():
            self.episode_sums[name] += value
        return self.arr.xp.nan_to_num(total, nan=0.0, posinf=0.0, neginf=0.0)

    def _episode_log(self, ids: np.ndarray) -> dict[str, float]:
        log, index, xp = {}, self.arr.index(ids), self.arr.xp
        if self.episode_sums:  # one copy to the host for all terms (their sums are zeroed by the reset)
            means = host(xp.stack([sums[index].mean() for sums in self.episode_sums.values()]))
            for name, mean in zip(self.episode_sums, means, strict=True):
                log[f"Episode_Reward/{name}"] = float(mean / self.cfg.episode_length_s)
        if self.terrain is not None:
            log["Curriculum/terrain_level"] = float(self.terrain_levels.mean())
        log["Episode/length_s"] = float(self.episode_length[ids].mean() * self.dt)
        return log

    def _write_state_record(self, dones: Array, time_outs: Array) -> None:
        rec = self.record
        rec["base_lin_vel"][:] = self.base_lin_vel
        rec["base_ang_vel"][:] = self.base_ang_vel
        rec["commands"][:] = self.commands[:, :3]
        rec["foot_contacts"][:] = self.foot_contact
        rec["base_height"][:] = self.base_height
        rec["roll"][:] = self.roll
        rec["pitch"][:] = self.pitch
        rec["action_change"][:] = self.arr.xp.abs(self.actions - self.last_actions).sum(axis=1)
        rec["stumble"][:] = self.stumbles
        rec["collision"][:] = self.collision_count
        rec["terrain_type"][:] = self.type_mirror
        rec["terrain_level"][:] = self.level_mirror
        rec["done"][:] = dones
        rec["time_out"][:] = time_outs
        rec["episode_step"][:] = self.episode_step
        rec["qpos"][:] = self.state[:, ST_QPOS]
        if self.arr.is_torch:
            self.record.written(done=self.host_dones, time_out=self.host_time_outs)

    # ------------------------------------------------------------------------------------------ resets
    def _reset_envs(self, ids: np.ndarray, curriculum: bool) -> None:
        n, index, arr = ids.size, self.arr.index(ids), self.arr
        if curriculum:
            distance = np.linalg.norm(host(self.base_pos[index, :2]) - self.env_origins[ids, :2], axis=1)
            cmd_norm = np.linalg.norm(host(self.commands[index, :2]), axis=1)
            grid = self.cfg.terrain_grid
            levels = update_levels(
                self.terrain_levels[ids],
                distance,
                cmd_norm,
                self.cfg.episode_length_s,
                grid.num_rows,
                self.rng,
                grid.tile_size,
            )
            self.terrain_levels[ids] = levels
            self.env_origins[ids] = self.terrain.env_origins(levels, self.terrain_cols[ids])
            if arr.is_torch:  # on numpy the mirror is terrain_levels itself
                self.level_mirror[index] = arr.asarray(levels)
        qpos = np.zeros((n, 19))
        qpos[:, 0:3] = self.env_origins[ids]
        if self.terrain is not None:
            qpos[:, 0:2] += self.rng.uniform(-self.cfg.reset_xy_range, self.cfg.reset_xy_range, size=(n, 2))
        qpos[:, 2] += self.cfg.physics.init_base_height
        qpos[:, 3] = 1.0
        default = self.default_dof_pos_host
        qpos[:, QPOS_JOINTS] = default * self.rng.uniform(0.5, 1.5, size=(n, NUM_JOINTS))
        qpos[:, QPOS_JOINTS] = np.clip(qpos[:, QPOS_JOINTS], self.dof_limits[:, 0], self.dof_limits[:, 1])
        qvel = np.zeros((n, 18))
        vr = self.cfg.reset_base_vel_range
        qvel[:, QVEL_BASE] = self.rng.uniform(-vr, vr, size=(n, 6))
        fill_rows(self.state[:, ST_TIME], index, ROLLOUT_CLOCK)
        self.state[index, ST_QPOS] = arr.asarray(qpos)
        self.state[index, ST_QVEL] = arr.asarray(qvel)
        for buffer in (self.sensor, self.actions, self.last_actions, self.last_dof_vel, self.feet_air_time):
            fill_rows(buffer, index, 0.0)
        fill_rows(self.last_contacts, index, False)
        self.episode_length[ids] = 0
        if arr.is_torch:
            fill_rows(self.episode_step, index, 0)
        for sums in self.episode_sums.values():
            fill_rows(sums, index, 0.0)
        self._resample_commands(ids)

    def _resample_commands(self, ids: np.ndarray) -> None:
        c, n, index = self.cfg.commands, ids.size, self.arr.index(ids)
        if self.fixed_command is not None:
            vx, vy, heading = self.fixed_command
            self.commands[index, 0], self.commands[index, 1], self.commands[index, 3] = vx, vy, heading
            if not c.heading_command:
                self.commands[index, 2] = 0.0
            return
        lin = np.stack([self.rng.uniform(*c.lin_vel_x, size=n), self.rng.uniform(*c.lin_vel_y, size=n)], axis=1)
        # heading mode draws a heading (column 3; the yaw-rate command follows it), otherwise a yaw rate (column 2)
        turn_col, turn_range = (3, c.heading) if c.heading_command else (2, c.ang_vel_yaw)
        self.commands[index, turn_col] = self.arr.asarray(self.rng.uniform(*turn_range, size=n))
        lin[np.linalg.norm(lin, axis=1) <= c.zero_below] = 0.0
        self.commands[index, :2] = self.arr.asarray(lin)

    def _update_commands(self) -> None:
        due = np.flatnonzero((self.episode_length % self.resample_interval == 0) & (self.episode_length > 0))
        if due.size:
            self._resample_commands(due)
        self._apply_heading()

    def _apply_heading(self) -> None:
        """Heading mode: yaw-rate command = clip(0.5 * wrap(heading_cmd - heading))."""
        if self.cfg.commands.heading_command:
            xp = self.arr.xp
            forward = rotate(self.base_quat, self._forward)
            heading = xp.atan2(forward[:, 1], forward[:, 0])
            lo, hi = self.cfg.commands.ang_vel_yaw
            self.commands[:, 2] = xp.clip(0.5 * wrap_to_pi(self.commands[:, 3] - heading), lo, hi)

    def _push_robots(self) -> None:
        dr = self.cfg.domain_rand
        self.pushed = dr.push_robots and self.common_step_counter % self.push_interval == 0
        if self.pushed:
            v = dr.max_push_vel_xy
            push = self.rng.uniform(-v, v, size=(self.num_envs, 2))
            self.state[:, ST_QVEL.start : ST_QVEL.start + 2] = self.arr.asarray(push)

    # ------------------------------------------------------------------------------------------ observations
    def _compute_observations(self, ids: np.ndarray | None = None, noise: bool = True) -> TensorDict:
        clean = self._clean_observations(ids)
        arr = self.arr
        critic = arr.to_torch(clean, self.device)
        if noise and self.cfg.noise.enabled:
            if arr.is_torch:
                noisy = arr.uniform(self.noise_gen, tuple(clean.shape))
                skip_uniform_draws(self.rng, noisy.numel())  # the draws the numpy env takes here
            else:
                noisy = self.rng.uniform(-1.0, 1.0, size=clean.shape)
            noisy *= self.noise_vec
            noisy += clean
            policy = arr.to_torch(noisy, self.device)
        else:
            policy = critic
        batch = critic.shape[0]
        return TensorDict({"policy": policy, "critic": critic}, batch_size=[batch], device=self.device)

    def _clean_observations(self, ids: np.ndarray | None) -> Array:
        """Scaled, clipped observations (float64) written into a reused buffer (valid until the next call)."""
        sel = slice(None) if ids is None else self.arr.index(ids)
        n = self.num_envs if ids is None else len(ids)
        buf, xp = self._obs_buffer[:n], self.arr.xp
        for (lo, hi), value in zip(OBS_SLICES, self._proprio_parts(sel), strict=True):
            buf[:, lo:hi] = value
        buf[:, :36] *= self.obs_scale
        buf[:, 36:48] = self.actions[sel]
        if len(self.scan_points):
            heights = self.terrain.sample_heights(self.base_pos[sel, :2], self.yaw[sel], self._scan_points)
            scan = buf[:, 48:]
            scan[:] = (self.base_pos[sel, 2:3] - self.cfg.height_scan_offset) - heights
            scan[:] = xp.clip(scan, -1.0, 1.0) * self.cfg.height_scan_scale
        clip = self.cfg.physics.clip_observations
        buf[:] = xp.clip(buf, -clip, clip)
        return buf

    def _proprio_parts(self, sel: slice | Array) -> tuple[Array, ...]:
        """The unscaled proprioceptive blocks, in ``OBS_SLICES`` order."""
        return (
            self.base_lin_vel[sel],
            self.base_ang_vel[sel],
            self.projected_gravity[sel],
            self.commands[sel, :3],
            self.dof_pos[sel] - self.default_dof_pos,
            self.dof_vel[sel],
        )

    # ------------------------------------------------------------------------------------------ tools
    def fix_commands(self, vx: float, vy: float = 0.0, heading: float = 0.0) -> None:
        """Hold the same command on every env (evaluation): no resampling, heading mode keeps ``heading``."""
        self.fixed_command = (vx, vy, heading)
        self._resample_commands(np.arange(self.num_envs))
        self._apply_heading()
        self.obs_buf = self._compute_observations()

    def reset_to_level(self, level: int) -> TensorDict:
        """Reset every env onto terrain difficulty row ``level``, keeping its column (evaluation, rendering)."""
        if self.terrain is None:
            raise ConfigError("a terrain level needs an uneven terrain; this env is on the plane")
        if not 0 <= level < self.cfg.terrain_grid.num_rows:
            raise ConfigError(f"terrain level must be in 0..{self.cfg.terrain_grid.num_rows - 1}, got {level}")
        return self.reset_to_tiles(np.full(self.num_envs, level), self.terrain_cols)

    def reset_to_tiles(self, levels: np.ndarray, cols: np.ndarray) -> TensorDict:
        """Reset env ``i`` onto terrain row ``levels[i]``, column ``cols[i]`` (a resumed curriculum, evaluation)."""
        if self.terrain is None:
            raise ConfigError("terrain tiles need an uneven terrain; this env is on the plane")
        grid = self.cfg.terrain_grid
        levels, cols = np.asarray(levels), np.asarray(cols)
        if levels.shape != (self.num_envs,) or cols.shape != (self.num_envs,):
            raise ConfigError(f"terrain tiles: expected {self.num_envs} levels and columns, got {levels.shape} "
                              f"and {cols.shape}")  # fmt: skip
        for name, values, size in (("level", levels, grid.num_rows), ("column", cols, grid.num_cols)):
            if not np.issubdtype(values.dtype, np.integer) or values.min() < 0 or values.max() >= size:
                raise ConfigError(f"terrain {name}s must be integers in 0..{size - 1}")
        self._place_on_tiles(levels, cols)
        return self._reset_all()

    def hold_yaw_rate(self, yaw_rate: float) -> TensorDict:
        """Keep a fixed yaw-rate command (without heading mode ``fix_commands`` zeroes it at every resample);
        call after every step. Returns the observations, recomputed if the command changed."""
        if bool((self.commands[:, 2] != yaw_rate).any()):
            self.commands[:, 2] = yaw_rate
            self.obs_buf = self._compute_observations()
        return self.obs_buf

    def inject_fault(self, env_ids: np.ndarray) -> None:
        """Corrupt the state of ``env_ids`` with NaN (for tests and fault drills)."""
        self.state[self.arr.index(np.asarray(env_ids, dtype=np.int64)), ST_QVEL] = math.nan

    # ------------------------------------------------------------------------------------------ continuation
    #: what a step reads that an earlier step wrote; the rest is derived from these (``_refresh_state``)
    CARRIED = ("state", "sensor", "actions", "last_actions", "last_dof_vel", "commands", "feet_air_time",
               "last_contacts", "air_time_at_touchdown", "first_contact", "episode_length", "episode_step",
               "episode_sums", "terrain_levels", "terrain_cols", "env_origins", "terrain_types",
               "common_step_counter", "fault_count")  # fmt: skip

    def continuation(self) -> dict[str, Any]:
        """The envs as they stand, mid-episode, with their generators and last observations (``mapl.continuation``)."""
        return {**carried(self, self.CARRIED), "rng": generator_state(self.rng), "physics": self.physics.continuation(),
                "noise_gen": None if self.noise_gen is None else self.noise_gen.get_state(),
                "obs": {key: value.detach().to("cpu", copy=True) for key, value in self.obs_buf.items()}}  # fmt: skip

    def continue_from(self, part: dict[str, Any]) -> None:
        """Put the envs back as ``continuation`` found them (the same config and env count)."""
        restore(self, part, self.CARRIED)
        for name in ("episode_length", "common_step_counter", "fault_count"):
            check_range(name, getattr(self, name), 0)
        grid = self.cfg.terrain_grid
        for name, values, size in (("level", self.terrain_levels, grid.num_rows), ("column", self.terrain_cols,
                                                                                  grid.num_cols)):  # fmt: skip
            if len(values) and (values.min() < 0 or values.max() >= max(size, 1)):
                raise ContinuationMismatch(f"terrain {name}s outside 0..{size - 1}")
        set_generator_state(self.rng, part["rng"])
        self.physics.continue_from(part["physics"])
        if self.noise_gen is not None:
            self.noise_gen.set_state(part["noise_gen"])
        self._mirror_tiles()
        self._refresh_state()
        obs = self.obs_buf.clone()
        if set(part["obs"]) != set(obs.keys()):
            raise ContinuationMismatch("the continuation's observations have other groups than this env's")
        for key in obs.keys():
            restored(obs[key], part["obs"][key], f"obs.{key}")
        self.obs_buf = obs

    def close(self) -> None:
        """Stop the physics (the C rollout's thread pool)."""
        self.physics.close()


def make_vec_env(
    terrain: str, num_envs: int, seed: int = 0, device: str = "cpu", arrays: str = "auto", **overrides: Any
) -> LocomotionEnv:
    """Build the batched Go2 env on ``terrain`` (plane, waves, stairs, obstacles) with ``num_envs`` robots.

    ``overrides`` set ``EnvConfig`` fields, nested with dicts or dotted keys, e.g.
    ``make_vec_env("plane", 64, noise={"enabled": False}, **{"physics.num_threads": 1})``; ``arrays`` picks the
    namespace of the env's arithmetic (``LocomotionEnv``).
    """
    cfg = make_env_config(terrain, num_envs, **overrides)
    return LocomotionEnv(cfg, seed=seed, device=device, arrays=arrays)


def _array_space(arrays: str, backend: str, device: torch.device) -> ArraySpace:
    """numpy beside C MuJoCo, torch on ``device`` beside Warp (its physics runs there); "torch" with C MuJoCo
    means CPU tensors (the rollout reads them as numpy views)."""
    if arrays not in ARRAY_KINDS:
        raise ConfigError(f"unknown env arrays {arrays!r}: choose one of {', '.join(ARRAY_KINDS)}")
    if backend == "warp":
        if arrays == "numpy":
            raise ConfigError("the warp backend keeps the env's arrays on its device: arrays='numpy' is not offered")
        return ArraySpace("torch", device)
    return ArraySpace("torch", "cpu") if arrays == "torch" else ArraySpace("numpy")
