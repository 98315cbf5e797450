"""Holding Ctrl-C (SIGINT) back while a PPO update runs.

An update takes most of a CPU training run's time, and weights caught half-way through one are not
worth saving, so an interrupt that lands in it would otherwise throw the whole update (and the
rollout before it) away. While held, the first SIGINT only marks itself pending; `release()` at the
end of the update says whether one came, so the caller can record the update (its curve row, its
checkpoint) and then stop. A second SIGINT during the update interrupts at once.
"""

from __future__ import annotations

import signal
import threading
from typing import Callable


class HeldInterrupt:
    def __init__(self, log: Callable[[str], None] = print):
        self._log = log
        self._previous = None
        self.pending = False

    def hold(self) -> None:
        # Signal handlers can only be set from the main thread; elsewhere Ctrl-C is not ours to hold.
        if threading.current_thread() is not threading.main_thread():
            return
        self.pending = False
        self._previous = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.pending:
            raise KeyboardInterrupt
        self.pending = True
        self._log("interrupt: finishing this update, then saving (Ctrl-C again to stop now, losing it)")

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def release(self) -> bool:
        """End of the held stretch: the previous handler is back. True when an interrupt came during
        it (the caller then raises KeyboardInterrupt once the update is recorded)."""
        self.restore()
        pending, self.pending = self.pending, False
        return pending
