import re

import numpy as np
import pytest
import yaml

from mapl.errors import ConfigError
from mapl.objectives.prompts import build_queries, extract_data, render
from mapl.objectives.spec import builtin_names, load_objective_file, load_objectives

from .helpers import features, pair_batch

GOOD = {
    "name": "calm",
    "title": "Calmness",
    "params": {"limit": 0.5},
    "fields": [{"feature": "yaw_rate", "label": "Yaw rate", "text": "turning speed, below {limit} rad/s"}],
    "rules": [{"title": "No spinning", "text": "Prefer less turning."}],
    "rule_teacher": {"score": "-mean(abs(yaw_rate))", "error_rate": 0.1},
}


def write(tmp_path, data, name="obj.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_builtins_load_with_the_paper_numbers():
    assert set(builtin_names()) >= {"velocity", "stability", "smoothness", "lapp"}
    objs = {o.name: o for o in load_objectives(["velocity", "stability", "smoothness", "lapp"])}
    assert objs["stability"].params["target_height"] == 0.34
    rates = {k: o.rule.error_rate for k, o in objs.items()}
    assert rates == {"velocity": 0.12, "stability": 0.24, "smoothness": 0.02, "lapp": 0.32}
    assert [o.name for o in load_objectives()] == ["velocity", "stability", "smoothness"]


def test_a_user_file_adds_or_replaces_an_objective(tmp_path):
    objs = load_objectives(files=[write(tmp_path, GOOD)])
    assert [o.name for o in objs] == ["velocity", "stability", "smoothness", "calm"]
    replaced = dict(GOOD, name="velocity")
    objs = load_objectives(["velocity"], files=[write(tmp_path, replaced, "v.yaml")])
    assert objs[0].title == "Calmness"


def test_parameters_can_be_overridden_and_reach_the_prompt():
    (obj,) = load_objectives(["stability"], params={"stability.target_height": 0.3})
    text = render(build_queries("momq", [obj])[0], pair_batch(features(2), features(2, 1))).messages[0]["content"]
    assert "0.3 m" in text and "0.34" not in text
    with pytest.raises(ConfigError, match="no parameter"):
        load_objectives(["stability"], params={"stability.nope": 1})
    with pytest.raises(ConfigError, match="not in use"):
        load_objectives(["velocity"], params={"stability.target_height": 1})


@pytest.mark.parametrize(
    "patch, message",
    [
        ({"name": "Bad Name"}, "lower-case"),
        ({"fields": [{"feature": "nope", "label": "x", "text": "y"}]}, "unknown feature 'nope'"),
        ({"fields": []}, "non-empty list"),
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"rules": [{"title": "t"}]}, "missing key 'text'"),
        ({"params": {"limit": "high"}}, "must be a number"),
        ({"rule_teacher": {"score": "-mean(base_height)"}}, "unknown name 'base_height'"),
        ({"rule_teacher": {"score": "-abs(yaw_rate)"}}, "one number per trajectory"),
        ({"rule_teacher": {"score": "mean(yaw_rate)", "error_rate": 1.5}}, "outside"),
        ({"rule_teacher": {"score": "os.system('x')"}}, "only the functions|Attribute"),
        ({"rule_teacher": {"score": "mean(yaw_rate)", "tie_break": "mean(yaw_rate)"}}, "go together"),
        ({"rules": [{"title": "t", "text": "use {unknown}"}]}, "placeholder"),
    ],
)
def test_invalid_files_get_clear_errors(tmp_path, patch, message):
    path = write(tmp_path, {**GOOD, **patch})
    with pytest.raises(ConfigError, match=message) as err:
        load_objective_file(path)
    assert str(path) in str(err.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_objective_file(tmp_path / "none.yaml")
    (tmp_path / "bad.yaml").write_text("name: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_objective_file(tmp_path / "bad.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_objective_file(tmp_path / "list.yaml")
    with pytest.raises(ConfigError, match="unknown objective"):
        load_objectives(["speed"])


SHAPE = re.compile(r'^\d+\) "(\w+)" - .*?, shape \((\d+), (\d+)\):', re.MULTILINE)


@pytest.mark.parametrize("strategy", ["momq", "mosq", "sosq"])
def test_every_prompt_shows_the_shapes_it_claims(strategy):
    objs = load_objectives(["velocity", "stability", "smoothness", "lapp"])
    for query in build_queries(strategy, objs):
        prompt = render(query, pair_batch(features(20), features(20, 1)))
        claimed = {m[0]: (int(m[1]), int(m[2])) for m in SHAPE.findall(prompt.messages[0]["content"])}
        assert set(claimed) == {f.feature for f in query.fields}
        data = extract_data(prompt.messages)
        assert len(data["pairs"]) == 20
        for pair in data["pairs"]:
            for side in ("trajectory_0", "trajectory_1"):
                assert set(pair[side]) == set(claimed)
                for name, shape in claimed.items():
                    assert np.array(pair[side][name]).shape == shape, (query.name, name)


def test_prompts_carry_the_paper_rules():
    objs = load_objectives()
    texts = {q.name: render(q, pair_batch(features(20), features(20, 1))).messages[0]["content"]
             for q in build_queries("momq", objs)}  # fmt: skip
    assert "3 times" in texts["velocity"] and "(6, 2)" in texts["velocity"] and "(6, 4)" in texts["velocity"]
    assert "only when both trajectories" in texts["velocity"]
    assert "0.34 m" in texts["stability"] and "regardless of the other factors" in texts["stability"]
    assert "even if its action smoothness is slightly worse" in texts["smoothness"]
    for text in texts.values():
        assert "20 pairs" in text and "JSON array" in text and "2 if the two trajectories are equally" in text
    mosq = render(build_queries("mosq", objs)[0], pair_batch(features(3), features(3, 1))).messages[0]["content"]
    assert '"velocity", "stability", "smoothness"' in mosq and "JSON object" in mosq
    sosq = render(build_queries("sosq", objs)[0], pair_batch(features(3), features(3, 1))).messages[0]["content"]
    assert "ONE overall judgment" in sosq


def test_the_prompt_hash_follows_the_content():
    q = build_queries("momq", load_objectives(["velocity"]))[0]
    a, b = features(20), features(20, 1)
    assert render(q, pair_batch(a, b)).hash == render(q, pair_batch(a, b)).hash
    assert render(q, pair_batch(a, b)).hash != render(q, pair_batch(b, a)).hash
