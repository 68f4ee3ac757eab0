"""Typed configuration of the Go2 locomotion env (Legged Gym's task constants in one place)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from mapl.errors import ConfigError, typed_value
from mapl.rewards.expert import check_terms
from mapl.sim.terrain import TerrainConfig

BACKENDS = ("mujoco", "warp")

TERRAINS = ("plane", "waves", "stairs", "obstacles")

# Legged Gym joint order FL, FR, RL, RR x (hip, thigh, calf).
JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in ("FL", "FR", "RL", "RR") for part in ("hip", "thigh", "calf"))
DEFAULT_JOINT_ANGLES = (0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5)


@dataclass
class CommandConfig:
    """Velocity commands (Legged Gym's ``commands``)."""

    resampling_time_s: float = 10.0
    heading_command: bool = True
    lin_vel_x: tuple[float, float] = (-1.0, 1.0)
    lin_vel_y: tuple[float, float] = (-1.0, 1.0)
    ang_vel_yaw: tuple[float, float] = (-1.0, 1.0)
    heading: tuple[float, float] = (-math.pi, math.pi)
    zero_below: float = 0.2  # xy commands with norm <= this are set to zero


@dataclass
class NoiseConfig:
    """Uniform observation noise, in physical units before scaling (Legged Gym's ``noise``)."""

    enabled: bool = True
    level: float = 1.0
    lin_vel: float = 0.1
    ang_vel: float = 0.2
    gravity: float = 0.05
    dof_pos: float = 0.01
    dof_vel: float = 1.5
    height: float = 0.1


@dataclass
class DomainRandConfig:
    """Friction randomisation and pushes."""

    randomize_friction: bool = True
    friction_range: tuple[float, float] = (0.5, 1.25)
    num_friction_models: int = 8  # friction is drawn per model copy; envs are spread over the copies
    push_robots: bool = True
    push_interval_s: float = 15.0
    max_push_vel_xy: float = 1.0


@dataclass
class RewardConfig:
    """The paper's expert reward (Table I); each scale is multiplied by the policy dt."""

    scales: dict[str, float] = field(
        default_factory=lambda: {
            "tracking_lin_vel": 1.0,
            "tracking_ang_vel": 0.5,
            "lin_vel_z": -2.0,
            "ang_vel_xy": -0.05,
            "torques": -1e-5,
            "dof_acc": -2.5e-7,
            "collision": -1.0,
            "dof_pos_limits": -10.0,
            "feet_air_time": 1.0,
            "action_rate": -0.01,
        }
    )
    tracking_sigma: float = 0.25
    soft_dof_pos_limit: float = 0.9
    only_positive_rewards: bool = True


@dataclass
class PhysicsConfig:
    """Simulation timing, PD gains and the solver settings (chosen for speed: docs/environment.md)."""

    sim_dt: float = 0.005
    decimation: int = 4  # policy steps at 1 / (sim_dt * decimation) = CONTROL_RATE_HZ
    kp: float = 20.0
    kd: float = 0.5
    action_scale: float = 0.25
    clip_actions: float = 100.0
    clip_observations: float = 100.0
    solver_iterations: int = 4
    ls_iterations: int = 6
    noslip_iterations: int = 2
    num_threads: int = 2
    init_base_height: float = 0.42
    backend: str = "mujoco"  # "mujoco": C MuJoCo, float64, CPU threads; "warp": MuJoCo Warp (docs/gpu.md)


#: The policy (control) rate of the default physics, the rate prompts and clips are written at.
CONTROL_RATE_HZ = 1.0 / (PhysicsConfig.sim_dt * PhysicsConfig.decimation)


@dataclass
class EnvConfig:
    """Everything that defines one batched Go2 task."""

    terrain: str = "plane"
    num_envs: int = 1024
    episode_length_s: float = 20.0
    height_scan: bool | None = None  # None: on for uneven terrains, off on the plane
    # the scan term is clip(base_z - ground_z - offset, -1, 1) * scale (Legged Gym: offset 0.5, scale 5)
    height_scan_offset: float = 0.5
    height_scan_scale: float = 5.0
    max_roll: float = 0.8
    max_pitch: float = 1.0
    reset_xy_range: float = 1.0
    reset_base_vel_range: float = 0.5
    commands: CommandConfig = field(default_factory=CommandConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    domain_rand: DomainRandConfig = field(default_factory=DomainRandConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    terrain_grid: TerrainConfig = field(default_factory=TerrainConfig)  # kind follows ``terrain``
    curriculum: bool = True
    max_init_level: int = 5

    def __post_init__(self) -> None:
        if self.terrain not in TERRAINS:
            raise ConfigError(f"unknown terrain {self.terrain!r}: choose one of {', '.join(TERRAINS)}")
        if self.num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {self.num_envs}")
        if self.physics.backend not in BACKENDS:
            raise ConfigError(f"unknown physics backend {self.physics.backend!r}: choose one of {', '.join(BACKENDS)}")
        check_terms(self.rewards.scales)  # here too, so a run stops before its folder is written
        if self.height_scan is None:
            self.height_scan = self.terrain != "plane"
        self.terrain_grid.kind = self.terrain
        self.terrain_grid.__post_init__()

    @property
    def policy_dt(self) -> float:
        return self.physics.sim_dt * self.physics.decimation

    @property
    def max_episode_length(self) -> int:
        return int(math.ceil(self.episode_length_s / self.policy_dt))


def apply_overrides(cfg: Any, overrides: dict[str, Any], prefix: str = "") -> Any:
    """Set fields of a (nested) dataclass from a dict; nested keys as dicts or ``a.b`` paths.

    Unknown keys and values of the wrong type raise ``ConfigError`` naming the key, so typos never pass silently.
    """
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        names = {f.name for f in dataclasses.fields(cfg)}
        if head not in names:
            raise ConfigError(f"unknown config key {prefix + head!r}; valid keys: {', '.join(sorted(names))}")
        current = getattr(cfg, head)
        if isinstance(current, dict):  # a mapping field (the reward scales): merged into, not replaced
            for part in reversed(rest.split(".") if rest else []):
                value = {part: value}
            setattr(cfg, head, merged_mapping(prefix + head, current, value))
        elif rest:
            apply_overrides(current, {rest: value}, prefix + head + ".")
        elif dataclasses.is_dataclass(current) and isinstance(value, dict):
            apply_overrides(current, value, prefix + head + ".")
        else:
            setattr(cfg, head, typed_value(prefix + head, current, value))
    return cfg


def merged_mapping(key: str, current: dict, value: Any) -> dict:
    """A copy of ``current`` updated from the mapping ``value``: nested mappings merge and known keys keep their
    type, so overriding one reward scale keeps the other terms (new names pass: their users check them)."""
    out = dict(current)
    for name, new in typed_value(key, current, value).items():
        old, sub = out.get(name), f"{key}.{name}"
        out[name] = merged_mapping(sub, old, new) if isinstance(old, dict) else typed_value(sub, old, new)
    return out


def make_env_config(terrain: str, num_envs: int, **overrides: Any) -> EnvConfig:
    """An ``EnvConfig`` for ``terrain`` with overrides applied (validated)."""
    cfg = EnvConfig(terrain=terrain, num_envs=num_envs)
    apply_overrides(cfg, overrides, "env.")
    cfg.__post_init__()
    return cfg
