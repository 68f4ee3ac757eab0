"""``mapl collect``: roll out a policy (or random actions) and save the trajectories it cut."""

from __future__ import annotations

from mapl.arg_types import positive_int
from mapl.errors import ConfigError, MaplError
from mapl.files import check_output_file
from mapl.sim.config import BACKENDS
from mapl.trajectories.buffer import TrajectoryBuffer
from mapl.trajectories.recorder import DEFAULT_HORIZON, DEFAULT_STATES


def register(subparsers) -> None:
    """Add ``mapl collect`` to the ``mapl`` parser."""
    p = subparsers.add_parser(
        "collect",
        help="roll out a policy (or random actions) and record trajectories to a file",
        description="Roll out a policy checkpoint, or random actions, and save the trajectories cut from the "
        "env's state records (H steps, downsampled to M states) to an .npz trajectory file.",
    )
    p.add_argument("--terrain", default="plane", help="terrain name (default: plane)")
    p.add_argument("--num-envs", type=positive_int, default=64)
    p.add_argument("--backend", choices=BACKENDS, default="mujoco", help="physics backend (default: mujoco)")
    p.add_argument("--steps", type=positive_int, default=1000, help="env steps to roll out (default: 1000 = 20 s)")
    p.add_argument("--checkpoint", help="policy checkpoint; without it, random actions")
    p.add_argument(
        "--actions",
        choices=("uniform", "normal"),
        default="uniform",
        help="random actions: uniform in [-1, 1] or standard normal (the env scales and clips them)",
    )
    p.add_argument("--horizon", type=positive_int, default=DEFAULT_HORIZON, help="steps per trajectory (default: 60)")
    p.add_argument("--states", type=positive_int, default=DEFAULT_STATES, help="downsampled states (default: 6)")
    p.add_argument("--capacity", type=positive_int, default=1000, help="most recent trajectories kept (default: 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="trajectory file to write (.npz)")
    p.set_defaults(func=_collect)


def _collect(args) -> int:
    import torch
    from tqdm import tqdm

    import mapl
    from mapl.training.checkpoints import check_checkpoint
    from mapl.trajectories.recorder import TrajectoryRecorder

    if args.horizon < args.states:
        raise ConfigError(f"--horizon ({args.horizon}) must be >= --states ({args.states})")
    check_output_file(args.out, "--out")
    if args.checkpoint:
        check_checkpoint(args.checkpoint)
    try:
        env = mapl.make_vec_env(args.terrain, args.num_envs, seed=args.seed, **{"physics.backend": args.backend})
    except ModuleNotFoundError as exc:
        raise MaplError(f"the simulation environment is not available in this build ({exc})") from None
    num_actions = int(getattr(env, "num_actions", 12))
    if args.checkpoint:
        from mapl.training.checkpoints import load_inference_policy

        policy = load_inference_policy(args.checkpoint, env)
    else:
        gen = torch.Generator().manual_seed(args.seed)
        shape = (env.num_envs, num_actions)

        def policy(obs):
            if args.actions == "normal":
                return torch.randn(shape, generator=gen)
            return torch.rand(shape, generator=gen) * 2.0 - 1.0

    buffer = TrajectoryBuffer(args.capacity)
    recorder = TrajectoryRecorder(env.num_envs, buffer, horizon=args.horizon, states=args.states)
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in tqdm(range(args.steps), unit="step", disable=None):
            obs, _, _, _ = env.step(policy(obs))
            recorder.add(env.state_record)
    if hasattr(env, "close"):
        env.close()
    if len(buffer) < 2:
        raise MaplError(f"only {len(buffer)} trajectories of {args.horizon} steps recorded: roll out longer")
    buffer.save(args.out)
    print(f"{recorder.emitted} trajectories recorded; the {len(buffer)} most recent saved to {args.out}")
    return 0
