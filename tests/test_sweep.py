"""``mapl sweep``: grid expansion, local pool, skip and resume, and the Ray path on a local instance."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from mapl.cli import main
from mapl.errors import ConfigError
from mapl.sweep.grid import load_grid, parse_grid
from mapl.sweep.runner import completed_iterations

from .test_mapl import TINY
from .test_stopping import default_sigint
from .tiny_runs import TINY_PPO

MAPL_ARGS = TINY[len(TINY_PPO) + 4 :]  # after --method mapl --seed 3


def tiny_grid(tmp_path, iterations=2, **extra):
    grid = {
        "name": "tiny",
        "iterations": iterations,
        "common": [a for a in TINY_PPO if a != "--no-progress"],
        "method_args": {"mapl": MAPL_ARGS, "llm-reward": ["--reward-code", "{examples}/reward_code_example.py"]},
        "eval": {"num_envs": 4, "steps": 20, "commands": [0.5], "posture_envs": 4, "posture_samples": 3},
        "experiments": {
            "main": {"methods": ["expert", "llm-reward"], "terrains": ["plane"], "seeds": [0]},
            "ablation": {
                "methods": ["mapl"],
                "seeds": [0],
                "variants": [{"name": "vel", "args": ["--objectives", "velocity"]}],
            },
        },  # fmt: skip
        **extra,
    }
    path = tmp_path / "grid.yaml"
    path.write_text(yaml.safe_dump(grid))
    return path


def test_grid_expands_names_and_dedupes_shared_runs():
    data = {
        "experiments": {
            "a": {"methods": ["expert", "mapl"], "terrains": ["plane", "stairs"], "seeds": [0, 1]},
            "b": {"methods": ["mapl"], "seeds": [0], "variants": [{"name": ""}, {"name": "k1", "args": ["--votes",
                                                                                                      "1"]}]},
        }
    }  # fmt: skip
    grid = parse_grid(data)
    ids = [r.run_id for r in grid.runs]
    assert len(ids) == 9 and "plane/mapl/s0" in ids and "plane/mapl-k1/s0" in ids
    shared = next(r for r in grid.runs if r.run_id == "plane/mapl/s0")
    assert shared.experiments == ("a", "b")
    with pytest.raises(ConfigError, match="unknown method"):
        parse_grid({"experiments": {"a": {"methods": ["ppo"]}}})
    with pytest.raises(ConfigError, match="unknown keys"):
        parse_grid({"experiments": {"a": {"methods": ["mapl"], "seed": [0]}}})


def test_an_experiment_may_set_its_own_budget():
    grid = parse_grid({"iterations": 10, "experiments": {"a": {"methods": ["expert"]},
                                                         "b": {"methods": ["expert"], "terrains": ["stairs"],
                                                               "iterations": 30}}})  # fmt: skip
    assert {r.run_id: r.iterations for r in grid.runs} == {"plane/expert/s0": 10, "stairs/expert/s0": 30}
    with pytest.raises(ConfigError, match="different arguments or budgets"):
        parse_grid({"experiments": {"a": {"methods": ["expert"]}, "b": {"methods": ["expert"], "iterations": 5}}})
    for bad in (0, "ten", True):
        with pytest.raises(ConfigError, match="iterations must be a positive integer"):
            parse_grid({"experiments": {"a": {"methods": ["expert"], "iterations": bad}}})


def test_shipped_grids_cover_every_method_terrain_and_figure():
    for name in ("smoke", "paper"):
        grid = load_grid(name)
        assert {r.method for r in grid.runs} == {"expert", "mapl", "lapp", "llm-reward"}
        assert {r.terrain for r in grid.runs} == {"plane", "waves", "stairs", "obstacles"}
        assert set(grid.experiments) == {"main", "ablation", "potential", "lambda"}
        assert "accuracy" in grid.jobs and grid.eval is not None
    assert len(load_grid("paper").runs) > len(load_grid("smoke").runs) // 2
    cpu = load_grid("cpu")  # the main result at CPU scale: shipped defaults only, no variants
    assert {(r.method, r.terrain) for r in cpu.runs} == {
        (m, t) for m in ("expert", "mapl", "lapp", "llm-reward") for t in ("plane", "waves", "stairs", "obstacles")
    }
    assert {r.variant for r in cpu.runs} == {""} and cpu.eval["levels"] == [0, 3, 6, 9]
    assert {r.iterations for r in cpu.runs if r.terrain == "plane"} == {400}
    assert {r.iterations for r in cpu.runs if r.terrain != "plane"} == {800}


def test_sweep_runs_skips_finished_runs_and_resumes_to_a_longer_budget(tmp_path):
    grid = tiny_grid(tmp_path)
    runs = tmp_path / "runs"
    assert main(["sweep", str(grid), "--runs-dir", str(runs), "--jobs", "2", "--no-progress"]) == 0
    manifest = json.loads((runs / "sweep.json").read_text())
    assert {r["run_id"] for r in manifest["runs"]} == {"plane/expert/s0", "plane/llm-reward/s0", "plane/mapl-vel/s0"}
    for entry in manifest["runs"]:
        assert entry["status"] == "done", entry
        run = runs / entry["run_id"]
        assert completed_iterations(run) == 2 and (run / "eval.json").is_file()
        assert "posture" in json.loads((run / "eval.json").read_text())
    assert manifest["command"].startswith("mapl sweep")

    assert main(["sweep", str(grid), "--runs-dir", str(runs), "--no-progress"]) == 0  # nothing left to do
    manifest = json.loads((runs / "sweep.json").read_text())
    assert {r["status"] for r in manifest["runs"]} == {"skipped"}

    (runs / "plane/expert/s0/eval.json").unlink()  # an interrupted evaluation, and a longer budget for all
    grid = tiny_grid(tmp_path, iterations=3)
    dry = [main(["sweep", str(grid), "--runs-dir", str(runs), "--dry-run"])]
    assert dry == [0]
    assert main(["sweep", str(grid), "--runs-dir", str(runs), "--only", "plane/expert", "--no-progress"]) == 0
    run = runs / "plane/expert/s0"
    assert completed_iterations(run) == 3 and (run / "eval.json").is_file()
    log = (run / "sweep.log").read_text()
    assert "train --resume" in log and log.count("--resume") == 1
    iterations = [int(line.split(",")[0]) for line in (run / "metrics.csv").read_text().splitlines()[1:]]
    assert iterations == [0, 1, 2]


def test_a_failing_run_is_reported_and_the_others_finish(tmp_path, capsys):
    grid = tiny_grid(tmp_path)
    data = yaml.safe_load(grid.read_text())
    data["method_args"]["llm-reward"] = ["--reward-code", str(tmp_path / "missing.py")]
    data["experiments"].pop("ablation")
    grid.write_text(yaml.safe_dump(data))
    runs = tmp_path / "runs"
    assert main(["sweep", str(grid), "--runs-dir", str(runs), "--only", "plane/", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "1 of 2 runs failed" in err and "plane/llm-reward/s0" in err
    assert completed_iterations(runs / "plane/expert/s0") == 2


@pytest.mark.slow
def test_the_same_grid_runs_as_ray_tasks_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    grid = tiny_grid(tmp_path)
    runs = tmp_path / "ray-runs"
    args = ["sweep", str(grid), "--runs-dir", str(runs), "--ray-address", "local", "--only", "expert", "--no-progress"]
    assert main(args) == 0
    manifest = json.loads((runs / "sweep.json").read_text())
    assert [r["status"] for r in manifest["runs"]] == ["done"]
    assert completed_iterations(runs / "plane/expert/s0") == 2


def test_two_sweeps_of_one_grid_merge_their_results_into_one_manifest(tmp_path):
    """``mapl sweep --only A`` and ``--only B`` side by side: sweep.json keeps both, and no write collides."""
    from concurrent.futures import ThreadPoolExecutor

    from mapl.sweep import runner

    grid = load_grid(tiny_grid(tmp_path), runs_dir=tmp_path / "runs")
    grid.runs_dir.mkdir()
    specs = grid.runs[:2]

    def sweep(spec):
        for i in range(40):
            runner._write_manifest(grid, [spec], [{"run_id": spec.run_id, "status": "done", "step": i}], "")

    with ThreadPoolExecutor(2) as pool:
        list(pool.map(sweep, specs))  # re-raises a collision's FileNotFoundError
    runs = {r["run_id"]: r for r in json.loads((grid.runs_dir / "sweep.json").read_text())["runs"]}
    assert [runs[s.run_id]["step"] for s in specs] == [39, 39]
    assert not list(grid.runs_dir.glob("*.tmp"))


def signal_every_process(sweep: subprocess.Popen, signum: int) -> None:
    """As a cluster's scancel does: the sweep and each of its children, one signal each."""
    children = subprocess.run(["pgrep", "-P", str(sweep.pid)], capture_output=True, text=True).stdout.split()
    sweep.send_signal(signum)
    for pid in children:
        os.kill(int(pid), signum)


@pytest.mark.parametrize(
    "how",
    [
        lambda p: os.killpg(p.pid, signal.SIGINT),  # a terminal's Ctrl-C: the sweep's process group
        lambda p: p.send_signal(signal.SIGTERM),
        lambda p: os.killpg(p.pid, signal.SIGTERM),
        lambda p: signal_every_process(p, signal.SIGTERM),  # the run then gets the sweep's SIGTERM as well
    ],
    ids=["ctrl-c", "sigterm-to-the-sweep", "sigterm-to-the-group", "sigterm-to-every-process"],
)
def test_a_stopped_sweep_starts_no_new_run_and_its_runs_stop_at_an_iteration_end(tmp_path, how):
    """(The sweep is a process group of its own here, so that the signal reaches nothing else.)"""
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump({
        "name": "stop", "iterations": 300, "common": [a for a in TINY_PPO if a != "--no-progress"],
        "experiments": {"main": {"methods": ["expert"], "terrains": ["plane"], "seeds": [0, 1]}},
    }))  # fmt: skip
    runs = tmp_path / "runs"
    cmd = [sys.executable, "-m", "mapl.cli", "sweep", str(grid), "--runs-dir", str(runs), "--jobs", "1",
           "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=default_sigint)  # fmt: skip
    first, second = runs / "plane/expert/s0", runs / "plane/expert/s1"
    deadline = time.monotonic() + 120
    while completed_iterations(first) < 2 and completed_iterations(second) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    started, waiting = (first, second) if completed_iterations(first) >= 2 else (second, first)
    how(proc)
    err = proc.communicate(timeout=120)[1]
    assert proc.returncode == 130 and "the sweep stops" in err and "Traceback" not in err, err
    assert (started / "checkpoints" / "continuation.pt").is_file()  # stopped at an iteration's end
    assert 2 <= completed_iterations(started) < 300 and completed_iterations(waiting) == 0
    assert "SIGTERM: stopped after iteration" in (started / "sweep.log").read_text()
    manifest = {r["run_id"]: r for r in json.loads((runs / "sweep.json").read_text())["runs"]}
    assert manifest[f"plane/expert/{started.name}"]["status"] == "stopped"


def test_once_the_sweep_stops_no_child_process_starts(tmp_path):
    """Not even the evaluation of a run whose training ended with its last iteration as the signal came."""
    from mapl.sweep.children import run_child, stop_children, stops_passed_on

    with (tmp_path / "log").open("w") as log:
        with stops_passed_on():
            assert run_child([sys.executable, "-c", "pass"], log) == 0
            stop_children(signal.SIGTERM)
            assert run_child([sys.executable, "-c", "raise SystemExit(3)"], log) is None
        with stops_passed_on():  # a new sweep in the same process starts them again
            assert run_child([sys.executable, "-c", "raise SystemExit(3)"], log) == 3
