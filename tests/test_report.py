"""``mapl report`` on a tiny sweep with every method and variant: every figure and table, valid PNGs."""

from __future__ import annotations

import json
import shutil

import pytest
import yaml

from mapl.cli import main
from mapl.report.report import FIGURES

from .test_sweep import MAPL_ARGS
from .tiny_runs import TINY_PPO

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    grid = {
        "name": "tiny-report",
        "iterations": 2,
        "common": [a for a in TINY_PPO if a != "--no-progress"],
        "method_args": {"mapl": MAPL_ARGS, "lapp": MAPL_ARGS,
                        "llm-reward": ["--reward-code", "{examples}/reward_code_example.py"]},
        "eval": {"num_envs": 4, "steps": 20, "commands": [0.5, 1.0], "posture_envs": 4, "posture_samples": 3,
                 "levels": [0, 9], "level_seconds": 0.4},
        "jobs": {"accuracy": {"command": ["accuracy", "--pairs", "8", "--num-envs", "32", "--no-progress"],
                              "creates": "accuracy.json"}},
        "experiments": {
            "main": {"methods": ["expert", "mapl", "lapp", "llm-reward"], "terrains": ["plane"], "seeds": [0]},
            "rough": {"methods": ["expert"], "terrains": ["stairs"], "seeds": [0]},
            "ablation": {"methods": ["mapl"], "variants": [{"name": "vel", "args": ["--objectives", "velocity"]},
                                                          {"name": "votes-1", "args": ["--votes", "1"]}]},
            "potential": {"methods": ["mapl"],
                          "variants": [{"name": "score", "args": ["--reward-mode", "score"]}]},
            "lambda": {"methods": ["mapl"], "variants": [{"name": "lam-vel-3", "args": ["--lambdas",
                                                                                         "velocity=3,stability=1,smoothness=0.1"]}]},
        },
    }  # fmt: skip
    path = tmp / "grid.yaml"
    path.write_text(yaml.safe_dump(grid))
    runs = tmp / "runs"
    assert main(["sweep", str(path), "--runs-dir", str(runs), "--jobs", "2", "--no-progress"]) == 0
    return runs


def test_report_has_every_figure_and_table_as_valid_pngs(sweep_dir):
    import matplotlib.image as mpimg

    assert main(["report", str(sweep_dir)]) == 0
    report = (sweep_dir / "report" / "report.md").read_text()
    for _, title, filename, _ in FIGURES:
        assert f"## {title}" in report and f"]({filename})" in report, title
        png = sweep_dir / "report" / filename
        assert png.read_bytes()[:8] == PNG_MAGIC
        height, width = mpimg.imread(png).shape[:2]
        assert height > 100 and width > 100
    assert "## Table II: ranking accuracy" in report and "| MOMQ |" in report and "(paper 88%)" in report
    assert "| MAPL |" in report and "| LAPP |" in report and "| LLM Reward |" in report and "| Expert |" in report
    assert "mapl sweep" in report and f"mapl report {sweep_dir}" in report
    assert "not** LLM results" in report  # the rule teacher's numbers are labelled as such
    assert "Not produced" not in report
    assert "## Fixed terrain levels" in report and "| stairs | Expert | 1 | " in report and "| level 9 |" in report


def test_report_names_the_runs_short_of_their_budget(sweep_dir, tmp_path):
    manifest = json.loads((sweep_dir / "sweep.json").read_text())
    for entry in manifest["runs"]:
        if entry["run_id"] == "stairs/expert/s0":
            entry["iterations"] = 5  # as if its experiment's budget had been raised since it ran
    copy = tmp_path / "runs"
    shutil.copytree(sweep_dir, copy, ignore=shutil.ignore_patterns("report"))
    (copy / "sweep.json").write_text(json.dumps(manifest))
    assert main(["report", str(copy)]) == 0
    report = (copy / "report" / "report.md").read_text()
    assert "Not yet at their budget" in report and "`stairs/expert/s0` (2 of 5)" in report
    assert "`plane/expert/s0`" not in report.split("Not yet at their budget")[1].split("\n")[0]


def test_report_refuses_a_folder_without_a_sweep(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "run `mapl sweep GRID" in capsys.readouterr().err


def test_a_run_resumed_past_its_budget_is_read_up_to_it(sweep_dir):
    from mapl.report.figures import SweepRuns

    manifest = json.loads((sweep_dir / "sweep.json").read_text())
    for entry in manifest["runs"]:
        if entry["run_id"] == "plane/expert/s0":
            entry["iterations"] = 1  # it ran 2
    runs = SweepRuns(sweep_dir, manifest)
    metrics = {r.run_id: runs.metrics(r) for r in runs.select(terrain="plane", method="expert")}
    assert metrics["plane/expert/s0"]["iteration"].tolist() == [0.0]
    assert len(runs.metrics(runs.select(method="mapl", terrain="plane")[0])["iteration"]) == 2
