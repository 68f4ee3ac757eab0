"""Structured answers, request fields and fitting the context, through the openai client and the loopback server."""

import json

import pytest

from mapl.dev.loopback import LoopbackLLM
from mapl.errors import ConfigError
from mapl.objectives.prompts import build_queries, render
from mapl.objectives.spec import load_objectives
from mapl.teachers.labeler import Labeler, LabelSettings
from mapl.teachers.llm import LLMConfig, LLMTeacher
from mapl.teachers.parsing import parse_reply
from mapl.teachers.structured import Answer, grammar, request_fields, schema

from .helpers import filled_store

OBJECTIVES = load_objectives()
MOMQ = build_queries("momq", OBJECTIVES)
MOSQ = build_queries("mosq", OBJECTIVES)
KEY = "sk-test-structured"


def teacher(server, **config):
    settings = dict(model="m", base_url=server.base_url, timeout=5.0, backoff_base=0.01, concurrency=1)
    return LLMTeacher(LLMConfig(**{**settings, **config}), api_key=KEY)


def label(store, t, pair_ids, queries=MOMQ[:1], **settings):
    return Labeler(store, t, queries, LabelSettings(**{"votes": 1, **settings})).label(pair_ids)


def failures(store):
    return store._con.execute("SELECT kind, detail FROM failures").fetchall()


def test_schemas_and_grammars_describe_the_answer():
    one, many = Answer(3), Answer(2, ("velocity", "stability"))
    assert schema(one) == {
        "type": "array",
        "items": {"type": "integer", "enum": [0, 1, 2]},
        "minItems": 3,
        "maxItems": 3,
    }
    assert schema(many)["required"] == ["velocity", "stability"]
    assert grammar(one) == 'root ::= "[" v "," v "," v "]"\nv ::= [0-2]\n'
    assert '"\\"stability\\":" arr' in grammar(many)
    fmt, body = request_fields("json_schema", one)
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["schema"]["required"] == ["preferences"] and not body
    # an answer wrapped in the json_schema object is read as the array it holds
    assert parse_reply(json.dumps({"preferences": [0, 2, 1]}), 3, ("velocity",)).values.tolist() == [[0, 2, 1]]
    assert request_fields("grammar", one) == (None, {"grammar": grammar(one)})
    with pytest.raises(ConfigError, match="unknown structured-answer mode"):
        LLMConfig(structured="xml")


def test_auto_falls_back_when_the_server_refuses_json_schema_with_a_500(store):
    pair_ids = filled_store(store, n_pairs=20)
    with LoopbackLLM(refuse=("json_schema",)) as server:
        t = teacher(server)
        s = label(store, t, pair_ids, queries=MOMQ)
        kinds = [(b.get("response_format") or {}).get("type") for b in server.received]
    assert s.labels_written == 60 and not s.batches_failed and not s.reply_issues
    assert kinds == ["json_schema", "json_object", "json_object", "json_object"]  # refused once, then kept
    assert server.received[1]["response_format"]["schema"]["maxItems"] == 20
    assert "retries" not in s.teacher and not any(k.startswith("error_") for k in s.teacher)
    assert t.structured_mode == "response_format"
    assert any("refused by the server (fell back): json_schema" in line for line in s.lines())


def test_a_plain_server_error_is_retried_not_taken_for_a_refusal(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    loopback.script("500")
    t = teacher(loopback)
    s = label(store, t, pair_ids)
    assert s.labels_written == 20 and s.teacher["retries"] == 1 and t.structured_mode == "json_schema"


def test_grammar_mode_and_the_generic_extra_body(store, loopback):
    pair_ids = filled_store(store, n_pairs=4)
    extra = {"guided_json": "$schema", "top_k": 5}
    s = label(store, teacher(loopback, structured="grammar", extra_body=extra), pair_ids)
    body = loopback.received[-1]
    assert s.labels_written == 4 and "response_format" not in body
    assert body["grammar"] == grammar(Answer(4)) and body["guided_json"] == schema(Answer(4)) and body["top_k"] == 5


def test_every_request_sends_a_temperature_and_both_length_caps_where_needed(loopback):
    local = teacher(loopback, structured="none")
    kw = local._kwargs([{"role": "user", "content": "x"}], "t", Answer(20), "none")
    assert kw["temperature"] == 1.0 and kw["max_tokens"] == kw["max_completion_tokens"] > 40
    assert "response_format" not in kw and "extra_body" not in kw
    remote = LLMTeacher(LLMConfig(base_url="https://api.openai.com/v1", max_completion_tokens=500), api_key=KEY)
    kw = remote._kwargs([], "t", Answer(20), "json_schema")
    assert kw["max_completion_tokens"] == 500 and "max_tokens" not in kw  # OpenAI refuses max_tokens (reasoning)
    assert "max_completion_tokens" not in LLMTeacher(LLMConfig(), api_key=KEY)._kwargs([], "t", Answer(2), "none")


def test_defaults_follow_the_endpoint():
    local, remote = LLMConfig(base_url="http://127.0.0.1:8080/v1"), LLMConfig(base_url="https://example.com/v1")
    assert (local.in_flight, local.request_timeout, local.prices()) == (1, 900.0, None)
    assert (remote.in_flight, remote.request_timeout, remote.prices()) == (8, 120.0, None)
    assert LLMConfig().prices() == (0.25, 2.0)  # OpenAI's endpoint: gpt-5-mini's list prices
    assert LLMConfig(base_url="http://localhost:1/v1", price_input=0.1).prices() == (0.1, 0.0)
    assert LLMConfig(base_url="http://localhost:1/v1", concurrency=3, timeout=5).in_flight == 3


def test_a_batch_too_long_for_the_context_is_split_and_a_rerun_asks_nothing(store):
    pair_ids = filled_store(store, n_pairs=20)
    prompt = render(MOMQ[0], store.pair_batch(pair_ids[:5]))
    limit = sum(len(m["content"]) for m in prompt.messages) // 4 + 50  # 5 pairs fit, 10 do not
    with LoopbackLLM(context_tokens=limit) as server:
        t = teacher(server)
        s = label(store, t, pair_ids, votes=3)
        answered = server.counts["requests"]
        again = label(store, teacher(server), pair_ids, votes=3, overwrite=True)
        assert server.counts["requests"] == answered  # only refusals again (no completion), the rest cached
    assert s.labels_written == 20 and not s.batches_failed
    assert s.splits == 3 and s.batches == 4  # 20 -> 10 + 10 -> 4 x 5
    assert answered == 4 * 3 and t.context_window == limit
    assert again.labels_written == 20 and again.requests == 0 and again.cache_hits == 12
    assert any("3 batches split" in line for line in s.lines())


def test_a_pair_that_cannot_fit_fails_with_the_servers_reason_in_the_store(store):
    pair_ids = filled_store(store, n_pairs=2)
    with LoopbackLLM(context_tokens=100) as server:
        s = label(store, teacher(server), pair_ids)
    assert s.batches_failed == 2 and s.pairs_without_label == 2 and s.transport_failures == {"context_length": 2}
    rows = failures(store)
    assert [k for k, _ in rows] == ["context_length", "context_length"]
    assert all("maximum context length is 100 tokens" in d for _, d in rows)


def _prompt_tokens(store, pair_ids):
    prompt = render(MOMQ[0], store.pair_batch(pair_ids))
    return sum(len(m["content"]) for m in prompt.messages) // 4


def test_a_reask_that_the_server_refuses_keeps_the_best_answer(store):
    pair_ids = filled_store(store, n_pairs=10)
    with LoopbackLLM(context_tokens=_prompt_tokens(store, pair_ids) + 5) as server:
        server.script("truncate")  # half the answers; the re-ask quoting it does not fit
        s = label(store, teacher(server), pair_ids)
    assert s.reask_failures == {"context_length": 1} and not s.batches_failed and s.batches_done == 1
    assert 0 < s.labels_written < 10 and s.reply_issues["truncated"] == 1


def test_a_reask_that_would_not_fit_the_known_context_is_not_sent(store, loopback):
    pair_ids = filled_store(store, n_pairs=10)
    loopback.script("truncate")
    t = teacher(loopback, context_window=_prompt_tokens(store, pair_ids) + 20)
    s = label(store, t, pair_ids)
    assert s.reasks_skipped == 1 and s.reasks == 0 and loopback.counts["requests"] == 1
    assert 0 < s.labels_written < 10 and not s.batches_failed


def test_mosq_is_constrained_to_an_object_of_arrays(store):
    pair_ids = filled_store(store, n_pairs=3)
    with LoopbackLLM(refuse=("json_schema",)) as server:
        s = label(store, teacher(server), pair_ids, queries=MOSQ)
        fmt = server.received[-1]["response_format"]
    assert s.labels_written == 9 and fmt["schema"]["required"] == ["velocity", "stability", "smoothness"]


def test_a_teacher_may_ask_for_fewer_pairs_per_request(store, loopback):
    pair_ids = filled_store(store, n_pairs=20)
    s = label(store, teacher(loopback, max_pairs=5), pair_ids, batch_size=20)
    assert s.batches == 4 and s.labels_written == 20 and loopback.counts["requests"] == 4
