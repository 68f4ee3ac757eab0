"""Reward code built to break the validator: chains and nestings past Python's parser, powers of powers.

Each is refused with a one-line ``RewardCodeError``, from ``--reward-code`` and from an LLM alike, and the LLM
gets the message back as feedback (an attempt file is written; a rerun does not crash on the cached reply).
"""

from __future__ import annotations

import json

import pytest

from mapl.cli import main
from mapl.dev.loopback import LoopbackLLM
from mapl.methods.reward_code import RewardCodeError, extract_code, validate
from mapl.sim.state_record import FIELDS

from .test_baselines import GOOD, llm_args
from .tiny_runs import TINY_PPO

HEAD = "def compute_reward(s):\n    return "
DEEP = {
    "plus_chain": (HEAD + "+".join(["1"] * 4900), "nested too deeply"),
    "unary_minus": (HEAD + "-" * 9000 + "1", "nested too deeply"),
    "long_sum": (HEAD + "+".join(['s["roll"]'] * 150), "levels deep"),
    "parens": (HEAD + "(" * 250 + "1" + ")" * 250, "syntax error"),
    "right_power": (HEAD + "9 ** 9 ** 9", "power of a power"),
    "left_power": (HEAD + "(9 ** 9) ** 9", "power of a power"),
    "computed_exponent": (HEAD + '2 ** s["roll"]', "np.power"),
    "null_byte": (HEAD + "1\x00", "syntax error"),
}


@pytest.mark.parametrize("name", DEEP)
def test_pathological_code_is_refused_with_one_line(name):
    source, message = DEEP[name]
    for check in (lambda: validate(source, FIELDS), lambda: validate(extract_code(source), FIELDS)):
        with pytest.raises(RewardCodeError, match=message) as info:
            check()
        assert "\n" not in str(info.value)


def test_ordinary_powers_still_pass():
    validate(HEAD + '(s["roll"] ** 2 + s["pitch"] ** 2) ** 0.5 + 2.0 ** -1', FIELDS)


def test_a_deep_reward_code_file_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "deep.py"
    path.write_text(DEEP["plus_chain"][0])
    args = ["train", "--method", "llm-reward", "--reward-code", str(path), "--iterations", "1"]
    assert main([*args, "--out", str(tmp_path / "run"), *TINY_PPO]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1 and "deep.py" in err and "nested" in err


def test_deep_code_from_the_llm_is_fed_back_and_a_rerun_does_not_crash(tmp_path):
    run = tmp_path / "llm"
    deep = "```python\n" + DEEP["unary_minus"][0] + "\n```"
    with LoopbackLLM() as server:
        server.say(deep, GOOD)
        assert main(llm_args(server, run, "--set", "llm_reward.max_attempts=2")) == 0
        feedback = [m["content"] for m in server.bodies[-1]["messages"] if m["role"] == "user"][-1]
        assert "nested too deeply" in feedback
        assert main(["train", "--resume", "--iterations", "1", "--out", str(run), "--no-progress"]) == 0
        assert server.counts["requests"] == 2
    attempts = json.loads((run / "reward_code.json").read_text())["attempts"]
    assert [a["error"] is None for a in attempts] == [False, True]
    assert (run / "reward_code" / "attempt_1.txt").exists()
