"""One process trains a run at a time.

Two processes on one `--out` (a second shell, a second lane of a campaign script) would both append
to its curve and overwrite each other's checkpoints. The run's `<stem>.lock`, beside its checkpoint,
is held with `flock` while it trains. The kernel drops the lock when the process ends, however it
ends (SIGKILL included), so a file left behind never blocks a resume. The file holds the trainer's
pid, for the message, and goes when the run stops.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

from m3l_eval.train.run_files import lock_path

try:
    import fcntl
except ImportError:  # not POSIX: runs are not locked
    fcntl = None


class RunLockError(RuntimeError):
    """The run cannot be held for training: another process trains it, or its folder takes no file."""


def _held_by(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        pid = ""
    return f"process {pid}" if pid.isdigit() else "another process"


def _locked_message(out: Path) -> str:
    return (f"{out} is being trained now by {_held_by(lock_path(out))}; wait for it to stop "
            "(or stop it: it saves and can be resumed), or give another --out")


def trainer_of(out) -> str | None:
    """Why `out` cannot be trained now (a sentence naming the process that trains it), or None."""
    path = lock_path(Path(out))
    if fcntl is None or not path.is_file():
        return None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _locked_message(Path(out))
    except OSError:  # a filesystem that keeps no locks
        return None
    finally:
        os.close(fd)
    return None


def _lock_soon(fd: int, tries: int = 5, wait_s: float = 0.05) -> bool:
    """Take the exclusive lock, waiting out a `trainer_of` probe's momentary shared one. False while
    another process holds it. A filesystem that keeps no locks (some network mounts: ENOLCK) trains
    unguarded rather than not at all."""
    for attempt in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if attempt + 1 < tries:
                time.sleep(wait_s)
        except OSError:
            return True
    return False


@contextmanager
def training_lock(out):
    """Hold the run at `out` for this process, or raise RunLockError (one sentence) if another process
    holds it or the lock cannot be written."""
    out = Path(out)
    if fcntl is None:
        yield
        return
    path = lock_path(out)
    while True:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise RunLockError(f"cannot write {path} ({err.strerror or err}); give an --out in a folder this "
                               "user can write") from None
        if not _lock_soon(fd):
            os.close(fd)
            raise RunLockError(_locked_message(out))
        # The holder before us may have removed the file between our open and our lock: ours is then
        # a lock on a file nobody else can find. Start again on the file that is there now.
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        try:
            os.unlink(path)  # while still held: nobody can have taken it meanwhile
        except OSError:
            pass
        os.close(fd)
