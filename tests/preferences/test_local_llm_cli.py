"""``mapl llm-server`` without the real model: the missing-extra error and the server's command line."""

import importlib.util
from pathlib import Path

import pytest

from mapl.cli import main
from mapl.teachers import local_server
from mapl.teachers.local_server import MODEL_ALIAS, ServerSettings


def test_a_missing_extra_is_one_line_naming_the_install(monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "llama_cpp" else real(name, *a))
    assert main(["llm-server", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "local-llm extra is not installed (no llama_cpp" in err
    assert "CMAKE_ARGS=-DGGML_NATIVE=OFF pip install 'mapl[local-llm]'" in err


def test_the_server_runs_on_loopback_with_one_thread_and_the_full_context():
    cmd = ServerSettings().command(Path("model.gguf"), 8080)
    flags = dict(zip(cmd[3::2], cmd[4::2], strict=True))
    assert cmd[1:3] == ["-m", "llama_cpp.server"]
    assert flags["--host"] == "127.0.0.1" and flags["--model_alias"] == MODEL_ALIAS
    assert flags["--n_threads"] == flags["--n_threads_batch"] == "1" and flags["--n_ctx"] == "8192"
    assert flags["--logits_all"] == "False"


def test_the_model_is_found_in_the_installed_package():
    pytest.importorskip(local_server.MODEL_PACKAGE, reason="the local-llm extra is not installed")
    path = local_server.bundled_model()
    assert path.name == local_server.MODEL_FILE and path.stat().st_size > 50e6
