"""The LLM teacher through the real openai client against the loopback server."""

import time

import numpy as np
import pytest

from mapl.objectives.prompts import build_queries
from mapl.objectives.spec import load_objectives
from mapl.teachers.labeler import Labeler, LabelSettings
from mapl.teachers.llm import LLMConfig, LLMTeacher, retry_after_seconds
from mapl.teachers.rule_teacher import RuleTeacher

from .helpers import filled_store

OBJECTIVES = load_objectives()
MOMQ = build_queries("momq", OBJECTIVES)
SECRET = "sk-test-DO-NOT-STORE-0123456789"


def teacher(server, **config):
    settings = dict(model="loopback-model", base_url=server.base_url, timeout=2.0, backoff_base=0.01, concurrency=4)
    return LLMTeacher(LLMConfig(**{**settings, **config}), api_key=SECRET)


def label(store, t, pair_ids, queries=MOMQ, **settings):
    return Labeler(store, t, queries, LabelSettings(**settings)).label(pair_ids)


def test_llm_labels_agree_with_the_rule_teacher(store, loopback):
    pair_ids = filled_store(store, n_pairs=40)
    s = label(store, teacher(loopback), pair_ids, votes=1)
    assert s.batches_done == 6 and s.requests == 6 and s.labels_written == 120 and not s.reply_issues
    exact = RuleTeacher(error_rates={"all": 0.0}, sample_flip_rate=0.0)
    label(store, exact, pair_ids, votes=1)
    names = [o.name for o in OBJECTIVES]
    via_http = store.preference_data(names, model="loopback-model").label
    direct = store.preference_data(names, model="rule-teacher").label
    assert (via_http == direct).mean() > 0.95  # the prompt rounds values to 3 decimals
    assert s.teacher["prompt_tokens"] > 0 and "cost_usd" not in s.teacher  # a loopback server has no price
    assert not any("cost" in line for line in s.lines())
    priced_teacher = teacher(loopback, price_input=1.0, price_output=2.0, temperature=0.5)  # new cache key
    priced = label(store, priced_teacher, pair_ids, votes=1, overwrite=True)
    assert priced.teacher["cost_usd"] > 0 and any("cost: $" in line for line in priced.lines())


def test_a_rerun_is_served_entirely_from_the_cache(store, loopback):
    pair_ids = filled_store(store, n_pairs=40)
    t = teacher(loopback)
    first = label(store, t, pair_ids, votes=3)
    asked = loopback.counts["requests"]
    assert asked == first.requests == 3 * 3 * 2
    skipped = label(store, t, pair_ids, votes=3)
    assert skipped.batches_skipped == 6 and skipped.requests == 0
    revoted = label(store, teacher(loopback), pair_ids, votes=3, overwrite=True)
    assert revoted.cache_hits == asked and revoted.requests == 0 and revoted.teacher["http_requests"] == 0
    assert loopback.counts["requests"] == asked


def test_retries_honour_retry_after_and_survive_errors_and_drops(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script("429:0.3", "500", "drop", "503")
    start = time.perf_counter()
    s = label(store, teacher(loopback, concurrency=1), pair_ids, queries=MOMQ[:1], votes=1)
    assert time.perf_counter() - start >= 0.3
    assert s.batches_done == 1 and s.requests == 1
    assert s.teacher["retries"] == 4 and s.teacher["http_requests"] == 5
    assert s.teacher["error_rate_limited"] == 1 and s.teacher["error_server_error"] == 2
    assert s.teacher["error_connection"] == 1


def test_a_reply_slower_than_the_timeout_is_retried(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script("slow:1.0")
    s = label(store, teacher(loopback, timeout=0.5, concurrency=1), pair_ids, queries=MOMQ[:1], votes=1)
    assert s.teacher["error_timeout"] == 1 and s.batches_done == 1


def test_giving_up_fails_the_batch_and_a_rerun_asks_only_what_is_missing(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script("500", "500")  # the first request gives up after 1 retry; the other two samples succeed
    s = label(store, teacher(loopback, concurrency=1, max_retries=1), pair_ids, queries=MOMQ[:1], votes=3)
    assert s.batches_failed == 1 and s.labels_written == 0 and s.transport_failures["server_error"] == 1
    assert store.counts()["failures"] == 1
    s = label(store, teacher(loopback), pair_ids, queries=MOMQ[:1], votes=3)
    assert s.batches_done == 1 and s.requests == 1 and s.cache_hits == 2
    assert max(loopback.answered.values()) == 1  # no answered request was asked again


def test_malformed_replies_are_recovered_or_reasked(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script("fence", "garbage", "truncate", "short", "bad_value", "prose", "trailing_comma")
    s = label(store, teacher(loopback, concurrency=1), pair_ids, queries=MOMQ[:1], votes=3)
    assert s.batches_done == 1 and s.labels_written == 20
    # sample 1: garbage -> truncate -> short (gives up, keeps the truncated prefix); sample 2: bad_value -> prose
    assert s.reasks == 3
    for kind in ("code_fence", "no_array", "truncated", "wrong_length", "bad_value", "text_around_json"):
        assert s.reply_issues[kind] >= 1, kind
    row = store.labels()[0]
    assert row["votes_0"] + row["votes_1"] + row["votes_2"] == 3


def test_hopeless_replies_leave_pairs_unlabeled_without_crashing(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script(*["garbage"] * 3)  # K=1, the first answer and 2 re-asks
    s = label(store, teacher(loopback, concurrency=1), pair_ids, queries=MOMQ[:1], votes=1, max_reasks=2)
    assert s.batches_failed == 1 and s.labels_written == 0 and s.pairs_without_label == 20
    assert store.counts()["failures"] == 1


def test_the_budget_stops_the_run_cleanly_and_a_rerun_finishes(store, loopback):
    pair_ids = filled_store(store, n_pairs=40)
    s = label(store, teacher(loopback, concurrency=1, max_requests=4), pair_ids, votes=3)
    assert s.stopped.startswith("budget_exhausted") and s.batches_done == 1 and s.labels_written == 20
    s = label(store, teacher(loopback), pair_ids, votes=3)
    assert s.batches_done == 5 and s.batches_skipped == 1 and s.cache_hits == 1
    assert max(loopback.answered.values()) == 1


def test_a_refused_key_stops_the_run(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script("401")
    s = label(store, teacher(loopback, concurrency=1), pair_ids, queries=MOMQ[:1], votes=1)
    assert s.stopped.startswith("auth") and s.labels_written == 0
    assert SECRET not in s.stopped


def test_requests_run_concurrently(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.delay = 0.25
    start = time.perf_counter()
    s = label(store, teacher(loopback, concurrency=8), pair_ids, votes=3)  # 9 requests
    assert s.requests == 9 and time.perf_counter() - start < 1.5  # serial would take 2.25 s


def test_mosq_and_sosq_through_http(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    s = label(store, teacher(loopback), pair_ids, queries=build_queries("mosq", OBJECTIVES), votes=1)
    assert s.requests == 1 and s.labels_written == 60
    s = label(store, teacher(loopback), pair_ids, queries=build_queries("sosq", OBJECTIVES), votes=1)
    assert s.requests == 1 and s.labels_written == 20
    assert {r["objective"] for r in store.labels() if r["query"] == "sosq"} == {"overall"}


def test_the_key_is_not_stored(store, loopback, tmp_path):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script("401")
    label(store, teacher(loopback, concurrency=1), pair_ids, queries=MOMQ[:1], votes=1)
    label(store, teacher(loopback), pair_ids, votes=1)
    for path in tmp_path.rglob("*"):
        if path.is_file():
            assert SECRET.encode() not in path.read_bytes(), path


@pytest.mark.parametrize(
    "headers, expected",
    [({"retry-after": "2"}, 2.0), ({"retry-after-ms": "250"}, 0.25), ({}, None), ({"retry-after": "soon"}, None)],
)
def test_retry_after_parsing(headers, expected):
    assert retry_after_seconds(headers) == expected


def test_the_api_key_comes_from_the_environment(monkeypatch):
    from mapl.errors import ConfigError
    from mapl.teachers.llm import resolve_api_key

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("MAPL_LLM_API_KEY", raising=False)
    with pytest.raises(ConfigError, match="OPENAI_API_KEY"):
        resolve_api_key(None)
    assert resolve_api_key("http://127.0.0.1:8000/v1") == "not-needed"
    monkeypatch.setenv("OPENAI_API_KEY", "a")
    monkeypatch.setenv("MAPL_LLM_API_KEY", "b")
    assert resolve_api_key(None) == "b"
    assert "user" not in str(LLMConfig(base_url="http://user:pw@host:1/v1?k=s").public()["base_url"])
    np.testing.assert_equal(LLMConfig().public()["model"], "gpt-5-mini")
