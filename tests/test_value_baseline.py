"""The potential as the critic's baseline, and the class names a run config may give RSL-RL."""

from __future__ import annotations

import pytest
import torch
import yaml
from tensordict import TensorDict

from mapl.config.methods import mapl_config_from_dict
from mapl.config.ppo import check_class_names, make_train_config
from mapl.errors import ConfigError
from mapl.rewards.learned import CRITIC_SIGMA_COLUMN
from mapl.rewards.value_baseline import CLASS_NAME, PotentialBaselineCritic


def test_the_critic_is_its_network_minus_the_scaled_potential_column():
    torch.manual_seed(0)
    obs = TensorDict({"policy": torch.randn(5, 4), "critic": torch.randn(5, 7)}, batch_size=[5])
    groups = {"actor": ["policy"], "critic": ["critic"]}
    critic = PotentialBaselineCritic(obs, groups, "critic", 1, hidden_dims=[8], potential_scale=0.5, residual_scale=0.1)
    plain = 0.1 * critic.mlp(obs["critic"])
    expected = plain - 0.5 * obs["critic"][:, CRITIC_SIGMA_COLUMN : CRITIC_SIGMA_COLUMN + 1]
    torch.testing.assert_close(critic(obs), expected)
    shifted = obs.clone()
    shifted["critic"][:, CRITIC_SIGMA_COLUMN] += 2.0  # the network sees the column too; the baseline moves by 1
    torch.testing.assert_close(critic(shifted) - 0.1 * critic.mlp(shifted["critic"]), expected - plain - 1.0)


def test_the_baseline_needs_the_privileged_critic_and_the_potential_reward():
    mapl_config_from_dict({"privileged_critic": True, "value_baseline": "potential", "reward_mode": "potential"})
    fixed = {"reward_mode": "potential", "privileged_critic": True}
    assert mapl_config_from_dict(fixed).value_baseline == "potential"  # "auto": with both
    assert mapl_config_from_dict({}).value_baseline == "potential"  # the shipped defaults: both
    assert mapl_config_from_dict({"reward_mode": "score"}).value_baseline == "none"  # the score: a plain critic
    assert mapl_config_from_dict({**fixed, "privileged_critic": False}).value_baseline == "none"
    bad_settings = (
        {"privileged_critic": False, "value_baseline": "potential", "reward_mode": "potential"},
        {"privileged_critic": True, "value_baseline": "potential", "reward_mode": "score"},
        {"value_baseline": "yes"},
    )
    for bad in bad_settings:
        with pytest.raises(ConfigError):
            mapl_config_from_dict(bad)


def test_a_config_may_not_name_a_class_in_another_module():
    assert make_train_config("cpu", critic={"class_name": CLASS_NAME})["critic"]["class_name"] == CLASS_NAME
    for name in ("os:system", "subprocess.Popen", "builtins:eval"):
        with pytest.raises(ConfigError, match="class_name"):
            make_train_config("cpu", critic={"class_name": name})
        with pytest.raises(ConfigError, match="algorithm.class_name"):
            check_class_names({"algorithm": {"class_name": name}})


def test_a_run_folder_whose_config_names_a_foreign_class_is_refused_on_resume(tmp_path, capsys):
    from mapl.cli import main
    from mapl.training import run_dir as rd

    run = tmp_path / "run"
    run.mkdir()
    config = {"method": "expert", "seed": 0, "env": {"terrain": "plane"}, "train": make_train_config("cpu")}
    config["train"]["actor"]["class_name"] = "os:system"
    (run / rd.CONFIG_FILE).write_text(yaml.safe_dump(config))
    assert main(["train", "--resume", "--out", str(run)]) != 0
    err = capsys.readouterr().err
    assert "class_name" in err and "Traceback" not in err
