"""SIGINT / SIGTERM stop a run at an iteration's end, and ``--resume`` goes on as if the run had never stopped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from mapl.cli import main
from mapl.methods.mapl import MaplLoop
from mapl.sim.locomotion import LocomotionEnv
from mapl.training.trainer import Trainer

from .test_continuation import EXPERT, LLM_REWARD, metrics_but_the_clock, networks, rounds_of
from .test_mapl import TINY

CONTINUATION = ("checkpoints", "continuation.pt")


def default_sigint() -> None:
    """For a child process: Ctrl-C as in a terminal's foreground (a test run in the background ignores it)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(autouse=True)
def sigint_as_in_a_terminal():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def signal_after_iteration(monkeypatch, index: int, *signums: int) -> None:
    finish = Trainer._finish_iteration

    def finish_then_signal(self, iteration, fit):
        finish(self, iteration, fit)
        if iteration == index:
            for signum in signums:
                os.kill(os.getpid(), signum)

    monkeypatch.setattr(Trainer, "_finish_iteration", finish_then_signal)


def signal_at_step(monkeypatch, step_index: int, signum: int) -> None:
    step = LocomotionEnv.step

    def step_then_signal(self, actions):
        out = step(self, actions)
        if self.common_step_counter == step_index:
            os.kill(os.getpid(), signum)
        return out

    monkeypatch.setattr(LocomotionEnv, "step", step_then_signal)


def signal_at_learn_start(monkeypatch, call: int) -> None:
    """The signal arrives inside RSL-RL's ``learn``, before its first iteration (as it sets up its log)."""
    from rsl_rl.utils.logger import Logger

    init, calls = Logger.init_logging_writer, []

    def init_with_signal(self):
        calls.append(1)
        if len(calls) == call:
            os.kill(os.getpid(), signal.SIGTERM)
        return init(self)

    monkeypatch.setattr(Logger, "init_logging_writer", init_with_signal)


def signal_in_round(monkeypatch, after_iteration: int) -> None:
    """The signal arrives while the round after ``after_iteration`` is sampled, labelled and fitted."""
    run_round = MaplLoop.run_round

    def round_with_signal(self, iteration=-1, **kwargs):
        if iteration == after_iteration:
            os.kill(os.getpid(), signal.SIGTERM)
        return run_round(self, iteration, **kwargs)

    monkeypatch.setattr(MaplLoop, "run_round", round_with_signal)


def assert_same_run(whole, split) -> None:
    assert metrics_but_the_clock(split) == metrics_but_the_clock(whole)
    a, b = networks(whole), networks(split)
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
    assert rounds_of(split) == rounds_of(whole)


@pytest.mark.parametrize(
    ("args", "iterations", "arrange", "stopped_after"),
    [
        (EXPERT, 4, lambda mp: signal_after_iteration(mp, 1, signal.SIGTERM), 1),
        (EXPERT, 4, lambda mp: signal_at_step(mp, 12, signal.SIGINT), 1),  # in iteration 1 (8 steps each)
        (EXPERT, 4, lambda mp: signal_at_learn_start(mp, 1), -1),  # after the spread of the episodes' lengths
        # rounds after iterations 1 and 3: a stop in iteration 1 leaves its round to the resume ...
        (TINY, 5, lambda mp: signal_after_iteration(mp, 1, signal.SIGTERM), 1),
        (TINY, 5, lambda mp: signal_after_iteration(mp, 2, signal.SIGINT), 2),  # ... one in iteration 2 is mid-block
        (TINY, 5, lambda mp: signal_in_round(mp, 1), 1),  # a round under way is finished first
        (TINY, 5, lambda mp: signal_at_learn_start(mp, 2), 1),  # the block after that round: none of its iterations
    ],
    ids=[
        "expert-iteration-end",
        "expert-mid-iteration",
        "expert-learn-start",
        "mapl-before-round",
        "mapl-mid-block",
        "mapl-in-round",
        "mapl-learn-start",
    ],  # fmt: skip
)
def test_a_signal_stops_at_an_iteration_end_and_the_resume_is_the_run_that_never_stopped(
    tmp_path, monkeypatch, capsys, args, iterations, arrange, stopped_after
):
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert main(["train", "--iterations", str(iterations), "--out", str(whole), *args]) == 0
    arrange(monkeypatch)
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    code = main(["train", "--iterations", str(iterations), "--out", str(split), *args])
    monkeypatch.undo()
    left = iterations - stopped_after - 1
    err = capsys.readouterr().err
    where = f"after iteration {stopped_after}" if stopped_after >= 0 else "before the first PPO iteration"
    assert code in (130, 143) and f"stopped {where}; to go on exactly" in err
    assert f"--iterations {left}" in err and "Traceback" not in err
    rows = metrics_but_the_clock(split) if (split / "metrics.csv").is_file() else []
    assert split.joinpath(*CONTINUATION).is_file() and len(rows) == stopped_after + 1
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers  # put back
    assert main(["train", "--resume", "--iterations", str(left), "--out", str(split), "--no-progress"]) == 0
    assert_same_run(whole, split)


def test_a_resume_without_a_continuation_stopped_in_its_start_still_spreads_the_episodes_it_goes_on_with(
    tmp_path, monkeypatch
):
    """Its envs all start new episodes together; the stop's continuation says their spread is still due."""
    from mapl.methods.registry import ExpertMethod

    whole, split = tmp_path / "whole", tmp_path / "split"
    for run in (whole, split):
        assert main(["train", "--iterations", "2", "--out", str(run), *EXPERT]) == 0
        run.joinpath(*CONTINUATION).unlink()
    assert main(["train", "--resume", "--iterations", "2", "--out", str(whole), "--no-progress"]) == 0
    monkeypatch.setattr(ExpertMethod, "start", lambda self: os.kill(os.getpid(), signal.SIGTERM))
    assert main(["train", "--resume", "--iterations", "2", "--out", str(split), "--no-progress"]) == 143
    monkeypatch.undo()
    assert main(["train", "--resume", "--iterations", "2", "--out", str(split), "--no-progress"]) == 0
    assert_same_run(whole, split)


def test_a_run_started_ignoring_sigint_keeps_ignoring_it(tmp_path, monkeypatch):
    """As ``nohup`` and a script's background jobs start it: such a run is stopped with SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal_after_iteration(monkeypatch, 1, signal.SIGINT)
    assert main(["train", "--iterations", "3", "--out", str(tmp_path / "run"), *EXPERT]) == 0
    assert len(metrics_but_the_clock(tmp_path / "run")) == 3 and signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_a_second_ctrl_c_stops_at_once(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    signal_after_iteration(monkeypatch, 1, signal.SIGINT, signal.SIGINT)
    assert main(["train", "--iterations", "4", "--out", str(run), *EXPERT]) == 130
    assert "mapl: interrupted" in capsys.readouterr().err
    assert not run.joinpath(*CONTINUATION).exists()


def test_more_sigterms_after_a_stop_request_change_nothing(tmp_path, monkeypatch, capsys):
    """A cluster may signal the process group and every process, and a sweep passes its signal on too."""
    run = tmp_path / "run"
    signal_after_iteration(monkeypatch, 1, signal.SIGTERM, signal.SIGTERM, signal.SIGTERM)
    assert main(["train", "--iterations", "4", "--out", str(run), *EXPERT]) == 143
    assert "stopped after iteration 1; to go on exactly" in capsys.readouterr().err
    assert run.joinpath(*CONTINUATION).is_file()


def test_a_signal_during_the_initial_round_stops_before_the_first_iteration_and_resumes_exactly(
    tmp_path, monkeypatch, capsys
):
    run, whole = tmp_path / "run", tmp_path / "whole"
    signal_in_round(monkeypatch, -1)  # the initial round, in the method's start
    assert main(["train", "--iterations", "3", "--out", str(run), *TINY]) == 143
    err = capsys.readouterr().err
    assert "stopped before the first PPO iteration; to go on exactly from there" in err and "--iterations 3" in err
    monkeypatch.undo()
    assert not (run / "metrics.csv").is_file() or not metrics_but_the_clock(run)
    assert main(["train", "--iterations", "3", "--out", str(run), *TINY]) == 2  # a run is there: --resume it
    assert main(["train", "--resume", "--iterations", "3", "--out", str(run), "--no-progress"]) == 0
    assert main(["train", "--iterations", "3", "--out", str(whole), *TINY]) == 0
    assert_same_run(whole, run)


def test_sigterm_from_outside_stops_a_real_process_in_one_line(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "mapl.cli", "train", "--iterations", "200", "--out", str(run), *EXPERT]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = run / "metrics.csv"
    deadline = time.monotonic() + 120
    while not (metrics.is_file() and len(metrics.read_text().splitlines()) >= 3) and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=120)[1]
    assert proc.returncode == 143, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[0].startswith("mapl: SIGTERM: stopping at the end of this iteration")
    assert lines[-1].startswith("mapl: SIGTERM: stopped after iteration ") and "Traceback" not in err
    assert run.joinpath(*CONTINUATION).is_file()


CTRL_C_IN_A_GROUP = """
import os, signal, sys
from mapl.cli import main
from mapl.methods.sandbox import RewardSandbox

call, calls = RewardSandbox.__call__, []

def call_after_ctrl_c(self, record):
    calls.append(1)
    if len(calls) == 20:  # mid-iteration: a terminal's Ctrl-C, to the whole process group
        os.killpg(0, signal.SIGINT)
    return call(self, record)

RewardSandbox.__call__ = call_after_ctrl_c
sys.exit(main(sys.argv[1:]))
"""


def test_ctrl_c_reaches_the_reward_sandbox_too_and_the_run_still_stops_at_the_iteration_end(tmp_path):
    """The sandbox's worker is in a session of its own, so the iteration's remaining steps still get their reward.
    (The run is a process group of its own here, so that the signal reaches nothing else.)"""
    cmd = [sys.executable, "-c", CTRL_C_IN_A_GROUP, "train", "--iterations", "6", "--out", str(tmp_path / "run"),
           *LLM_REWARD]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, start_new_session=True,
                          preexec_fn=default_sigint)  # fmt: skip
    assert done.returncode == 130, done.stderr
    assert "stopped after iteration" in done.stderr and "Traceback" not in done.stderr


def test_ctrl_c_leaves_the_background_fits_worker_alone_even_while_it_starts(capfd):
    from mapl.methods.round_fit import BackgroundFits

    fits = BackgroundFits()
    fits.start()
    try:
        os.kill(fits._worker.pid, signal.SIGINT)  # while it imports torch
        time.sleep(1.0)
        os.kill(fits._worker.pid, signal.SIGINT)  # and once it waits for jobs
        time.sleep(0.5)
        assert fits._worker.is_alive()
    finally:
        fits.close()
    assert "Traceback" not in capfd.readouterr().err
