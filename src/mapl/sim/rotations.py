"""Batched quaternion helpers (MuJoCo's w, x, y, z order) in numpy."""

from __future__ import annotations

import numpy as np


def rotate_inverse(quat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Express world vectors ``vec`` (N, 3) in the frames given by ``quat`` (N, 4)."""
    w = quat[:, :1]
    u = quat[:, 1:]
    return vec * (2.0 * w * w - 1.0) - 2.0 * w * np.cross(u, vec) + 2.0 * u * np.sum(u * vec, axis=1, keepdims=True)


def rotate(quat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rotate body-frame vectors ``vec`` (N, 3) into the world by ``quat`` (N, 4)."""
    w = quat[:, :1]
    u = quat[:, 1:]
    return vec * (2.0 * w * w - 1.0) + 2.0 * w * np.cross(u, vec) + 2.0 * u * np.sum(u * vec, axis=1, keepdims=True)


def euler_rpy(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (each (N,), rad) of ``quat`` (N, 4), intrinsic z-y-x convention."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) of pure rotations about z by ``yaw``."""
    half = 0.5 * yaw
    return np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], axis=1)


def wrap_to_pi(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi
