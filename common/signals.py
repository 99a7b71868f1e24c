"""How a command is stopped: SIGINT and SIGTERM set an event, and the command then exits 128 + N, as a
shell expects of a program ended by signal N (130 after Ctrl-C, 143 after SIGTERM), whatever it was
doing; 137 (SIGKILL) stays the sign of a process that did not stop by itself."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: How often a main thread waiting to be stopped wakes up to run the Python handler of a signal.
WAKE_S = 0.2


def wait_until_stopped(event: threading.Event) -> None:
    """Wait in the main thread until ``event`` is set, waking every :data:`WAKE_S`. A signal that the kernel
    hands to another thread (zenoh's runtime threads do not block them) runs its Python handler only once
    the main thread runs Python again, which an untimed wait never lets it do."""
    while not event.wait(WAKE_S):
        pass


class StopSignals:
    """The stop signals of this process: each sets ``event`` (and calls ``on_signal``); remembers the first."""

    def __init__(self, event: threading.Event | None = None, on_signal: Callable[[int], None] | None = None) -> None:
        self.event = event if event is not None else threading.Event()
        self.signum: int | None = None
        self._on_signal = on_signal

    def install(self) -> StopSignals:
        """Handle SIGINT and SIGTERM from now on (call from the main thread)."""
        for signum in STOP_SIGNALS:
            signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, _frame: object) -> None:
        if self.signum is None:
            self.signum = signum
        if self._on_signal is not None:
            self._on_signal(signum)
        self.event.set()

    def exit_status(self, otherwise: int = 0) -> int:
        """128 + the signal that stopped the command, else ``otherwise``."""
        return otherwise if self.signum is None else 128 + self.signum
