"""`m3l-eval train --stop-by WHEN`: end a run cleanly before a wall-clock deadline (a session's or a
scheduler's time limit), saved at its last update, instead of being killed part-way through one.

A stop mid-rollout throws the rollout away, and a kill mid-update throws the update too; on the egg's
pixel runs one cycle (rollout, update, evaluation) is 10-14 minutes. So before each cycle the run
asks whether one more can end by the deadline, judged by the longer of the last two cycles (an
evaluation runs every other update) with a margin, and stops there if not. A resumed run knows its
cycles from its curve's wall times, so it can stop before its first cycle; a fresh run always runs
its first."""

from __future__ import annotations

import re
import time
from collections import deque
from datetime import datetime, timedelta

# A cycle may run this much longer than the longest of the last two (a busy shared machine).
MARGIN = 1.1

_DURATION = re.compile(r"(?:(\d+)h)?(?:(\d+)m)?(?:(\d+)s)?")
_CLOCK_TIME = re.compile(r"(\d{1,2}):(\d{2})(?::(\d{2}))?")


class StopByError(ValueError):
    """A --stop-by value that is not a time, or one already past."""


def parse_stop_by(text: str, now: datetime | None = None) -> datetime:
    """The deadline `text` names, as an aware datetime: an ISO 8601 date-time (local time when it has
    no offset), a clock time HH:MM[:SS] (its next occurrence, today or tomorrow), or a duration from
    now such as 2h30m, 90m or 45s."""
    now = now or datetime.now().astimezone()
    text = text.strip()
    duration, clock = _DURATION.fullmatch(text), _CLOCK_TIME.fullmatch(text)
    if duration and any(duration.groups()):
        hours, minutes, seconds = (int(g or 0) for g in duration.groups())
        at = now + timedelta(hours=hours, minutes=minutes, seconds=seconds)
    elif clock:
        hour, minute, second = (int(g or 0) for g in clock.groups())
        if hour > 23 or minute > 59 or second > 59:
            raise StopByError(f"--stop-by {text!r} is not a clock time; give HH:MM, e.g. 04:20")
        at = now.replace(hour=hour, minute=minute, second=second, microsecond=0)
        if at <= now:
            at += timedelta(days=1)
    else:
        try:
            at = datetime.fromisoformat(text)
        except ValueError:
            raise StopByError(f"--stop-by {text!r} is not a time; give an ISO date-time (2026-12-24T04:20), "
                              "a clock time (04:20) or a duration (2h30m, 90m)") from None
        at = at.astimezone() if at.tzinfo is None else at
    if at <= now:
        raise StopByError(f"--stop-by {text!r} is already past ({at.isoformat(timespec='seconds')}); give a "
                          "later time")
    return at


class Deadline:
    """The clock a training run checks between cycles. `clock` is wall time (a test passes its own)."""

    def __init__(self, at: datetime, clock=time.time):
        self.at, self.clock = at, clock
        self.cycles: deque[float] = deque(maxlen=2)
        self._started: float | None = None

    def learn_cycles(self, walls: list[float]) -> None:
        """Cycle lengths from a curve's wall times, one row per update (a resumed run's own pace)."""
        for before, after in zip(walls, walls[1:]):
            if after > before:
                self.cycles.append(after - before)

    def allows_another(self) -> bool:
        """Whether one more cycle, as long as the longest of the last two and a margin, ends by the
        deadline. With none measured yet, yes while the deadline is ahead."""
        now = self.clock()
        longest = max(self.cycles, default=0.0)
        return now + MARGIN * longest < self.at.timestamp()

    def start_cycle(self) -> None:
        self._started = self.clock()

    def end_cycle(self) -> None:
        if self._started is not None:
            self.cycles.append(self.clock() - self._started)
            self._started = None

    def describe(self) -> str:
        return self.at.isoformat(timespec="seconds")
