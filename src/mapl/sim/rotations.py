"""Batched quaternion helpers (MuJoCo's w, x, y, z order), on numpy arrays or torch tensors alike."""

from __future__ import annotations

import math

from mapl.sim.arrays import Array, namespace


def rotate_inverse(quat: Array, vec: Array) -> Array:
    """Express world vectors ``vec`` (N, 3) in the frames given by ``quat`` (N, 4)."""
    xp, w, u = namespace(quat), quat[:, :1], quat[:, 1:]
    cross, along = xp.linalg.cross(u, vec), xp.sum(u * vec, axis=1, keepdims=True)
    return vec * (2.0 * w * w - 1.0) - 2.0 * w * cross + 2.0 * u * along


def rotate(quat: Array, vec: Array) -> Array:
    """Rotate body-frame vectors ``vec`` (N, 3) into the world by ``quat`` (N, 4)."""
    xp, w, u = namespace(quat), quat[:, :1], quat[:, 1:]
    cross, along = xp.linalg.cross(u, vec), xp.sum(u * vec, axis=1, keepdims=True)
    return vec * (2.0 * w * w - 1.0) + 2.0 * w * cross + 2.0 * u * along


def euler_rpy(quat: Array) -> tuple[Array, Array, Array]:
    """Roll, pitch, yaw (each (N,), rad) of ``quat`` (N, 4), intrinsic z-y-x convention."""
    xp = namespace(quat)
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    roll = xp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = xp.asin(xp.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = xp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_quat(yaw: Array) -> Array:
    """Quaternions (N, 4) of pure rotations about z by ``yaw``."""
    xp, half = namespace(yaw), 0.5 * yaw
    zero = xp.zeros_like(half)
    return xp.stack([xp.cos(half), zero, zero, xp.sin(half)], axis=1)


def wrap_to_pi(angle: Array) -> Array:
    """Wrap angles to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
