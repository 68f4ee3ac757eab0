# A reward function in the language `mapl train --method llm-reward` accepts (docs/baselines.md).
# Written by hand for this project as an example and as the loopback server's reply; it is not an LLM's.
# Try it offline:   mapl train --method llm-reward --reward-code examples/reward_code_example.py
# or as the "LLM":  mapl loopback --code-reply examples/reward_code_example.py   (then --llm-base-url ...)

TARGET_HEIGHT = 0.34
SIGMA = 0.25


def compute_reward(s):
    lin_err = np.sum(np.square(s["base_lin_vel"][:, :2] - s["commands"][:, :2]), axis=1)
    yaw_err = np.square(s["base_ang_vel"][:, 2] - s["commands"][:, 2])
    trot = 0.5 * ((s["foot_contacts"][:, 0] == s["foot_contacts"][:, 3]) + 0.0) + 0.5 * (
        (s["foot_contacts"][:, 1] == s["foot_contacts"][:, 2]) + 0.0
    )
    return {
        "lin_tracking": 1.5 * np.exp(-lin_err / SIGMA),
        "yaw_tracking": 0.5 * np.exp(-yaw_err / SIGMA),
        "height": -2.0 * np.abs(s["base_height"] - TARGET_HEIGHT),
        "vertical": -0.5 * np.square(s["base_lin_vel"][:, 2]),
        "rocking": -0.05 * np.sum(np.square(s["base_ang_vel"][:, :2]), axis=1),
        "smooth": -0.01 * s["action_change"],
        "stumble": -0.2 * s["stumble"],
        "trot": 0.05 * trot,
    }
