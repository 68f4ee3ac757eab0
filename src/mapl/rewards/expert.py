"""The paper's hand-designed expert reward (Table I), one small function per term.

Each term reads the env's current step quantities (``LocomotionEnv`` attributes with one row per env: numpy
arrays, or torch tensors on the Warp backend's device; ``sim/arrays.py``) and returns an (N,) array. The env
multiplies each term by its scale and the policy dt, sums them, and (Legged Gym's ``only_positive_rewards``)
clips the total at zero. Definitions follow Legged Gym's
``legged_robot.py``; where the paper's table is loose (joint limits as an indicator), Legged Gym's
definition is used: the overshoot beyond the soft limits.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mapl.sim.arrays import Array, as_float, namespace, norm


def tracking_lin_vel(env: Any) -> Array:
    """exp(-||cmd_xy - v_xy||^2 / sigma), base frame."""
    xp = _xp(env)
    err = xp.sum(xp.square(env.commands[:, :2] - env.base_lin_vel[:, :2]), axis=1)
    return xp.exp(-err / env.cfg.rewards.tracking_sigma)


def tracking_ang_vel(env: Any) -> Array:
    """exp(-(cmd_yaw - w_z)^2 / sigma)."""
    xp = _xp(env)
    err = xp.square(env.commands[:, 2] - env.base_ang_vel[:, 2])
    return xp.exp(-err / env.cfg.rewards.tracking_sigma)


def lin_vel_z(env: Any) -> Array:
    """v_z^2 in the base frame."""
    xp = _xp(env)
    return xp.square(env.base_lin_vel[:, 2])


def ang_vel_xy(env: Any) -> Array:
    """||w_xy||^2 (roll and pitch rates)."""
    xp = _xp(env)
    return xp.sum(xp.square(env.base_ang_vel[:, :2]), axis=1)


def torques(env: Any) -> Array:
    """||tau||^2 over the 12 joints."""
    xp = _xp(env)
    return xp.sum(xp.square(env.torques), axis=1)


def dof_acc(env: Any) -> Array:
    """||qdd||^2, finite difference over one policy step."""
    xp = _xp(env)
    return xp.sum(xp.square((env.last_dof_vel - env.dof_vel) / env.cfg.policy_dt), axis=1)


def collision(env: Any) -> Array:
    """Number of thigh and calf bodies in contact (force > 0.1 N)."""
    return as_float(env.collision_count)


def dof_pos_limits(env: Any) -> Array:
    """Overshoot beyond the soft joint limits (the range shrunk to 90% about its middle)."""
    xp = _xp(env)
    below = xp.clip(env.dof_pos - env.soft_dof_limits[:, 0], None, 0.0)
    above = xp.clip(env.dof_pos - env.soft_dof_limits[:, 1], 0.0, None)
    return xp.sum(above - below, axis=1)


def feet_air_time(env: Any) -> Array:
    """sum over feet of (air time - 0.5 s) at touchdown; zero for near-zero commands."""
    xp = _xp(env)
    rew = xp.sum((env.air_time_at_touchdown - 0.5) * env.first_contact, axis=1)
    return rew * (norm(env.commands[:, :2], axis=1) > 0.1)


def action_rate(env: Any) -> Array:
    """||a_{t-1} - a_t||^2."""
    xp = _xp(env)
    return xp.sum(xp.square(env.last_actions - env.actions), axis=1)


def _xp(env: Any):
    return namespace(env.base_lin_vel)


TERMS: dict[str, Callable[[Any], Array]] = {
    fn.__name__: fn
    for fn in (
        tracking_lin_vel,
        tracking_ang_vel,
        lin_vel_z,
        ang_vel_xy,
        torques,
        dof_acc,
        collision,
        dof_pos_limits,
        feet_air_time,
        action_rate,
    )
}


def check_terms(scales: dict[str, float]) -> None:
    """A one-line ConfigError naming any term of ``scales`` that is not an expert term."""
    unknown = sorted(set(scales) - set(TERMS))
    if unknown:
        from mapl.errors import ConfigError

        raise ConfigError(f"unknown expert reward terms {unknown}; known: {sorted(TERMS)}")


class ExpertReward:
    """Weighted sum of the expert terms; keeps each term's (scaled) value of the last step."""

    def __init__(self, scales: dict[str, float], dt: float, only_positive: bool = True):
        check_terms(scales)
        self.scales = {name: scale * dt for name, scale in scales.items() if scale != 0.0}
        self.only_positive = only_positive
        self.last_terms: dict[str, Array] = {}

    def __call__(self, env: Any) -> Array:
        xp = _xp(env)
        total = xp.zeros_like(env.base_height)
        for name, scale in self.scales.items():
            value = TERMS[name](env) * scale
            self.last_terms[name] = value
            total += value
        if self.only_positive:
            total = xp.clip(total, 0.0, None)
        return total
