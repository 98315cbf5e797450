"""Holding Ctrl-C (SIGINT) back while a PPO update runs.

An update takes most of a CPU training run's time, and weights caught half-way through one are not
worth saving, so an interrupt that lands in it would otherwise throw the whole update (and the
rollout before it) away. While held, the first SIGINT only marks itself pending; `release()` at the
end of the update says whether one came, so the caller can record the update (its curve row, its
checkpoint) and then stop. A second SIGINT during the update interrupts at once. SIGTERM is treated the same way.

Session 5 found why Ctrl-C had seemed "lost": a process started in the background from a script
(`cmd &`, `nohup cmd &`) inherits SIGINT as ignored, and Python keeps it so. This class used to catch
SIGINT during updates anyway and then restore "ignored", so a SIGINT stopped such a run only when it
landed in an update. Now an ignored signal stays ignored throughout; stop a background run with
SIGTERM (`kill PID`), which saves like Ctrl-C (StopOnTerm).
"""

from __future__ import annotations

import signal
import threading
from typing import Callable


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _on_main_thread() -> bool:
    # Signal handlers can only be set from the main thread; elsewhere they are not ours to set.
    return threading.current_thread() is threading.main_thread()


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


class StopOnTerm:
    """For a training run's duration, SIGTERM stops it as Ctrl-C does (save the last finished
    update, then exit) instead of killing it outright: what `kill PID` and schedulers send. A signal
    the launcher set to be ignored stays ignored (a job started with `&` from a script ignores SIGINT)."""

    def __init__(self):
        self._previous = None

    def install(self) -> None:
        if _on_main_thread() and signal.getsignal(signal.SIGTERM) != signal.SIG_IGN:
            self._previous = signal.signal(signal.SIGTERM, _raise_interrupt)

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)
            self._previous = None


class HeldInterrupt:
    def __init__(self, log: Callable[[str], None] = print):
        self._log = log
        self._previous: dict = {}
        self.pending = False

    def hold(self) -> None:
        if not _on_main_thread():
            return
        self.pending = False
        for sig in STOP_SIGNALS:
            # Ignored by the launcher (SIG_IGN): not ours to catch, during an update or outside one.
            if signal.getsignal(sig) != signal.SIG_IGN:
                self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.pending:
            raise KeyboardInterrupt
        self.pending = True
        self._log("interrupt: finishing this update, then saving (Ctrl-C again to stop now, losing it)")

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def release(self) -> bool:
        """End of the held stretch: the previous handlers are back. True when an interrupt came during
        it (the caller then raises KeyboardInterrupt once the update is recorded)."""
        self.restore()
        pending, self.pending = self.pending, False
        return pending
