"""The run config: one loader (preset, method defaults, file, --set, flags, each later one winning), the typed
config and its config.yaml form."""

from __future__ import annotations

import pytest
import yaml

from mapl.config.loader import RunRequest, resolve_run_config
from mapl.config.methods import LAPP_DEFAULTS, LEGACY_SETTINGS, METHOD_DEFAULTS
from mapl.config.presets import PRESETS
from mapl.config.run import RunConfig
from mapl.errors import ConfigError
from mapl.methods.registry import METHODS


def resolve(tmp_path, file: dict | None = None, **request) -> RunConfig:
    path = None
    if file is not None:
        path = tmp_path / "run.yaml"
        path.write_text(yaml.safe_dump(file))
    return resolve_run_config(RunRequest(config_file=path, **request))


def test_each_source_overrides_the_ones_before_it(tmp_path):
    lapp = {"method": "lapp", "terrain": "waves"}
    assert resolve(tmp_path, **lapp).mapl.update_every == LAPP_DEFAULTS["update_every"] == 100
    assert resolve(tmp_path, method="mapl").mapl.update_every == 50  # MAPL's own default
    assert resolve(tmp_path, method="mapl").mapl.early_updates == [10, 25]
    assert resolve(tmp_path, **lapp).mapl.early_updates == []
    file = {"mapl": {"update_every": 30}, "env": {"num_envs": 8}}
    assert resolve(tmp_path, file, **lapp).mapl.update_every == 30
    sets = ["mapl.update_every=40", "env.num_envs=6"]
    assert resolve(tmp_path, file, sets=sets, **lapp).mapl.update_every == 40
    top = resolve(tmp_path, file, sets=sets, num_envs=4, method_flags={"update_every": 50, "votes": None}, **lapp)
    assert top.mapl.update_every == 50 and top.mapl.votes == 3 and top.env.num_envs == 4  # None: not given


def test_a_preset_sizes_the_run_and_the_env_off_the_plane(tmp_path):
    cpu, paper = resolve(tmp_path, method="mapl", terrain="stairs"), resolve(tmp_path, method="mapl", preset="paper")
    assert (cpu.env.num_envs, paper.env.num_envs) == (PRESETS["cpu"].num_envs, PRESETS["paper"].num_envs)
    assert cpu.train["actor"]["hidden_dims"] == [128, 128, 128] and paper.train["actor"]["hidden_dims"][0] == 512
    assert cpu.mapl.scorer == {"embed_dim": 128, "ff_dim": 256} and paper.mapl.scorer == {}
    assert cpu.env.height_scan is False and resolve(tmp_path, terrain="stairs", preset="paper").env.height_scan
    assert resolve(tmp_path, terrain="stairs", sets=["env.height_scan=true"]).env.height_scan  # --set wins
    assert cpu.env.max_init_level == 0 and resolve(tmp_path, terrain="stairs", preset="paper").env.max_init_level == 5
    assert resolve(tmp_path, terrain="stairs", sets=["env.max_init_level=5"]).env.max_init_level == 5


def test_the_backend_flag_wins_over_the_file_and_set(tmp_path):
    sets = ["env.physics.backend=warp"]
    assert resolve(tmp_path, sets=sets, backend="mujoco").env.physics.backend == "mujoco"
    assert resolve(tmp_path, sets=sets).env.physics.backend == "warp"
    assert resolve(tmp_path).env.physics.backend == "mujoco"


def test_flags_reach_only_the_section_that_has_them(tmp_path):
    code = resolve(tmp_path, method="llm-reward", method_flags={"votes": 9, "reward_mode": "potential"})
    assert code.llm_reward.reward_mode == "potential" and code.mapl is None
    assert resolve(tmp_path, method="expert", method_flags={"votes": 9}).mapl is None


@pytest.mark.parametrize("method", sorted(METHOD_DEFAULTS))
def test_the_config_yaml_form_reads_back_to_the_same_config(tmp_path, method):
    config = resolve(tmp_path, method=method, terrain="waves", seed=3, num_envs=4)
    text = yaml.safe_dump(config.to_dict(), sort_keys=False)
    assert "&id" not in text  # no YAML anchors: the file reads as plain settings
    again = RunConfig.from_dict(yaml.safe_load(text))
    assert again == config and again.to_dict() == config.to_dict()


def test_an_older_run_gets_the_settings_it_ran_with(tmp_path):
    data = resolve(tmp_path, method="mapl", num_envs=4).to_dict()
    for key in LEGACY_SETTINGS:
        del data["mapl"][key]
    old = RunConfig.from_dict(data)
    assert old.mapl.privileged_critic is False and old.mapl.terminal_potential == "state"
    assert old.mapl.early_updates == [] and old.mapl.scorer_inputs == "all"
    waves = resolve(tmp_path, method="mapl", terrain="waves", num_envs=4).to_dict()
    del waves["mapl"]["fall_quantile"]  # a folder from before the setting, its other settings today's
    assert RunConfig.from_dict(waves).mapl.fall_quantile is None


def test_mapl_ships_the_fixed_potential_difference_costly_falls_and_a_plain_score_critic(tmp_path):
    mapl = resolve(tmp_path, method="mapl", num_envs=4).mapl
    assert (mapl.reward_mode, mapl.privileged_critic, mapl.value_baseline) == ("potential", True, "potential")
    assert mapl.terminal_potential == "zero" and mapl.early_updates == [10, 25]
    assert mapl.scorer_inputs == "prompt"  # each head reads what its teacher is shown
    for terrain in ("plane", "waves", "stairs", "obstacles"):  # a fall ends low, so that it costs
        assert resolve(tmp_path, method="mapl", num_envs=4, terrain=terrain).mapl.fall_quantile == 0.05
    given = resolve(tmp_path, method="mapl", num_envs=4, sets=["mapl.fall_quantile=0.2"]).mapl
    assert given.fall_quantile == 0.2
    auto = resolve(tmp_path, method="mapl", num_envs=4, sets=["mapl.fall_quantile=auto"]).mapl
    assert auto.fall_quantile == 0.05
    off = resolve(tmp_path, method="mapl", num_envs=4, terrain="waves", sets=["mapl.fall_quantile=null"]).mapl
    assert off.fall_quantile is None
    score = resolve(tmp_path, method="mapl", num_envs=4, terrain="waves", method_flags={"reward_mode": "score"}).mapl
    assert (score.privileged_critic, score.value_baseline, score.fall_quantile) == (False, "none", None)
    lapp = resolve(tmp_path, method="lapp", num_envs=4, terrain="waves").mapl
    assert (lapp.reward_mode, lapp.privileged_critic, lapp.value_baseline) == ("score", False, "none")
    assert lapp.fall_quantile is None and lapp.scorer_inputs == "all"
    with pytest.raises(ConfigError, match="reward_mode"):
        resolve(tmp_path, method="mapl", num_envs=4, method_flags={"reward_mode": "difference"})


@pytest.mark.parametrize(
    ("request_args", "message"),
    [
        ({"method": "nope"}, "unknown method"),
        ({"preset": "huge"}, "unknown preset"),
        ({"method": "mapl", "sets": ["mapl.scorer.embedding=3"]}, "unknown mapl.scorer keys"),
        ({"method": "mapl", "sets": ["mapl.scorer_train.epochs=many"]}, "scorer_train.epochs must be an integer"),
        ({"sets": ["train.actor.class_name=os:system"]}, "class_name"),
        ({"sets": ["env.num_envs=0"]}, "num_envs"),
    ],
)
def test_bad_settings_are_one_line_errors(tmp_path, request_args, message):
    with pytest.raises(ConfigError, match=message) as info:
        resolve(tmp_path, **request_args)
    assert "\n" not in str(info.value)


def test_every_method_has_its_defaults_declared():
    assert set(METHOD_DEFAULTS) == set(METHODS)


def test_one_reward_scale_overridden_keeps_the_other_terms(tmp_path):
    default = resolve(tmp_path, method="expert").env.rewards.scales
    scales = resolve(tmp_path, method="expert", sets=["env.rewards.scales.action_rate=-0.001"]).env.rewards.scales
    assert scales == {**default, "action_rate": -0.001} and len(default) == 10
    file = {"env": {"rewards": {"scales": {"collision": 0}}}}
    assert resolve(tmp_path, file, method="expert").env.rewards.scales == {**default, "collision": 0.0}
    with pytest.raises(ConfigError, match="env.rewards.scales.torques must be a number"):
        resolve(tmp_path, method="expert", sets=["env.rewards.scales.torques=much"])
    with pytest.raises(ConfigError, match=r"unknown expert reward terms \['action_rat'\]"):
        resolve(tmp_path, method="expert", sets=["env.rewards.scales.action_rat=-1"])


def test_lambdas_are_the_paper_s_by_name_or_named_weights(tmp_path):
    from mapl.rewards.lambdas import PAPER_LAMBDAS, aggregation_weights

    heads = ["velocity", "stability", "smoothness"]
    paper = resolve(tmp_path, method="mapl", terrain="stairs", sets=["mapl.lambdas=paper"]).mapl.lambdas
    assert aggregation_weights(heads, paper, "stairs").tolist() == list(PAPER_LAMBDAS["stairs"].values())
    assert aggregation_weights(["lapp"], "paper", "stairs").tolist() == [1.0]
    given = resolve(tmp_path, {"mapl": {"lambdas": {"velocity": 2, "stability": 1, "smoothness": 0}}}, method="mapl")
    assert given.mapl.lambdas == {"velocity": 2.0, "stability": 1.0, "smoothness": 0.0}
    for bad in ("fast", [1.5, 1, 0.1], {"velocity": "high"}):
        with pytest.raises(ConfigError, match="mapl.lambdas must be null, 'paper' or objective: weight pairs"):
            resolve(tmp_path, {"mapl": {"lambdas": bad}}, method="mapl")


def test_a_new_run_writes_its_weights_out_and_an_old_run_keeps_the_paper_s():
    from mapl.cli import build_parser
    from mapl.config.methods import stored_mapl_config
    from mapl.rewards.lambdas import LAMBDA_PRESETS
    from mapl.training.cli import build_run_config

    args = build_parser().parse_args(["train", "--method", "mapl", "--terrain", "stairs"])
    written = build_run_config(args).mapl.lambdas
    assert written == pytest.approx(LAMBDA_PRESETS["stairs"]) and written["smoothness"] == pytest.approx(0.025)
    assert stored_mapl_config({"lambdas": None}).lambdas == "paper"  # a config.yaml of before 2026-12-22
    assert stored_mapl_config({"lambdas": written}).lambdas == written
