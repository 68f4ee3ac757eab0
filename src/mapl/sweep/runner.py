"""Run a grid: each run is ``mapl train`` (then ``mapl eval``) in its own process and folder.

A run's state is read from its folder, so a sweep can be stopped at any point and started again:
finished runs are skipped, interrupted ones continue with ``mapl train --resume`` for the iterations they
lack, and a run whose training is done but whose evaluation is missing only gets evaluated. Runs execute
in a local pool of processes (``jobs`` at a time, ``threads`` CPU threads each) or as Ray tasks on a
cluster (``ray_address``); in both cases the run folders must be on a filesystem every worker sees.
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
import shlex
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed, wait
from dataclasses import asdict
from pathlib import Path
from typing import Any

from mapl.errors import ConfigError, MaplError
from mapl.run_folder import RunFolder, write_atomic
from mapl.sweep.children import run_child, running, stopping, stops_passed_on
from mapl.sweep.grid import Grid, RunSpec

MAPL = [sys.executable, "-m", "mapl.cli"]
STOPPED = (130, 143)  # a child that a signal stopped (mapl train at an iteration's end)
SWEEP_FILE = "sweep.json"


def completed_iterations(run_dir: Path) -> int:
    path = RunFolder(run_dir).metrics
    if not path.is_file():
        return 0
    with path.open() as fh:
        return sum(1 for _ in csv.DictReader(fh))


def run_status(run_dir: Path, iterations: int, needs_eval: bool) -> str:
    """'done', 'eval' (trained, not evaluated), 'resume' (interrupted) or 'new'."""
    folder = RunFolder(run_dir)
    if not folder.latest.is_file():
        return "new"
    if completed_iterations(run_dir) >= iterations:
        return "eval" if needs_eval and not folder.evaluation.is_file() else "done"
    return "resume"


def train_command(spec: RunSpec, run_dir: Path, iterations: int, threads: int, status: str) -> list[str]:
    if status == "resume":
        left = iterations - completed_iterations(run_dir)
        return [*MAPL, "train", "--resume", "--out", str(run_dir), "--iterations", str(left), "--no-progress",
                "--threads", str(threads)]  # fmt: skip
    return [*MAPL, "train", "--method", spec.method, "--terrain", spec.terrain, "--seed", str(spec.seed),
            "--out", str(run_dir), "--iterations", str(iterations), "--no-progress", "--threads", str(threads),
            *spec.args]  # fmt: skip


def eval_command(run_dir: Path, ev: dict[str, Any]) -> list[str]:
    cmd = [*MAPL, "eval", str(run_dir)]
    for key in ("num_envs", "steps", "posture_envs", "posture_samples"):
        if key in ev:
            cmd += [f"--{key.replace('_', '-')}", str(int(ev[key]))]
    if "commands" in ev:
        cmd += ["--commands", ",".join(str(float(c)) for c in ev["commands"])]
    if "levels" in ev:
        cmd += ["--levels", ",".join(str(int(v)) for v in ev["levels"]) or "none"]
    if "level_seconds" in ev:
        cmd += ["--level-seconds", str(float(ev["level_seconds"]))]
    return cmd


class SweepStopped(KeyboardInterrupt):
    """A sweep that a signal stopped, with the results of the runs that ended (``sweep.json`` keeps them)."""

    def __init__(self, results: list[dict[str, Any]]) -> None:
        super().__init__()
        self.results = results


def execute_run(spec_dict: dict, run_dir: str, iterations: int, threads: int, ev: dict | None) -> dict[str, Any]:
    """Bring one run to 'done' (train, resume and/or evaluate); its output goes to RUN/sweep.log.

    A plain function of plain arguments, so that a Ray worker can run it as well as a local thread."""
    spec, path = RunSpec(**{**spec_dict, "args": tuple(spec_dict["args"])}), Path(run_dir)
    if stopping():  # a queued run of a sweep that stops: nothing written
        return {"run_id": spec.run_id, "status": "stopped"}
    start = time.time()
    status = run_status(path, iterations, ev is not None)
    commands = []
    if status in ("new", "resume"):
        commands.append(train_command(spec, path, iterations, threads, status))
    if ev is not None and status != "done":
        commands.append(eval_command(path, ev))
    path.mkdir(parents=True, exist_ok=True)
    result = {"run_id": spec.run_id, "status_before": status, "commands": [user_command(c) for c in commands]}
    env = {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    with (path / "sweep.log").open("a") as log:
        for cmd in commands:
            log.write(f"\n$ {shlex.join(cmd)}\n")
            log.flush()
            rc = run_child(cmd, log, env={**os.environ, **env})
            if rc is None or (stopping() and rc in STOPPED):  # stopped before this command, or by the sweep's stop
                result.update(status="stopped")
                break
            if rc != 0:
                result.update(status="failed", returncode=rc, error=_tail(path / "sweep.log"))
                break
        else:
            result["status"] = "done" if commands else "skipped"
    result["wall_s"] = round(time.time() - start, 1)
    return result


def user_command(cmd: list[str]) -> str:
    """The command as a user would type it (``mapl ...`` rather than this interpreter's path)."""
    return shlex.join(["mapl", *cmd[len(MAPL) :]] if cmd[: len(MAPL)] == MAPL else cmd)


def _tail(path: Path, lines: int = 5) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def execute_job(name: str, job: dict[str, Any], runs_dir: str) -> dict[str, Any]:
    out = Path(runs_dir) / name
    if (out / job["creates"]).is_file():
        return {"run_id": f"job:{name}", "status": "skipped"}
    out.mkdir(parents=True, exist_ok=True)
    cmd = [*MAPL, *[str(c) for c in job["command"]], "--out", str(out)]
    start = time.time()
    with (out / "sweep.log").open("a") as log:
        log.write(f"\n$ {shlex.join(cmd)}\n")
        log.flush()
        rc = run_child(cmd, log)
    result = {"run_id": f"job:{name}", "commands": [user_command(cmd)], "wall_s": round(time.time() - start, 1)}
    if rc is None or (stopping() and rc in STOPPED):
        return {**result, "status": "stopped"}
    if rc != 0:
        return {**result, "status": "failed", "returncode": rc, "error": _tail(out / "sweep.log")}
    return {**result, "status": "done"}


def run_grid(
    grid: Grid,
    jobs: int = 1,
    threads: int = 1,
    ray_address: str | None = None,
    only: str | None = None,
    progress: bool = True,
    command: str = "",
) -> list[dict[str, Any]]:
    """Run every (selected) run and job of ``grid``; returns one result per run, also saved in sweep.json."""
    runs = [r for r in grid.runs if only is None or only in r.run_id]
    grid.runs_dir.mkdir(parents=True, exist_ok=True)
    _write_manifest(grid, runs, [], command)
    tasks = [("run", r) for r in runs] + [("job", (n, j)) for n, j in grid.jobs.items() if only is None]
    if ray_address:
        results = _run_ray(grid, tasks, threads, ray_address, progress)
    else:
        try:
            results = _run_local(grid, tasks, jobs, threads, progress)
        except SweepStopped as stop:
            _write_manifest(grid, runs, stop.results, command)
            raise
    _write_manifest(grid, runs, results, command)
    return results


def _submit_args(grid: Grid, kind: str, item, threads: int) -> tuple:
    if kind == "run":
        return (asdict(item), str(grid.runs_dir / item.run_id), item.iterations, threads, grid.eval)
    name, job = item
    return (name, job, str(grid.runs_dir))


def _run_local(grid: Grid, tasks, jobs: int, threads: int, progress: bool) -> list[dict[str, Any]]:
    from tqdm import tqdm

    results = []
    pool = ThreadPoolExecutor(max_workers=max(1, jobs))
    futures = []
    with stops_passed_on():
        try:
            for kind, item in tasks:
                run = execute_run if kind == "run" else execute_job
                futures.append(pool.submit(run, *_submit_args(grid, kind, item, threads)))
            bar = tqdm(total=len(futures), desc="sweep", unit="run", disable=not progress)
            for future in as_completed(futures):
                results.append(future.result())
                bar.set_postfix_str(results[-1]["run_id"])
                bar.update()
            bar.close()
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)  # no new run starts
            print(f"\nmapl: the sweep stops: no new run starts, and its {running()} processes under way are asked to "
                  "stop (mapl train at its iteration's end, an evaluation at once; Ctrl-C again: everything at once). "
                  "`mapl sweep` again goes on with every run from where it stopped",
                  file=sys.stderr, flush=True)  # fmt: skip
            wait([f for f in futures if not f.cancelled()])  # (wait() never counts a cancelled one as done)
            done = [f.result() for f in futures if f.done() and not f.cancelled() and f.exception() is None]
            raise SweepStopped(done) from None
        finally:
            pool.shutdown(wait=True)
    return results


def _run_ray(grid: Grid, tasks, threads: int, address: str, progress: bool) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray-address needs Ray: pip install 'mapl[cluster]'") from None
    from tqdm import tqdm

    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"include_dashboard": False, "log_to_driver": False}
        if address == "local":
            ray.init(**kwargs)
        else:
            ray.init(address=address, **kwargs)
    try:
        remote_run = ray.remote(num_cpus=threads)(execute_run)
        remote_job = ray.remote(num_cpus=1)(execute_job)
        pending = [
            (remote_run if kind == "run" else remote_job).remote(*_submit_args(grid, kind, item, threads))
            for kind, item in tasks
        ]
        results = []
        bar = tqdm(total=len(pending), desc="sweep (ray)", unit="run", disable=not progress)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            results.append(ray.get(ready[0]))
            bar.set_postfix_str(results[-1]["run_id"])
            bar.update()
        bar.close()
    finally:
        if started_here:
            ray.shutdown()
    return results


def _write_manifest(grid: Grid, runs: list[RunSpec], results: list[dict[str, Any]], command: str) -> None:
    """Merge ``runs`` and ``results`` into sweep.json; two sweeps of one grid (``--only``) take turns."""
    with open(grid.runs_dir / (SWEEP_FILE + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _merge_manifest(grid, runs, results, command)


def _merge_manifest(grid: Grid, runs: list[RunSpec], results: list[dict[str, Any]], command: str) -> None:
    path = grid.runs_dir / SWEEP_FILE
    old = {}
    if path.is_file():
        try:
            old = {r["run_id"]: r for r in json.loads(path.read_text()).get("runs", [])}
        except (ValueError, KeyError, TypeError):
            old = {}
    by_id = {r["run_id"]: {k: v for k, v in r.items() if v or k != "commands"} for r in results}
    entries = {}
    for spec in runs:
        entry = {**old.get(spec.run_id, {}), **asdict(spec), **by_id.get(spec.run_id, {})}
        entry["args"] = list(spec.args)
        entries[spec.run_id] = entry
    for key, value in old.items():
        entries.setdefault(key, value)
    for r in results:
        if r["run_id"].startswith("job:"):
            entries[r["run_id"]] = {**old.get(r["run_id"], {}), **by_id[r["run_id"]]}
    manifest = {
        "grid": grid.name,
        "grid_file": grid.source,
        "command": command,
        "iterations": grid.iterations,
        "eval": grid.eval,
        "experiments": grid.experiments,
        "runs": list(entries.values()),
    }
    write_atomic(path, json.dumps(manifest, indent=2))


def failed(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in results if r.get("status") == "failed"]


def check_failures(results: list[dict[str, Any]]) -> None:
    bad = failed(results)
    if bad:
        lines = [f"  {r['run_id']}: exit {r.get('returncode')}; {r.get('error', '').splitlines()[-1:]}" for r in bad]
        raise MaplError(f"{len(bad)} of {len(results)} runs failed (see their sweep.log):\n" + "\n".join(lines))
