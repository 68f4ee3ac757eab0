"""The sweep's child processes (``mapl train``, ``mapl eval``): run, kept track of, and asked to stop.

Each child runs in a session of its own, so a terminal's Ctrl-C reaches the sweep alone, and the sweep says what
its children get: on the first SIGINT or SIGTERM a SIGTERM, on which ``mapl train`` stops at its iteration's end
(``mapl.training.stopping``; an evaluation is stopped and redone by the next sweep), and no child starts from then
on; on a second one a SIGINT, which stops them at once. A cluster that signals every process gives a child a
SIGTERM of its own as well, which changes nothing.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
from collections.abc import Iterator
from types import FrameType
from typing import IO

from mapl.signal_handlers import handling
from mapl.training.stopping import SIGNALS

_running: set[subprocess.Popen] = set()
_lock = threading.RLock()  # re-entrant: the signal handler may run while the main thread holds it
_stopping = threading.Event()


def run_child(cmd: list[str], log: IO, env: dict[str, str] | None = None) -> int | None:
    """Run ``cmd`` to its end, its output in ``log``; its exit status, or None when the sweep stops first."""
    with _lock:
        if _stopping.is_set():
            return None
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        _running.add(proc)
    try:
        return proc.wait()
    finally:
        with _lock:
            _running.discard(proc)


def stopping() -> bool:
    """Whether the sweep was asked to stop: no child starts any more."""
    return _stopping.is_set()


def running() -> int:
    """How many child processes are under way."""
    with _lock:
        return len(_running)


def stop_children(signum: int) -> None:
    """Start no child from now on, and send ``signum`` to those under way."""
    with _lock:
        _stopping.set()
        for proc in _running:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signum)


@contextlib.contextmanager
def stops_passed_on() -> Iterator[None]:
    """Inside the block the first SIGINT or SIGTERM stops the children at their iteration's end and the sweep (as a
    KeyboardInterrupt in the main thread), a second one stops the children at once; main thread only."""

    def handle(signum: int, frame: FrameType | None) -> None:
        if stopping():
            stop_children(signal.SIGINT)
            return
        stop_children(signal.SIGTERM)
        raise KeyboardInterrupt

    _stopping.clear()
    with handling(SIGNALS, handle):
        yield
