"""Does a MAPL run's learned reward prefer walking at the command? Its scorer's view of its own policy and another's.

    python benchmarks/speed_preference.py RUN_DIR --other EXPERT_RUN [--commands 0.6,0.8,1.0 --envs 64 --steps 300]

At each fixed forward command both policies (the run's own and ``--other``'s, deterministic, pushes off, the run's
env) are rolled out and every state is scored by the run's last scorer, heads z-scored as in training. Per command
and policy: the mean forward velocity, each head's mean and the weighted sigma's mean over the steps after a
``--settle`` transient. Where the other policy walks at the command and scores higher on the weighted sigma, the
reward already prefers the faster gait and the run's policy has not found it (an RL problem); where it scores
lower, the reward itself pays for going slower (a scorer problem), and the heads say which objective does.
``speed_response`` probes the scorer directly: the same states with only their forward velocity (and its error)
set to 0, 0.1, ..., 1.2 m/s, so it shows at which speed each head peaks for this command. ``posture_swap`` (on
the other policy's rows) scores the other policy's states again with their base height, then also their roll and
pitch, set to the run's own policy's means at that command: where the velocity head's score of the other gait
moves with them, that head reads posture, not only velocity. ``lateral_response`` (on the run's own rows) sets the
lateral velocity of its own states to 0, 0.1, 0.2, 0.3 m/s (the command's is 0). Prints one JSON object.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from run_rollout import rebuild, roll_out, rollout_arguments

from mapl.sim.features import BASE_DIM, FEATURES
from mapl.training.checkpoints import load_inference_policy


def column(feature: str) -> int:
    """The state vector's first column of ``feature``."""
    names = list(FEATURES)
    return sum(FEATURES[name].width for name in names[: names.index(feature)])


VX, COMMAND_X, ERR_VX = column("lin_vel_xy"), column("commands"), BASE_DIM
HEIGHT, ROLL_PITCH = column("base_height"), slice(column("roll_pitch"), column("roll_pitch") + 2)
VY, COMMAND_Y, ERR_VY = VX + 1, COMMAND_X + 1, ERR_VX + 1
LATERAL = (0.0, 0.1, 0.2, 0.3)  # m/s


def score_policy(env, reward, policy, command: float, steps: int, settle: int) -> tuple[dict, np.ndarray]:
    """Mean forward velocity, per-head means and weighted sigma of ``policy`` at ``command`` after ``settle``
    steps, and the states scored there (S, STATE_DIM)."""

    def read(env) -> dict[str, np.ndarray]:
        sigma = reward(env)
        return {"vx": env.state_record["base_lin_vel"][:, 0], "heads": reward.last_heads, "sigma": sigma,
                "states": reward.last_states}  # fmt: skip

    env.fix_commands(command, 0.0, 0.0)
    env.reset()
    data = {key: value[settle:] for key, value in roll_out(env, policy, steps, read).items()}
    env.fixed_command = None
    heads = [float(h) for h in data["heads"].reshape(-1, data["heads"].shape[-1]).mean(axis=0)]
    row = {"mean_vx": float(data["vx"].mean()), "heads": heads, "sigma": float(data["sigma"].mean())}
    return row, data["states"].reshape(-1, data["states"].shape[-1])


def speed_response(
    reward, states: np.ndarray, speeds: np.ndarray, axis: tuple[int, int, int] = (VX, COMMAND_X, ERR_VX)
) -> list[dict[str, float | list[float]]]:
    """Per-head means over ``states`` with their velocity along ``axis`` (velocity, command and error
    columns; default forward) and its error set to each of ``speeds``."""
    velocity, command, error = axis
    rows = []
    for v in speeds:
        probe = states.copy()
        probe[:, velocity] = v
        probe[:, error] = probe[:, command] - v
        sigma = reward.potential(probe)  # sigma as the reward computes it; sets reward.last_heads
        heads = [float(h) for h in reward.last_heads.mean(0)]
        rows.append({"vx" if velocity == VX else "vy": float(v), "heads": heads, "sigma": float(sigma.mean())})
    return rows


def posture_swap(reward, states: np.ndarray, own: np.ndarray) -> dict[str, list[float]]:
    """Per-head means over ``states`` as they are, with ``own``'s mean base height, and with its height and
    roll/pitch as well."""

    def heads(probe: np.ndarray) -> list[float]:
        reward.potential(probe)
        return [float(h) for h in reward.last_heads.mean(0)]

    probe = states.copy()
    probe[:, HEIGHT] = own[:, HEIGHT].mean()
    as_own_height = heads(probe)
    probe[:, ROLL_PITCH] = own[:, ROLL_PITCH].mean(axis=0)
    return {"as_is": heads(states), "own_height": as_own_height, "own_height_roll_pitch": heads(probe)}


def main() -> None:
    parser = rollout_arguments(__doc__, envs=64, steps=300)
    parser.add_argument("--other", type=Path, required=True, help="run folder of the policy to compare with")
    parser.add_argument("--commands", default="0.6,0.8,1.0", help="forward commands in m/s, comma-separated")
    parser.add_argument("--settle", type=int, default=50, help="steps left out at the start of each rollout")
    args = parser.parse_args()
    if not 0 <= args.settle < args.steps:
        parser.error("--settle must be at least 0 and below --steps")
    env, reward, own = rebuild(args.run_dir, args.envs, args.seed, args.threads)
    other = load_inference_policy(args.other, env)
    rows, speeds = [], np.round(np.arange(0.0, 1.21, 0.1), 2)
    for command in (float(c) for c in args.commands.split(",")):
        own_row, own_states = score_policy(env, reward, own, command, args.steps, args.settle)
        other_row, other_states = score_policy(env, reward, other, command, args.steps, args.settle)
        lateral = speed_response(reward, own_states, np.array(LATERAL), axis=(VY, COMMAND_Y, ERR_VY))
        rows.append({"command": command, "policy": "own", **own_row,
                     "speed_response": speed_response(reward, own_states, speeds),
                     "lateral_response": lateral})  # fmt: skip
        rows.append({"command": command, "policy": "other", **other_row,
                     "speed_response": speed_response(reward, other_states, speeds),
                     "posture_swap": posture_swap(reward, other_states, own_states)})  # fmt: skip
    head = {"run_dir": str(args.run_dir), "other": str(args.other), "objectives": list(reward.scorer.objectives)}
    print(json.dumps({**head, "lambdas": [float(x) for x in reward.lambdas], "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
