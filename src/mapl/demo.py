"""``mapl demo``: a short MAPL run on the plane that shows what it learned.

It trains MAPL with the offline rule teacher (a scripted stand-in for an LLM) and its shipped defaults but two
(``DEMO_SETTINGS``), then writes a learning-curve PNG and two clips, the initial policy and the trained one, and
prints linear tracking and base height before and after. Rerunning it on the same folder continues an
interrupted run instead of starting over.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

from mapl.errors import MaplError
from mapl.run_folder import RunFolder

DEFAULT_OUT = "runs/demo-mapl"
DEFAULT_ITERATIONS = 120
# A fall ends in potential 0, not in sigma's 5% quantile: the robots walk in half the env steps (tracking 0.7 after
# about 100 iterations instead of 180), at the price of more falls (docs/benchmarks.md, section 2f). Rounds after
# the first fine-tune the last scorer (a quarter of a round's work; the same plane results on 3 seeds,
# docs/benchmarks.md, "Fine-tune rounds"). The demo runs alone, so its rounds train on every thread, a shard each.
DEMO_SETTINGS = ("mapl.fall_quantile=null", "mapl.scorer_update=finetune", "mapl.scorer_train.threads=0")
LAST = 10  # iterations averaged for "after"
SHOWN = (("lin_vel_tracking", "linear velocity tracking (0-1)"), ("base_height", "base height (m)"))


def register(subparsers: argparse._SubParsersAction) -> None:
    from mapl.arg_types import positive_int

    p = subparsers.add_parser(
        "demo",
        help="a short MAPL run on the plane with before/after numbers, a learning curve and two clips",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", default=DEFAULT_OUT, help=f"run folder (default: {DEFAULT_OUT})")
    p.add_argument("--iterations", type=positive_int, default=DEFAULT_ITERATIONS, help="PPO iterations in all")
    p.add_argument("--num-envs", type=positive_int, default=None, help="robots (default: the CPU preset's 1024)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=4.0, help="length of each clip (simulated seconds)")
    p.add_argument("--no-video", action="store_true", help="skip the clips (no EGL or OSMesa here)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from mapl.cli import main

    started = time.perf_counter()
    out = Path(args.out)
    started_before = RunFolder(out).latest.is_file()  # a run stopped by a signal may have a checkpoint and no rows
    done = len(_metrics(out)) if started_before else 0
    if done < args.iterations:
        code = _run(main, _train_args(args, out, resume=started_before, iterations=args.iterations - done),
                    may_stop=True)  # fmt: skip
        if code:  # stopped by Ctrl-C or SIGTERM at an iteration's end
            print("mapl: the demo stopped; the same mapl demo command goes on from where it stopped", file=sys.stderr)
            return code
    curve = out / "learning_curve.png"
    _run(main, ["plot", str(out), "--metric", "lin_vel_tracking", "--x", "env_steps", "--out", str(curve)])
    clips = {} if args.no_video else _clips(main, args, out)
    print(_summary(out, curve, clips, time.perf_counter() - started))
    return 0


def _train_args(args: argparse.Namespace, out: Path, resume: bool, iterations: int) -> list[str]:
    common = ["--iterations", str(iterations), "--out", str(out), *(["--no-progress"] if args.no_progress else [])]
    if resume:
        return ["train", "--resume", *common]
    size = ["--num-envs", str(args.num_envs)] if args.num_envs else []
    settings = [arg for setting in DEMO_SETTINGS for arg in ("--set", setting)]
    return ["train", "--method", "mapl", "--terrain", "plane", "--teacher", "rules", "--seed", str(args.seed),
            *size, *settings, *common]  # fmt: skip


def _clips(main, args: argparse.Namespace, out: Path) -> dict[str, Path]:
    """The initial policy (RSL-RL's ``model_0.pt``) and the trained one, same command and seed."""
    clips = {}
    folder = RunFolder(out)
    for name, checkpoint in (("before", folder.initial_model), ("after", folder.latest)):
        path = out / f"{name}.mp4"
        render = ["render", str(out), "--checkpoint", str(checkpoint), "--out", str(path), "--seconds",
                  str(args.seconds), "--fps", "25", "--command", "0.8,0,0", "--seed", str(args.seed)]  # fmt: skip
        _run(main, [*render, *(["--no-progress"] if args.no_progress else [])])
        clips[name] = path
    return clips


def _run(main, argv: list[str], may_stop: bool = False) -> int:
    """0, or (``may_stop``: mapl train) the status of a command a signal stopped at an iteration's end (130,
    143); any other failure is raised."""
    code = main(argv)
    if code and not (may_stop and code in (130, 143)):
        raise MaplError(f"'mapl {' '.join(argv[:1])}' failed (exit {code}); the demo stopped")
    return code


def _metrics(run: Path) -> list[dict[str, str]]:
    path = RunFolder(run).metrics
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _summary(run: Path, curve: Path, clips: dict[str, Path], seconds: float) -> str:
    rows = _metrics(run)
    if not rows:
        raise MaplError(f"{run / 'metrics.csv'} has no iterations")
    last = rows[-LAST:]
    lines = [
        "",
        f"== mapl demo: MAPL on the plane, {len(rows)} PPO iterations, {int(float(rows[-1]['env_steps'])):,} "
        "env steps ==",
        "   (labels from the rule teacher, a scripted stand-in for an LLM; " + ", ".join(DEMO_SETTINGS) + ")",
        f"{'':34s}{'before':>8s}{'after':>8s}",
    ]
    for key, title in SHOWN:
        after = sum(float(r[key]) for r in last) / len(last)
        lines.append(f"{title:34s}{float(rows[0][key]):8.2f}{after:8.2f}")
    lines.append(f"(before: the first iteration; after: the mean of the last {len(last)})")
    lines.append(f"learning curve: {curve}")
    for name, path in clips.items():
        lines.append(f"{name + ':':15s} {path}")
    lines.append(f"run folder: {run}   time: {seconds / 60:.1f} min")
    return "\n".join(lines)
