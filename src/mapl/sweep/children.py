"""The sweep's child processes (``mapl train``, ``mapl eval``): run, kept track of, and asked to stop.

Each ``mapl train`` stops at an iteration's end on its first SIGINT or SIGTERM (``mapl.training.stopping``), so a
stopped sweep leaves runs that ``mapl sweep`` continues exactly. The sweep passes either signal on to its children
(a terminal's Ctrl-C reaches them anyway: a run takes a copy that soon after as the same request) and starts no
new one afterwards.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
from collections.abc import Iterator
from types import FrameType
from typing import IO

from mapl.training.stopping import SIGNALS

_running: set[subprocess.Popen] = set()
_lock = threading.RLock()  # re-entrant: the signal handler may run while the main thread holds it
_stopping = threading.Event()


def run_child(cmd: list[str], log: IO, env: dict[str, str] | None = None) -> int | None:
    """Run ``cmd`` to its end, its output in ``log``; its exit status, or None when the sweep stops first."""
    with _lock:
        if _stopping.is_set():
            return None
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        _running.add(proc)
    try:
        return proc.wait()
    finally:
        with _lock:
            _running.discard(proc)


def running() -> int:
    """How many child processes are under way."""
    with _lock:
        return len(_running)


def stop_children(signum: int) -> None:
    """Start no child from now on, and pass ``signum`` on to those under way."""
    with _lock:
        _stopping.set()
        for proc in _running:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signum)


@contextlib.contextmanager
def stops_passed_on() -> Iterator[None]:
    """Inside the block SIGINT and SIGTERM go on to every child and stop the sweep (as a KeyboardInterrupt in the
    main thread); main thread only."""

    def handle(signum: int, frame: FrameType | None) -> None:
        stop_children(signum)
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _stopping.clear()
    previous = {sig: signal.signal(sig, handle) for sig in SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
