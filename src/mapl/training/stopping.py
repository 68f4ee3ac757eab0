"""Stopping a run at an iteration's end when asked by a signal, so that it leaves an exact continuation.

The first SIGINT (Ctrl-C) or SIGTERM (a cluster's preemption or time limit) is noted, and the run stops where
an ``--iterations`` budget could have ended: after the PPO iteration under way, or before the next one when it
arrives between them (a scorer round under way is finished first). A second one stops at once, as before.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from types import FrameType

SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: a signal this soon after the last is a copy of it, not a second request: a Ctrl-C reaches the whole process group
#: and ``mapl sweep`` passes it on to its runs as well, and a cluster may signal the group and every process
REPEAT_S = 0.5


class StopSignals:
    """The signal that asked the run to stop, if one did."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._last = 0.0

    @property
    def name(self) -> str:
        return signal.Signals(self.received).name if self.received is not None else ""

    @property
    def exit_code(self) -> int:
        """The shell's status for a process a signal ended: 130 for SIGINT, 143 for SIGTERM."""
        return 128 + int(self.received or 0)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        now, last = time.monotonic(), self._last
        if self.received is not None and now - last < REPEAT_S:
            return
        self._last = now
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum
        # os.write, not print: a handler that interrupts a write to stderr (a progress bar's) cannot print again
        os.write(2, f"\nmapl: {signal.Signals(signum).name}: stopping at the end of this iteration (send it again "
                    "to stop at once)\n".encode())  # fmt: skip

    @contextlib.contextmanager
    def installed(self) -> Iterator[StopSignals]:
        """Handle the signals inside the block (only the main thread may install handlers: elsewhere a no-op)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {sig: signal.signal(sig, self._handle) for sig in SIGNALS}
        try:
            yield self
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
