"""The sweep's child processes (``mapl train``, ``mapl eval``): run, kept track of, and asked to stop.

Each ``mapl train`` stops at an iteration's end on its first SIGINT or SIGTERM (``mapl.training.stopping``), so a
stopped sweep leaves runs that ``mapl sweep`` continues exactly. A terminal's Ctrl-C reaches every child already
(one process group); a SIGTERM sent to the sweep alone is passed on to them here.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
from collections.abc import Iterator
from typing import IO

_running: set[subprocess.Popen] = set()
_lock = threading.Lock()


def run_child(cmd: list[str], log: IO, env: dict[str, str] | None = None) -> int:
    """Run ``cmd`` to its end, its output in ``log``; returns its exit status."""
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    with _lock:
        _running.add(proc)
    try:
        return proc.wait()
    finally:
        with _lock:
            _running.discard(proc)


def running() -> int:
    with _lock:
        return len(_running)


def signal_children(signum: int) -> None:
    with _lock:
        for proc in _running:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signum)


@contextlib.contextmanager
def sigterm_passed_on() -> Iterator[None]:
    """Inside the block a SIGTERM goes on to every child and stops the sweep as Ctrl-C does (main thread only)."""

    def handle(signum, frame):
        signal_children(signum)
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
