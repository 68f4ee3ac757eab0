"""mapl ui: the JSON API, its validation and its guards, on a small run labelled by the loopback LLM."""

from __future__ import annotations

import http.client
import json
import sqlite3
import threading
from pathlib import Path

import numpy as np
import pytest

from mapl.dev.loopback import LoopbackLLM
from mapl.errors import ConfigError
from mapl.objectives.prompts import build_queries
from mapl.objectives.spec import load_objectives
from mapl.store.label_store import LabelRows, LabelStore
from mapl.teachers.labeler import Labeler, LabelSettings
from mapl.teachers.llm import LLMConfig, LLMTeacher
from mapl.teachers.rule_teacher import RuleTeacher
from mapl.ui.server import make_server

from .preferences.helpers import filled_store

HOSTILE = '<script>window.pwned=1</script><img src=x onerror="window.pwned=2">'


def make_run(run_dir: Path, pairs: int = 6) -> dict:
    """A run folder whose store has LLM labels (real prompts and replies), rule-teacher labels and one hostile
    reply (the first pair's velocity reply, sample 0, with markup around a valid answer)."""
    objectives = load_objectives(["velocity", "stability", "smoothness"])
    with LabelStore.open(run_dir / "labels.sqlite") as store, LoopbackLLM() as server:
        pair_ids = filled_store(store, n_traj=2 * pairs, n_pairs=pairs, qpos=True)
        config = LLMConfig(model="loopback-model", base_url=server.base_url, timeout=5.0, concurrency=2)
        llm = LLMTeacher(config, api_key="test-key")
        settings = LabelSettings(votes=3, batch_size=3, progress=False)
        Labeler(store, llm, build_queries("momq", objectives), settings).label(pair_ids)
        rule = RuleTeacher(sample_flip_rate=0.3)
        Labeler(store, rule, build_queries("momq", objectives), settings).label(pair_ids)
        first = next(r for r in store.labels("velocity") if r["pair_id"] == pair_ids[0] and r["teacher"] == "llm")
        reply = store.get_reply("loopback-model", first["prompt_hash"], 0)
        store.put_reply("loopback-model", first["prompt_hash"], 0, reply.__class__(HOSTILE + reply.text, 10, 5))
    return {"pair_ids": pair_ids, "hostile_hash": first["prompt_hash"]}


@pytest.fixture
def run(tmp_path):
    info = make_run(tmp_path)
    server = make_server(tmp_path / "labels.sqlite", tmp_path, port=0, who="tester")
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield {**info, "server": server, "dir": tmp_path}
    server.shutdown()
    server.server_close()
    server.store.close()


def request(server, method: str, path: str, body=None, headers=None):
    host, port = server.server_address[:2]
    con = http.client.HTTPConnection(host, port, timeout=10)
    heads = {"Host": f"127.0.0.1:{port}", **(headers or {})}
    data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
    if data is not None:
        heads.setdefault("Content-Type", "application/json")
    con.request(method, path, body=data, headers=heads)
    r = con.getresponse()
    out = r.status, dict(r.getheaders()), r.read()
    con.close()
    return out


def test_pages_and_api(run):
    status, heads, body = request(run["server"], "GET", "/")
    assert status == 200 and "script-src 'self'" in heads["Content-Security-Policy"]
    assert b'<script src="/app.js"' in body and b"innerHTML" not in body
    status, heads, body = request(run["server"], "GET", "/api/pairs")
    assert heads["Content-Type"] == "application/json" and heads["X-Content-Type-Options"] == "nosniff"
    pairs = json.loads(body)
    assert [p["pair_id"] for p in pairs] == run["pair_ids"].tolist()
    assert {lab["teacher"] for lab in pairs[0]["labels"]} == {"llm", "rule"}
    status, _, body = request(run["server"], "GET", f"/api/pair?id={run['pair_ids'][0]}")
    pair = json.loads(body)
    llm = [p for p in pair["prompts"] if not p["computed"]]
    assert len(llm) == 3 and all(p["messages"] for p in llm)  # the prompts were rebuilt and match their hashes
    hostile = next(p for p in llm if p["prompt_hash"] == run["hostile_hash"])
    assert hostile["replies"][0]["text"].startswith(HOSTILE)
    assert hostile["replies"][0]["answers"]["velocity"] in (0, 1, 2)  # still parsed around the markup
    assert set(pair["features"]["a"]) >= {"commands", "base_height", "roll_pitch"}


def test_static_app_never_uses_markup_sinks():
    from importlib import resources

    js = resources.files("mapl.ui").joinpath("static", "app.js").read_text()
    for sink in ("innerHTML", "outerHTML", "insertAdjacentHTML", "document.write", "eval(", "new Function"):
        assert sink not in js


def test_label_is_written_with_provenance_and_strictly_checked(run):
    pid = int(run["pair_ids"][1])
    status, _, body = request(
        run["server"], "POST", "/api/label", {"pair_id": pid, "objective": "velocity", "answer": 2}
    )
    assert status == 200 and json.loads(body)["written"]
    with sqlite3.connect(run["dir"] / "labels.sqlite") as con:
        rows = con.execute(
            "SELECT label, votes_2, teacher, model, query FROM labels WHERE pair_id = ? AND teacher = 'human'", (pid,)
        ).fetchall()
    assert rows == [(0.5, 1, "human", "human:tester", "momq")]
    bad = [
        {"pair_id": 999, "objective": "velocity", "answer": 0},
        {"pair_id": pid, "objective": "nope", "answer": 0},
        {"pair_id": pid, "objective": "velocity", "answer": 3},
        {"pair_id": pid, "objective": "velocity", "answer": True},
        {"pair_id": str(pid), "objective": "velocity", "answer": 0},
        {"pair_id": pid, "objective": "velocity", "answer": 0, "teacher": "llm"},
        [pid, "velocity", 0],
    ]
    for b in bad:
        assert request(run["server"], "POST", "/api/label", b)[0] == 400, b
    assert request(run["server"], "POST", "/api/label", b"{not json")[0] == 400
    assert request(run["server"], "POST", "/api/label", b"x" * 5000)[0] == 413
    ok = {"pair_id": pid, "objective": "velocity", "answer": 0}
    assert request(run["server"], "POST", "/api/label", ok, {"Content-Type": "text/plain"})[0] == 415
    assert request(run["server"], "POST", "/api/label", ok, {"Origin": "http://evil.example"})[0] == 403
    assert request(run["server"], "POST", "/api/pairs", ok)[0] == 404


def llm_label(store: LabelStore, pair_id: int, model: str) -> None:
    """An LLM's velocity label "second" (3 votes) for one pair, under ``model``."""
    one = np.ones(1)
    rows = LabelRows(
        np.array([pair_id]), "velocity", "momq", model, one, one, np.array([[0, 3, 0]]), 3, "llm", "h", None
    )
    store.write_labels([rows])


def test_human_label_never_overwrites_another_teacher(tmp_path):
    with LabelStore.open(tmp_path / "labels.sqlite") as store:
        pid = int(filled_store(store, 4, 2)[0])
        llm_label(store, pid, "human:x")
        assert not store.add_human_label(pid, "velocity", 0, "x")
        assert store.labels()[0]["teacher"] == "llm" and store.labels()[0]["label"] == 1
        assert store.add_human_label(pid, "stability", 0, "x") and store.add_human_label(pid, "stability", 1, "x")
        assert [r["label"] for r in store.labels("stability")] == [1.0]
        with pytest.raises(ConfigError):
            store.add_human_label(99, "velocity", 0, "x")


def test_guards(run):
    server = run["server"]
    assert request(server, "GET", "/api/pairs", headers={"Host": "evil.example:80"})[0] == 421
    for path in ("/../labels.sqlite", "/labels.sqlite", "/static/app.js", "/api/pair?id=../1", "/api/pair?id=77"):
        assert request(server, "GET", path)[0] in (400, 404), path
    assert request(server, "DELETE", "/api/label")[0] == 405
    with pytest.raises(ConfigError, match="loopback"):
        make_server(run["dir"] / "labels.sqlite", run["dir"], host="0.0.0.0")


def test_agreement_and_expert(run, tmp_path):
    status, _, body = request(run["server"], "GET", "/api/agreement")
    data = json.loads(body)
    assert set(data["objectives"]) == {"velocity", "stability", "smoothness"} and not data["has_expert"]
    cell = data["objectives"]["velocity"]["pairs"][0]
    assert cell["common"] == len(run["pair_ids"]) and 0 <= cell["agree"] <= cell["common"]

    from mapl.eval import ranking
    from mapl.ui.view import RunView

    terms = [t for ts in ranking.EXPERT_SPLIT.values() for t in ts]
    sums = np.random.default_rng(0).normal(size=(len(run["pair_ids"]), 2, len(terms)))
    meta = json.dumps({"terms": terms, "settings": {}, "info": {}})
    np.savez(run["dir"] / "rollout.npz", pair_ids=run["pair_ids"], traj=np.zeros((len(sums), 2)), sums=sums,
             meta=np.array(meta))  # fmt: skip
    with LabelStore.open(run["dir"] / "labels.sqlite") as store:
        store.add_human_label(int(run["pair_ids"][0]), "velocity", 0, "tester")
        view = RunView(store, run["dir"], "tester")
        got = view.agreement()["objectives"]["velocity"]["expert"]
        llm_y = [r["label"] for r in store.labels("velocity") if r["teacher"] == "llm"]
    # what mapl accuracy reports for these labels
    parts = ranking.expert_parts({t: sums[:, :, j] for j, t in enumerate(terms)})
    want = ranking.agreement(np.array(llm_y), ranking.expert_preference(*parts["velocity"].T))
    human = next(r for r in got if r["source"] == "human:tester")
    assert human["all"]["labeled"] == 1 and human["human_pairs"]["labeled"] == 1
    llm = next(r for r in got if r["source"].startswith("llm:"))
    assert llm["all"] == want and llm["human_pairs"]["labeled"] == 1


def test_human_labels_reach_the_scorer_data(tmp_path):
    """The MAPL loop trains on preference_data(query="momq") of its store: a person's label is in it, and wins."""
    with LabelStore.open(tmp_path / "labels.sqlite") as store:
        pid = int(filled_store(store, 4, 2)[0])
        llm_label(store, pid, "llm-x")
        store.add_human_label(pid, "velocity", 0, "tester")
        data = store.preference_data(["velocity", "stability"], query="momq")
    assert data.pair_ids.tolist() == [pid] and data.label[0, 0] == 0.0 and np.isnan(data.label[0, 1])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--port", "70000"], "must be <= 65535"),
        (["--host", "0.0.0.0"], "not a loopback address"),
        (["--who", "<b>"], "--who"),
        (["--store", "missing.sqlite"], "no label store"),
    ],
)
def test_cli_refuses_bad_input_in_one_line(tmp_path, argv, message, capsys):
    from mapl.cli import main

    with LabelStore.open(tmp_path / "labels.sqlite"):
        pass
    argv = [a.replace("missing.sqlite", str(tmp_path / "missing.sqlite")) for a in argv]
    try:
        code = main(["ui", str(tmp_path), *argv])
    except SystemExit as exc:  # argparse
        code = exc.code
    assert code == 2 and message in capsys.readouterr().err


def test_allow_remote_on_every_address(tmp_path):
    with LabelStore.open(tmp_path / "labels.sqlite") as store:
        filled_store(store, 4, 2)
    server = make_server(tmp_path / "labels.sqlite", tmp_path, host="0.0.0.0", port=0, allow_remote=True)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        port = server.server_address[1]
        assert request(server, "GET", "/api/summary", headers={"Host": f"robot-lab.local:{port}"})[0] == 200
        ok = {"pair_id": 0, "objective": "velocity", "answer": 1}
        cross = {"Host": f"robot-lab.local:{port}", "Origin": "http://evil.example"}
        assert request(server, "POST", "/api/label", ok, cross)[0] == 403
    finally:
        server.shutdown()
        server.server_close()
        server.store.close()
