"""Executors run chunks and hand back results as they finish; the caller alone writes the store.

`local`: worker processes on this machine (started with `spawn`, safe for GL contexts);
`ray`: tasks on a Ray cluster (`pip install 'm3l-eval[ray]'`), for sweeps that outgrow a machine.
Both run the same `run_chunk`, so they give the same results.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Iterable, Iterator

from m3l_eval.evaluate.episodes import Chunk, EpisodeResult, run_chunk
from m3l_eval.signals import check_signals


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class ExecutorError(RuntimeError):
    """The executor cannot start (e.g. Ray missing or unreachable)."""


def _worker_init(parent: int | None = None, kernel_watch: bool = False) -> None:
    # One thread per worker: parallelism comes from processes, and BLAS threads would fight them.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if parent is not None:
        _exit_with_parent(parent, kernel_watch)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _exit_with_parent(parent: int, kernel_watch: bool) -> None:
    """A worker must not outlive the sweep that started it (a parent killed with SIGKILL runs no
    cleanup; its idle workers would wait on their pipe forever). On Linux, for a pool started from
    the main thread, the kernel kills the worker when the parent dies (PR_SET_PDEATHSIG fires when the
    *thread* that started the worker ends, so not for pools started elsewhere); otherwise a daemon
    thread watches the parent's pid."""
    if kernel_watch and sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
                if os.getppid() != parent:  # the parent died before prctl: nobody to work for
                    os._exit(1)
                return
        except (OSError, AttributeError):
            pass

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="m3l-eval-parent-watch", daemon=True).start()


class LocalExecutor:
    """Worker processes on this machine. The pool lives until `close()`, so a second sweep reuses
    warm workers (envs built, grasps settled). A sweep stopped part-way (Ctrl-C, SIGTERM turned into
    one, an error while storing) terminates the workers at once instead of letting them finish their
    chunks: their results would not be stored anyway."""

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self._pool: ProcessPoolExecutor | None = None

    def describe(self) -> dict:
        return {"backend": "local", "workers": self.workers}

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            on_main_thread = threading.current_thread() is threading.main_thread()
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_worker_init, initargs=(os.getpid(), on_main_thread))
        return self._pool

    def map(self, chunks: Iterable[Chunk]) -> Iterator[tuple[Chunk, list[EpisodeResult]]]:
        chunks = list(chunks)
        if self.workers == 1:
            for chunk in chunks:
                yield chunk, run_chunk(chunk)
            return
        pending = {}
        try:
            pool = self._get_pool()
            for chunk in chunks:
                pending[pool.submit(run_chunk, chunk)] = chunk
            while pending:
                # Wake now and then: a signal the kernel handed to another thread is run here (see
                # m3l_eval/signals.py), so Ctrl-C or SIGTERM stops the sweep while it waits.
                done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                check_signals()
                for future in done:
                    yield pending.pop(future), future.result()
        except BaseException:  # KeyboardInterrupt, or the caller stopped (GeneratorExit) or failed
            self.terminate()
            raise
        finally:
            for future in pending:
                future.cancel()

    def terminate(self) -> None:
        """Stop the workers now (their running chunks are lost) and release the pool."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list((getattr(pool, "_processes", None) or {}).values())
        for process in processes:
            if process.is_alive():
                process.terminate()
        for process in processes:
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
                process.join(timeout=5)
        pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RayExecutor:
    def __init__(self, address: str | None = None, workers: int | None = None):
        try:
            import ray
        except ImportError:
            raise ExecutorError("the ray backend needs Ray: pip install 'm3l-eval[ray]'") from None
        self.ray = ray
        self.address = address
        if not ray.is_initialized():
            kwargs = {"address": address} if address else {"num_cpus": workers or os.cpu_count()}
            try:
                ray.init(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False,
                         runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}}, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as err:
                raise ExecutorError(f"cannot connect to Ray at {address!r}: {err}") from None
        self._remote = ray.remote(num_cpus=1)(run_chunk)
        self.workers = int(ray.cluster_resources().get("CPU", 1))

    def describe(self) -> dict:
        return {"backend": "ray", "address": self.address, "workers": self.workers}

    def close(self) -> None:
        """Leave the Ray session to its owner; remote workers stay warm for the next sweep."""

    def map(self, chunks: Iterable[Chunk]) -> Iterator[tuple[Chunk, list[EpisodeResult]]]:
        refs = {self._remote.remote(chunk): chunk for chunk in chunks}
        while refs:
            done, _ = self.ray.wait(list(refs), num_returns=1)
            for ref in done:
                yield refs.pop(ref), self.ray.get(ref)


WORKERS_PER_CORE = 4  # local workers beyond this only compete for the cores (each holds ~0.45 GB)


def max_local_workers() -> int:
    return WORKERS_PER_CORE * (os.cpu_count() or 1)


def check_workers(workers: int | None, backend: str = "local") -> None:
    """Refuse a worker count that cannot help: below 1, or (local) more than 4 per core of this machine."""
    if workers is None:
        return
    if workers < 1:
        raise ExecutorError(f"--workers must be at least 1, got {workers}")
    if backend == "local" and workers > max_local_workers():
        raise ExecutorError(f"--workers {workers} is more than {WORKERS_PER_CORE} per core of this machine "
                            f"({os.cpu_count() or 1} cores, each worker holds ~0.45 GB); give at most "
                            f"{max_local_workers()}, or use --backend ray for a cluster")


def make_executor(backend: str, workers: int | None = None, address: str | None = None):
    check_workers(workers, backend)
    if backend == "local":
        return LocalExecutor(workers)
    if backend == "ray":
        return RayExecutor(address, workers)
    raise ExecutorError(f"unknown backend {backend!r}; use 'local' or 'ray'")
