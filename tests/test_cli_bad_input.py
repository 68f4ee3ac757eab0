"""Bad input to every subcommand: exit code != 0, one error line naming the file or flag, no traceback, and
nothing written: files already there stay byte-identical and no new file or folder is left behind.

Every case is refused before any rollout or training starts, so the whole matrix runs in seconds.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mapl.cli import build_parser, main
from mapl.errors import ConfigError, MaplError, typed_value
from mapl.objectives.spec import builtin_dir
from mapl.store.label_store import LabelStore
from mapl.training import run_dir as rd
from mapl.training.checkpoints import read_checkpoint
from mapl.training.cli import build_run_config
from mapl.trajectories.buffer import TrajectoryBuffer

from .preferences.helpers import batch, filled_store
from .tiny_runs import TINY_PPO

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
RUN = "myrun"  # names that appear in no message by chance
SWEEP = "mysweep"
CKPT = f"{RUN}/{rd.CHECKPOINT_DIR}/{rd.LATEST}"
GRID = "name: tiny\niterations: 1\nexperiments:\n  main: {methods: [expert], terrains: [plane], seeds: [0]}\n"
CONFIG = "{env: {noise: {enabled: false}}, train: {algorithm: {learning_rate: 0.0005}}}\n"  # any half is invalid
METRICS = "iteration,env_steps,wall_time_s,lin_vel_tracking\n" + "".join(
    f"{i},{256 * i},{i}.5,.{i}\n" for i in range(6)
)  # its first half ends inside a row


# --- the world: one valid file of every kind, copied for each case ---------------------------------------
def _write_run(folder: Path) -> None:
    args = build_parser().parse_args(["train", *TINY_PPO, "--num-envs", "2", "--out", str(folder)])
    folder.mkdir(parents=True)
    rd.save_config(folder, build_run_config(args))
    (folder / rd.CHECKPOINT_DIR).mkdir()
    torch.save({"iter": 0, "actor_state_dict": {"w": torch.zeros(4)}, "infos": {}}, folder / CKPT.split("/", 1)[1])
    (folder / "metrics.csv").write_text(METRICS)


def _write_world(root: Path) -> None:
    root.mkdir()
    (root / "config.yaml").write_text(CONFIG)
    shutil.copy(builtin_dir() / "velocity.yaml", root / "objective.yaml")
    shutil.copy(EXAMPLES / "reward_code_example.py", root / "reward.py")
    (root / "grid.yaml").write_text(GRID)
    buf, traj = TrajectoryBuffer(100), batch(20)
    buf.extend(traj.features, traj.meta, traj.horizon)
    buf.save(root / "traj.npz")
    (root / "store").mkdir()
    with LabelStore.open(root / "store" / "labels.sqlite") as store:
        filled_store(store, n_traj=20, n_pairs=10)
    _write_run(root / RUN)
    shutil.copy(root / CKPT, root / "ckpt.pt")
    _write_run(root / SWEEP / "r0")
    manifest = {"grid": "tiny", "iterations": 2, "runs": [{"run_id": "r0", "method": "expert", "terrain": "plane",
                                                           "seed": 0, "variant": ""}]}  # fmt: skip
    (root / SWEEP / "sweep.json").write_text(json.dumps(manifest))


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bad-input") / "world"
    _write_world(root)
    return root


@pytest.fixture
def w(world, tmp_path, monkeypatch) -> Path:
    """A fresh copy of the world, the working directory of the case."""
    copy = tmp_path / "w"
    shutil.copytree(world, copy)
    monkeypatch.chdir(copy)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    return copy


# --- the bad inputs ----------------------------------------------------------------------------------------
def _make_bad(path: Path, kind: str) -> None:
    """Replace the valid file at ``path`` by a bad one of ``kind``."""
    good = path.read_bytes() if path.is_file() else b""
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "non_utf8":
        path.write_bytes(b"\xff\xfe\x00\x81 not text \xc3\x28")
    elif kind == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif kind == "folder":  # a folder where a file is expected
        path.mkdir()
        (path / "inside.txt").write_text("x")
    elif kind == "file":  # a file where a folder is expected
        path.write_text("x")
    else:
        assert kind == "missing"


ALL = ("missing", "empty", "non_utf8", "truncated", "folder")
NOT_EMPTY = ("missing", "non_utf8", "truncated", "folder")  # an empty config file is a valid "no overrides"
DAMAGED = ("non_utf8", "truncated", "folder")  # a missing or empty store is a new one
NOT_TRUNCATED = ("missing", "empty", "non_utf8", "folder")  # half an objective or reply text is still one
QUICK = ["--num-envs", "1", "--steps", "20", "--posture-envs", "0"]
TRAIN = ["train", "--iterations", "0", "--num-envs", "2", "--no-progress", "--out", "new-run"]
NO_NUM_ENVS = [a for a in TRAIN if a not in ("--num-envs", "2")]  # --num-envs wins over --set env.num_envs

#: (name, argv with {F} where the bad input is named, the bad input's path, its kinds)
FILE_CASES = [
    ("train-config", [*TRAIN, "--config", "{F}"], "config.yaml", NOT_EMPTY),
    ("train-objective", [*TRAIN, "--method", "mapl", "--objective-file", "{F}"], "objective.yaml", NOT_TRUNCATED),
    ("train-reward-code", [*TRAIN, "--method", "llm-reward", "--reward-code", "{F}"], "reward.py", ALL),
    ("train-resume-config", ["train", "--resume", "--out", RUN, "--iterations", "0"], f"{RUN}/config.yaml", ALL),
    ("train-resume-checkpoint", ["train", "--resume", "--out", RUN, "--iterations", "0"], CKPT, ALL),
    ("train-out", [*TRAIN[:-1], "{F}"], "new-run", ("file",)),
    ("eval-config", ["eval", RUN, *QUICK], f"{RUN}/config.yaml", ALL),
    ("eval-checkpoint", ["eval", RUN, *QUICK], CKPT, ALL),
    ("eval-checkpoint-flag", ["eval", RUN, "--checkpoint", "{F}", *QUICK], "ckpt.pt", ALL),
    ("eval-out", ["eval", RUN, "--out", "{F}", *QUICK], "eval.json", ("folder",)),
    ("plot-metrics", ["plot", RUN, "--out", "curve.png"], f"{RUN}/metrics.csv", ALL),
    ("plot-out", ["plot", RUN, "--out", "{F}"], "curve.png", ("folder",)),
    ("collect-checkpoint", ["collect", "--checkpoint", "{F}", "--num-envs", "1", "--out", "t.npz"], "ckpt.pt", ALL),
    ("collect-out", ["collect", "--num-envs", "1", "--steps", "1", "--out", "{F}"], "t.npz", ("folder",)),
    ("label-trajectories", ["label", "--trajectories", "{F}", "--pairs", "2"], "traj.npz", ALL),
    ("label-store", ["label", "--trajectories", "traj.npz", "--store", "{F}"], "store/labels.sqlite", DAMAGED),
    (
        "label-objective",
        ["label", "--trajectories", "traj.npz", "--objective-file", "{F}"],
        "objective.yaml",
        NOT_TRUNCATED,
    ),
    ("labels-export-store", ["labels", "export", "--store", "{F}", "--out", "l.csv"], "store/labels.sqlite", ALL),
    ("labels-export-out", ["labels", "export", "--store", "store/labels.sqlite", "--out", "{F}"], "l.csv", ("folder",)),
    ("loopback-code", ["loopback", "--port", "0", "--code-reply", "{F}"], "reward.py", NOT_TRUNCATED),
    ("accuracy-run", ["accuracy", "--run", "{F}", "--pairs", "1", "--out", "acc"], "ckpt.pt", ALL),
    ("accuracy-out", ["accuracy", "--pairs", "1", "--out", "{F}"], "acc", ("file",)),
    ("sweep-grid", ["sweep", "{F}", "--dry-run", "--runs-dir", "grid-runs"], "grid.yaml", ALL),
    ("sweep-runs-dir", ["sweep", "grid.yaml", "--dry-run", "--runs-dir", "{F}"], "grid-runs", ("file",)),
    ("report-manifest", ["report", SWEEP], f"{SWEEP}/sweep.json", ALL),
    ("report-run-config", ["report", SWEEP], f"{SWEEP}/r0/config.yaml", NOT_TRUNCATED),
    ("report-run-metrics", ["report", SWEEP], f"{SWEEP}/r0/metrics.csv", ("non_utf8", "truncated")),
    ("report-out", ["report", SWEEP, "--out", "{F}"], "rep", ("file",)),
    ("render-config", ["render", RUN, "--seconds", "0.1"], f"{RUN}/config.yaml", ALL),
    ("render-checkpoint", ["render", RUN, "--seconds", "0.1"], CKPT, ALL),
    ("render-out", ["render", RUN, "--seconds", "0.1", "--out", "{F}"], "walk.mp4", ("folder",)),
    ("export-config", ["export", RUN], f"{RUN}/config.yaml", ALL),
    ("export-checkpoint", ["export", RUN], CKPT, ALL),
    ("export-out", ["export", RUN, "--out", "{F}"], "exported", ("file",)),
]

#: (argv, what the error line must name): values of the wrong type, zero or out of range
VALUE_CASES = [
    *[([*TRAIN, "--num-envs", v], "--num-envs") for v in ("abc", "0", "-1")],
    *[([*TRAIN, "--iterations", v], "--iterations") for v in ("abc", "-1")],
    ([*TRAIN, "--threads", "0"], "--threads"),
    ([*TRAIN, "--method", "mapl", "--votes", "0"], "--votes"),
    ([*TRAIN, "--method", "mapl", "--lambdas", "velocity=1.5,stability=1,smoothnes=0.1"], "smoothnes"),
    ([*TRAIN, "--method", "mapl", "--lambdas", "velocity=1.5,stability=1"], "smoothness"),
    ([*TRAIN, "--method", "lava"], "--method"),
    ([*TRAIN, "--set", "train.algorithm.learning_rate=fast"], "train.algorithm.learning_rate"),
    ([*TRAIN, "--set", "train.actor.hidden_dims=[a]"], "train.actor.hidden_dims[0]"),
    ([*TRAIN, "--set", "env.noise.level=fast"], "env.noise.level"),
    ([*TRAIN, "--set", "env.noise=3"], "env.noise"),
    ([*TRAIN, "--set", "env.domain_rand.friction_range=[1]"], "env.domain_rand.friction_range"),
    ([*NO_NUM_ENVS, "--set", "env.num_envs=0"], "num_envs"),
    ([*TRAIN, "--method", "mapl", "--set", "mapl.votes=fast"], "mapl.votes"),
    ([*TRAIN, "--method", "llm-reward", "--set", "llm_reward.max_attempts=x"], "llm_reward.max_attempts"),
    *[(["collect", flag, "0", "--out", "t.npz"], flag) for flag in ("--num-envs", "--horizon", "--steps", "--states")],
    (["collect", "--horizon", "-1", "--out", "t.npz"], "--horizon"),
    (["collect", "--horizon", "abc", "--out", "t.npz"], "--horizon"),
    (["collect", "--horizon", "3", "--out", "t.npz"], "--horizon"),
    (["eval", RUN, "--num-envs", "0"], "--num-envs"),
    (["eval", RUN, "--steps", "10"], "--steps"),
    (["eval", RUN, "--levels", "a,b"], "--levels"),
    (["eval", RUN, "--levels", "-1"], "--levels"),
    (["eval", RUN, "--level-seconds", "0"], "--level-seconds"),
    (["plot", RUN, "--smooth", "0"], "--smooth"),
    (["plot", RUN, "--metric", "speed", "--out", "curve.png"], "speed"),
    (["label", "--trajectories", "traj.npz", "--pairs", "0"], "--pairs"),
    (["label", "--trajectories", "traj.npz", "--batch-size", "abc"], "--batch-size"),
    (["label", "--trajectories", "traj.npz", "--max-reasks", "-1"], "--max-reasks"),
    (["label", "--trajectories", "traj.npz", "--set", "velocity.tolerance=fast"], "--set"),
    (["labels", "export", "--store", "store/labels.sqlite", "--format", "xml"], "--format"),
    *[(["loopback", "--port", v], "--port") for v in ("abc", "-1", "70000")],
    (["accuracy", "--pairs", "0"], "--pairs"),
    (["accuracy", "--num-envs", "0"], "--num-envs"),
    (["accuracy", "--votes", "abc"], "--votes"),
    (["accuracy", "--horizon", "50", "--out", "acc"], "--horizon"),
    (["sweep", "grid.yaml", "--threads", "0"], "--threads"),
    (["sweep", "grid.yaml", "--jobs", "0"], "--jobs"),
    (["render", RUN, "--fps", "0"], "--fps"),
    (["render", RUN, "--width", "abc"], "--width"),
    (["export", RUN, "--opset", "abc"], "--opset"),
    (["export", RUN, "--opset", "5"], "--opset"),
]


def _file_params():
    for name, argv, target, kinds in FILE_CASES:
        for kind in kinds:
            yield pytest.param(argv, target, kind, id=f"{name}-{kind}")


# --- running a case ----------------------------------------------------------------------------------------
def _snapshot(root: Path) -> dict[str, bytes | None]:
    """Every file's bytes and every folder (None) under ``root``."""
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None for p in sorted(root.rglob("*"))}


def run_refused(argv: list[str], root: Path, capsys) -> str:
    """Run ``mapl argv`` in-process; check it is refused with nothing written; returns its one error line."""
    before = _snapshot(root)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert code != 0, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    if not err.startswith("usage:"):  # argparse prints its usage above; anything else prints one line
        assert err.strip() == lines[0], err
    assert _snapshot(root) == before, "files were written or changed"
    return lines[0]


@pytest.mark.parametrize("argv, target, kind", list(_file_params()))
def test_bad_file_is_refused_by_name(argv, target, kind, w, capsys):
    path = w / target
    _make_bad(path, kind)
    line = run_refused([str(path) if a == "{F}" else a for a in argv], w, capsys)
    # the file itself, or (when it is missing from a folder given on the command line) that folder and its name
    assert str(path) in line or target in line or (path.name in line and Path(target).parts[0] in line), line


def _value_id(argv: list[str]) -> str:
    return " ".join(["train", *argv[len(TRAIN) :]] if argv[: len(TRAIN)] == TRAIN else argv)


@pytest.mark.parametrize("argv, name", [pytest.param(a, n, id=_value_id(a)) for a, n in VALUE_CASES])
def test_bad_value_is_refused_by_name(argv, name, w, capsys):
    assert name in run_refused(argv, w, capsys)


# --- the defects of issue 16 (items 6 and 7), each with the message it now gives ------------------------------
DEFECTS = [
    ("non_utf8", "config.yaml", [*TRAIN, "--config", "{F}"], "is not UTF-8 text"),
    ("non_utf8", "objective.yaml", [*TRAIN, "--method", "mapl", "--objective-file", "{F}"], "is not UTF-8 text"),
    ("non_utf8", "reward.py", [*TRAIN, "--method", "llm-reward", "--reward-code", "{F}"], "is not UTF-8 text"),
    (None, None, [*TRAIN, "--set", "train.algorithm.learning_rate=fast"], "must be a number, got 'fast'"),
    ("truncated", "traj.npz", ["label", "--trajectories", "{F}"], "is not a mapl trajectory file"),
    (None, None, ["collect", "--horizon", "0", "--out", "t.npz"], "argument --horizon: must be >= 1, got 0"),
    ("folder", "t.npz", ["collect", "--num-envs", "1", "--steps", "1", "--out", "{F}"], "is a folder"),
    ("random", "ckpt.pt", ["eval", RUN, "--checkpoint", "{F}"], "is not a mapl checkpoint"),
    (None, None, [*TRAIN, "--num-envs", "0"], "argument --num-envs: must be >= 1, got 0"),
    (None, None, [*NO_NUM_ENVS, "--set", "env.num_envs=0"], "num_envs must be >= 1, got 0"),
]


@pytest.mark.parametrize("kind, target, argv, message", DEFECTS, ids=[f"{d[2][0]}-{d[3][:24]}" for d in DEFECTS])
def test_issue_16_defect(kind, target, argv, message, w, capsys):
    if target is not None and kind == "random":
        (w / target).write_bytes(os.urandom(512))
    elif target is not None:
        _make_bad(w / target, kind)
    line = run_refused([str(w / target) if a == "{F}" else a for a in argv], w, capsys)
    assert message in line and "weights_only" not in line and "allow_pickle" not in line


def test_unexpected_errors_are_one_line_unless_debugging(monkeypatch, capsys):
    def boom(args):
        raise KeyError("surprise")

    monkeypatch.setattr("mapl.eval.cli.run_plot", boom)
    monkeypatch.delenv("MAPL_DEBUG", raising=False)
    assert main(["plot", "x"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "KeyError" in err and "MAPL_DEBUG=1" in err and "Traceback" not in err
    monkeypatch.setenv("MAPL_DEBUG", "1")
    with pytest.raises(KeyError):
        main(["plot", "x"])


@pytest.mark.parametrize(
    "target, kind, argv",
    [
        ("config.yaml", "non_utf8", [*TRAIN, "--config", "{F}"]),
        ("traj.npz", "truncated", ["label", "--trajectories", "{F}"]),
        ("ckpt.pt", "non_utf8", ["collect", "--checkpoint", "{F}", "--out", "t.npz"]),
    ],
)
def test_no_traceback_reaches_stderr_of_the_process(target, kind, argv, w):
    _make_bad(w / target, kind)
    argv = [str(w / target) if a == "{F}" else a for a in argv]
    proc = subprocess.run([sys.executable, "-m", "mapl.cli", *argv], capture_output=True, text=True, cwd=w)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("mapl: error: ") and str(w / target) in proc.stderr


# --- the layers below the CLI -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "default, value, expected",
    [
        (1e-3, "5e-4", 5e-4),  # the README's --set train.algorithm.learning_rate=5e-4: YAML reads it as text
        (1e-3, 2, 2.0),
        (24, 16, 16),
        (True, False, False),
        ((0.5, 1.25), [0.4, 2], (0.4, 2.0)),
        ([128, 128], [64], [64]),
        (None, "anything", "anything"),
    ],
)
def test_set_values_take_the_type_of_the_setting(default, value, expected):
    got = typed_value("k", default, value)
    assert got == expected and type(got) is type(expected)


@pytest.mark.parametrize(
    "default, value, message",
    [(1e-3, "fast", "a number"), (1e-3, True, "a number"), (24, 2.5, "an integer"), (True, "yes", "true or false"),
     ((0.5, 1.25), [1], "a list of 2"), ("momq", 3, "a string"), ({}, [1], "a mapping")],
)  # fmt: skip
def test_set_values_of_the_wrong_type_name_the_key(default, value, message):
    with pytest.raises(ConfigError, match=rf"^section\.key must be {message}, got "):
        typed_value("section.key", default, value)


class _Foreign:
    """Pickled by reference: torch's safe loader refuses it and suggests the unsafe one."""


def test_a_checkpoint_holding_objects_is_refused_without_suggesting_unsafe_loading(tmp_path):
    path = tmp_path / "foreign.pt"
    torch.save({"iter": 0, "actor_state_dict": {}, "x": _Foreign()}, path)
    with pytest.raises(MaplError) as info:
        read_checkpoint(path)
    message = str(info.value)
    assert message.startswith(f"{path} is not a mapl checkpoint (") and "_Foreign" in message
    assert "weights_only" not in message and "\n" not in message
