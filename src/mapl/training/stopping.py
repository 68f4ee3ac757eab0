"""Stopping a run at an iteration's end when asked by a signal, so that it leaves an exact continuation.

A SIGINT (Ctrl-C) or SIGTERM (a cluster's preemption or time limit, ``mapl sweep`` passing a stop on) is noted,
and the run stops where an ``--iterations`` budget could have ended: after the PPO iteration under way, or before
the next one when it arrives between them (a scorer round under way is finished first). Asking again with SIGTERM
changes nothing (a cluster may signal the process group and every process, and a sweep passes the signal on too);
a SIGINT after the request stops at once, as a lone Ctrl-C used to.
"""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Iterator
from types import FrameType

from mapl.signal_handlers import handling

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

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            return
        self.received = signum
        # os.write, not print: a handler that interrupts a write to stderr (a progress bar's) cannot print again
        with contextlib.suppress(OSError):
            os.write(2, f"\nmapl: {signal.Signals(signum).name}: stopping at the end of this iteration (Ctrl-C "
                        "again to stop at once)\n".encode())  # fmt: skip

    @contextlib.contextmanager
    def installed(self) -> Iterator[StopSignals]:
        """Handle the signals inside the block (only the main thread may install handlers: elsewhere a no-op)."""
        with handling(SIGNALS, self._handle):
            yield self
