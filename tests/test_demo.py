"""``mapl demo`` at toy size: it trains, plots, prints before and after, and continues instead of restarting."""

from __future__ import annotations

import pytest

from mapl.cli import main

TOY = ["--num-envs", "32", "--no-video", "--no-progress"]


def rows(run) -> int:
    return (run / "metrics.csv").read_text().count("\n") - 1


@pytest.mark.slow
def test_the_demo_trains_plots_summarises_and_continues(tmp_path, capsys):
    run = tmp_path / "demo"
    assert main(["demo", "--out", str(run), "--iterations", "1", *TOY]) == 0
    out = capsys.readouterr().out
    assert "linear velocity tracking" in out and "base height" in out and "before" in out
    assert "rule teacher, a scripted stand-in for an LLM" in out
    assert (run / "learning_curve.png").stat().st_size > 1000 and rows(run) == 1
    config = (run / "config.yaml").read_text()
    assert "fall_quantile: null" in config  # the demo's departures
    assert "scorer_update: finetune" in config and "scorer_train:\n    threads: 0" in config
    assert main(["demo", "--out", str(run), "--iterations", "1", *TOY]) == 0  # nothing left to train
    assert rows(run) == 1
    assert main(["demo", "--out", str(run), "--iterations", "2", *TOY]) == 0  # one more, resumed
    assert rows(run) == 2


@pytest.mark.slow
def test_a_demo_stopped_by_a_signal_in_its_initial_round_goes_on_when_run_again(tmp_path, monkeypatch, capsys):
    from .test_stopping import signal_in_round

    run = tmp_path / "demo"
    signal_in_round(monkeypatch, -1)
    assert main(["demo", "--out", str(run), "--iterations", "1", *TOY]) == 143
    assert "the same mapl demo command goes on" in capsys.readouterr().err
    monkeypatch.undo()
    assert main(["demo", "--out", str(run), "--iterations", "1", *TOY]) == 0  # resumed from before iteration 0
    assert rows(run) == 1
