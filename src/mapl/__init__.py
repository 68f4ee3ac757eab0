"""mapl: multi-objective preference learning for legged locomotion (MuJoCo + RSL-RL)."""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["make_vec_env", "__version__"]


def make_vec_env(terrain: str, num_envs: int, seed: int = 0, device: str = "cpu", **overrides):
    """Build the batched Go2 env (an RSL-RL ``VecEnv``) on ``terrain`` with ``num_envs`` robots."""
    from mapl.sim.locomotion import make_vec_env as _make

    return _make(terrain, num_envs, seed=seed, device=device, **overrides)


def _register_gym_envs() -> None:
    try:
        from mapl.sim.gym_env import register_envs
    except ImportError:  # gymnasium adapter not importable (partial install)
        return
    register_envs()


_register_gym_envs()
