import json
import time

import numpy as np
import pytest

from mapl.errors import ConfigError
from mapl.objectives.prompts import build_queries, render
from mapl.objectives.spec import load_objectives, parse_objective
from mapl.teachers.rule_teacher import RuleTeacher
from mapl.teachers.teacher import Request

from .helpers import features, pair_batch

EXACT = RuleTeacher(error_rates={"all": 0.0}, sample_flip_rate=0.0)
OBJ = {o.name: o for o in load_objectives(["velocity", "stability", "smoothness", "lapp"])}


def query(name):
    return build_queries("momq", [OBJ[name]])[0]


def good_and_bad(n=10):
    """Trajectory 0 clearly good on every objective, trajectory 1 clearly bad."""
    good, bad = features(n, 0), features(n, 1)
    cmd = np.zeros((n, 6, 3), np.float32)
    cmd[..., 0] = 0.8
    for f in (good, bad):
        f["commands"] = cmd.copy()
    good["lin_vel_xy"] = cmd[..., :2] + 0.02
    good["yaw_rate"] = np.zeros((n, 6, 1), np.float32)
    bad["lin_vel_xy"] = cmd[..., :2] * 0.2
    bad["yaw_rate"] = np.full((n, 6, 1), 0.6, np.float32)
    good["base_height"] = np.full((n, 6, 1), 0.34, np.float32)
    bad["base_height"] = np.full((n, 6, 1), 0.22, np.float32)
    good["lin_vel_z"] = np.zeros((n, 6, 1), np.float32)
    bad["lin_vel_z"] = np.full((n, 6, 1), 0.4, np.float32)
    good["roll_pitch_rate"] = np.zeros((n, 6, 2), np.float32)
    bad["roll_pitch_rate"] = np.full((n, 6, 2), 1.0, np.float32)
    good["roll_pitch"] = np.zeros((n, 6, 2), np.float32)
    bad["roll_pitch"] = np.full((n, 6, 2), 0.3, np.float32)
    good["action_change"] = np.full((n, 6, 1), 8.0, np.float32)
    bad["action_change"] = np.full((n, 6, 1), 40.0, np.float32)
    good["stumble"] = np.zeros((n, 6, 1), np.float32)
    bad["stumble"] = np.full((n, 6, 1), 3.0, np.float32)
    trot = np.array([1, 0, 0, 1], np.float32)
    good["foot_contacts"] = np.tile(trot, (n, 6, 1))
    bad["foot_contacts"] = np.tile(np.array([1, 1, 0, 0], np.float32), (n, 6, 1))
    return good, bad


@pytest.mark.parametrize("name", ["velocity", "stability", "smoothness", "lapp"])
def test_prefers_the_clearly_better_trajectory(name):
    good, bad = good_and_bad()
    assert EXACT.decide(query(name), pair_batch(good, bad))[name].tolist() == [0] * 10
    assert EXACT.decide(query(name), pair_batch(bad, good))[name].tolist() == [1] * 10
    assert EXACT.decide(query(name), pair_batch(good, good))[name].tolist() == [2] * 10


def test_velocity_weights_linear_three_times_yaw():
    good, _ = good_and_bad(1)
    lin, yaw = {k: v.copy() for k, v in good.items()}, {k: v.copy() for k, v in good.items()}
    lin["lin_vel_xy"][..., 0] += 0.3  # linear error 0.3 m/s
    yaw["yaw_rate"][..., 0] += 0.3  # the same error in yaw
    assert EXACT.decide(query("velocity"), pair_batch(lin, yaw))["velocity"].tolist() == [1]


def test_gait_only_breaks_ties():
    good, _ = good_and_bad(1)
    pace = {k: v.copy() for k, v in good.items()}
    pace["foot_contacts"][:] = np.array([1, 1, 0, 0])
    assert EXACT.decide(query("velocity"), pair_batch(pace, good))["velocity"].tolist() == [1]  # tie -> trot
    worse = {k: v.copy() for k, v in good.items()}
    worse["lin_vel_xy"][..., 0] += 0.15  # clearly worse tracking, but a trot
    assert EXACT.decide(query("velocity"), pair_batch(pace, worse))["velocity"].tolist() == [0]


def test_height_deviation_dominates_stability():
    good, _ = good_and_bad(1)
    low = {k: v.copy() for k, v in good.items()}
    low["base_height"][:] = 0.24  # 10 cm low, otherwise perfect
    rocky = {k: v.copy() for k, v in good.items()}
    rocky["roll_pitch_rate"][:] = 0.4
    rocky["lin_vel_z"][:] = 0.05
    assert EXACT.decide(query("stability"), pair_batch(low, rocky))["stability"].tolist() == [1]


def test_a_stumble_outweighs_slightly_rougher_actions():
    good, _ = good_and_bad(1)
    stumbles = {k: v.copy() for k, v in good.items()}
    stumbles["stumble"][0, 2] = 2
    rough = {k: v.copy() for k, v in good.items()}
    rough["action_change"] *= 1.1
    assert EXACT.decide(query("smoothness"), pair_batch(stumbles, rough))["smoothness"].tolist() == [1]


def test_error_rates_match_the_paper_table():
    teacher = RuleTeacher(sample_flip_rate=0.0)
    good, bad = good_and_bad(20000)
    batch = pair_batch(good, bad)
    for name, accuracy in (("velocity", 0.88), ("stability", 0.76), ("smoothness", 0.98), ("lapp", 0.68)):
        got = (teacher.decide(query(name), batch)[name] == 0).mean()
        assert abs(got - accuracy) < 0.015, (name, got)
    sosq = build_queries("sosq", [OBJ["velocity"], OBJ["stability"], OBJ["smoothness"]])[0]
    assert abs((teacher.decide(sosq, batch)["overall"] == 0).mean() - 0.63) < 0.015
    mosq = build_queries("mosq", [OBJ["velocity"], OBJ["stability"], OBJ["smoothness"]])[0]
    got = teacher.decide(mosq, batch)
    assert abs((got["velocity"] == 0).mean() - 0.67) < 0.015 and abs((got["smoothness"] == 0).mean() - 0.98) < 0.015


def test_mistakes_are_persistent_per_pair_and_samples_add_noise():
    teacher = RuleTeacher(sample_flip_rate=0.1, seed=3)
    good, bad = good_and_bad(5000)
    batch = pair_batch(good, bad)
    s0, s1 = (teacher.decide(query("velocity"), batch, sample=k)["velocity"] for k in (0, 1))
    assert 0.1 < (s0 != s1).mean() < 0.25  # independent per-sample flips
    again = teacher.decide(query("velocity"), batch, sample=0)["velocity"]
    assert np.array_equal(s0, again)  # reproducible
    exact_noise = RuleTeacher(sample_flip_rate=0.0, seed=3)
    a0 = exact_noise.decide(query("velocity"), batch, sample=0)["velocity"]
    a1 = exact_noise.decide(query("velocity"), batch, sample=1)["velocity"]
    assert np.array_equal(a0, a1)  # the persistent mistakes do not depend on the sample


def test_overrides_and_validation():
    assert RuleTeacher(error_rates={"velocity": 0.5}).error_rates == {"velocity": 0.5}
    with pytest.raises(ConfigError, match="outside"):
        RuleTeacher(error_rates={"velocity": 1.5})
    no_rule = parse_objective(
        {"name": "x", "title": "X", "fields": [{"feature": "yaw_rate", "label": "l", "text": "t"}],
         "rules": [{"title": "r", "text": "t"}]}, "inline")  # fmt: skip
    with pytest.raises(ConfigError, match="no rule_teacher"):
        EXACT.check(build_queries("momq", [no_rule]))


def test_answers_requests_as_json_text():
    good, bad = good_and_bad(3)
    batch = pair_batch(good, bad)
    q = query("velocity")
    reply = EXACT.ask(Request(q, batch, 0, render(q, batch)))
    assert json.loads(reply.text) == [0, 0, 0]
    mosq = build_queries("mosq", [OBJ["velocity"], OBJ["smoothness"]])[0]
    assert json.loads(EXACT.ask(Request(mosq, batch, 0, render(mosq, batch))).text) == {
        "velocity": [0, 0, 0], "smoothness": [0, 0, 0]}  # fmt: skip


def test_labels_at_least_10k_pairs_per_second():
    teacher = RuleTeacher()
    a, b = features(100_000, 0), features(100_000, 1)
    batch = pair_batch(a, b)
    queries = build_queries("momq", [OBJ["velocity"], OBJ["stability"], OBJ["smoothness"]])
    start = time.perf_counter()
    for q in queries:
        teacher.decide(q, batch)
    rate = 3 * 100_000 / (time.perf_counter() - start)
    assert rate > 10_000, f"{rate:.0f} pair labels/s"
