"""Command-line arguments for tiny, fast training runs shared by the CLI tests."""

TINY_PPO = [
    "--num-envs", "32", "--no-progress",
    "--set", "train.num_steps_per_env=8", "--set", "train.actor.hidden_dims=[32,32]",
    "--set", "train.critic.hidden_dims=[32,32]", "--set", "env.physics.num_threads=1",
]  # fmt: skip
