"""Against the real SmolLM2-135M-Instruct through llama.cpp's server (the local-llm extra; marker local_llm).

About a minute on two busy cores: one server start per test, short prompts (the smoothness objective, 2 pairs).
"""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mapl.objectives.prompts import build_queries
from mapl.objectives.spec import load_objectives
from mapl.teachers.labeler import Labeler, LabelSettings
from mapl.teachers.llm import LLMConfig, LLMTeacher
from mapl.teachers.local_server import INSTALL, MODEL_ALIAS, LocalLLMServer, ServerSettings, missing_extra

from .helpers import filled_store

MISSING = missing_extra()
REASON = f"the local-llm extra is not installed (no {', '.join(MISSING)}): {INSTALL}"
pytestmark = [pytest.mark.local_llm, pytest.mark.skipif(bool(MISSING), reason=REASON)]


def label(store, server, pair_ids, objective, **settings):
    teacher = LLMTeacher(LLMConfig(model=MODEL_ALIAS, base_url=server.base_url))
    queries = build_queries("momq", load_objectives([objective]))
    return teacher, Labeler(store, teacher, queries, LabelSettings(votes=1, **settings)).label(pair_ids)


def test_a_constrained_request_is_parsed_stored_and_cached(store, tmp_path):
    pair_ids = filled_store(store, n_pairs=2)
    with LocalLLMServer(ServerSettings(port=0), tmp_path / "server.log") as server:
        teacher, s = label(store, server, pair_ids, "smoothness")
        again_teacher, again = label(store, server, pair_ids, "smoothness", overwrite=True)
    assert s.labels_written == 2 and s.requests == 1 and s.reasks == 0 and not s.batches_failed
    assert set(s.reply_issues) <= {"text_around_json"}  # constrained: a JSON array of 2 values, nothing to re-ask
    assert s.teacher["structured_refused_json_schema"] == 1 and teacher.structured_mode == "response_format"
    (text,) = [row[0] for row in store._con.execute("SELECT text FROM replies")]
    values = json.loads(text)
    assert len(values) == 2 and set(values) <= {0, 1, 2}
    labels = store.preference_data(["smoothness"], model=MODEL_ALIAS).label
    assert np.isfinite(labels).all()
    assert again.requests == 0 and again.cache_hits == 1 and again_teacher.usage()["http_requests"] == 0


def test_a_prompt_longer_than_the_context_is_split_then_fails_with_the_servers_reason(store, tmp_path):
    pair_ids = filled_store(store, n_pairs=2)
    with LocalLLMServer(ServerSettings(port=0, context=512), tmp_path / "server.log") as server:
        teacher, s = label(store, server, pair_ids, "velocity")
    assert s.splits == 1 and s.batches_failed == 2 and s.transport_failures == {"context_length": 2}
    assert teacher.context_window == 512
    details = [row[0] for row in store._con.execute("SELECT detail FROM failures")]
    assert len(details) == 2 and all("maximum context length is 512 tokens" in d for d in details)


def test_the_command_prints_its_url_and_stops_on_sigterm(tmp_path):
    cmd = [sys.executable, "-m", "mapl.cli", "llm-server", "--port", "0", "--log", str(tmp_path / "server.log")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        first = proc.stdout.readline()
        assert first.startswith(f"{MODEL_ALIAS} at http://127.0.0.1:") and "/v1" in first
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "llm-server stopped" in out
