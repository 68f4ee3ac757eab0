"""Stopping a run at an iteration's end when asked by a signal, so that it leaves an exact continuation.

The first SIGINT (Ctrl-C) or SIGTERM (a cluster's preemption or time limit) is noted, and the run stops where
an ``--iterations`` budget could have ended: after the PPO iteration under way, or before the next one when it
arrives between them (a scorer round under way is finished first). A second one stops at once, as before.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """The signal that asked the run to stop, if one did."""

    def __init__(self) -> None:
        self.received: int | None = None

    @property
    def name(self) -> str:
        return signal.Signals(self.received).name if self.received is not None else ""

    @property
    def exit_code(self) -> int:
        """The shell's status for a process a signal ended: 130 for SIGINT, 143 for SIGTERM."""
        return 128 + int(self.received or 0)

    def _handle(self, signum: int, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum
        print(f"\nmapl: {signal.Signals(signum).name}: stopping at the end of this iteration, so that --resume "
              "goes on exactly from there (send it again to stop at once)", file=sys.stderr, flush=True)  # fmt: skip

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
