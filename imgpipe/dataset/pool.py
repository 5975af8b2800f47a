"""The one worker pool: batch processing (``imgpipe process``) and live processing during a capture share it.

Workers are started through a forkserver (fork is unsafe with OpenCV's and
BLAS's threads) that has imported the processing modules once, and each
worker runs OpenCV, BLAS and the twin's renderer single-threaded: one worker
is one core. The pool is kept
for the next run in this process, so workers keep their regions' prepared
calibration features in memory between runs; it is closed at exit.
"""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing as mp
import multiprocessing.forkserver
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Optional

__all__ = ["get_pool", "close_pool", "warm_up", "worker_init", "PRELOAD", "ONE_THREAD_ENV"]

#: Modules the forkserver imports once, so that a new worker starts warm. The twin (``imgpipe.sim``, with trimesh)
#: is among them: a worker needs it for any shot of a part with a mesh (the pose warp), ~0.5 s of CPU per worker
#: otherwise, paid once here instead (in the background, on the other core). Where its extras are missing the
#: forkserver skips it, as it skips any preload module that does not import.
PRELOAD = ["imgpipe.dataset.shot", "imgpipe.core.register", "imgpipe.sim"]

#: Thread pools the workers keep at one thread (BLAS, OpenMP, Mesa's llvmpipe). numpy and Mesa read these as they
#: load, in the forkserver, so they are set while it starts; a value the user set is kept. Two workers with a BLAS
#: thread per core each fought over two cores: ~7 % of a twin run's processing.
ONE_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")

_pool: Optional[ProcessPoolExecutor] = None
_pool_size = 0


def worker_init(parent_pid: Optional[int] = None) -> None:
    """Run in each worker as it starts: OpenCV single-threaded; exit when ``parent_pid`` (the pool's owner) dies."""
    import cv2  # heavy third-party: imported in the worker only

    cv2.setNumThreads(1)
    if parent_pid is not None:
        threading.Thread(target=_exit_with, args=(parent_pid,), daemon=True, name="imgpipe-orphan-watch").start()


def _exit_with(pid: int, period_s: float = 0.5) -> None:
    # A kill -9 of the command runs no cleanup: the workers (children of the forkserver,
    # not of the command) would wait on their queue for ever, holding memory.
    while True:
        time.sleep(period_s)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            os._exit(70)
        except PermissionError:  # the pid was reused by another user's process: the owner is gone
            os._exit(70)


@contextlib.contextmanager
def _one_thread_env():
    """:data:`ONE_THREAD_ENV` at 1 where unset, for the processes started inside (the forkserver, spawned workers)."""
    added = [k for k in ONE_THREAD_ENV if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _context() -> mp.context.BaseContext:
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    return mp.get_context("spawn")


def warm_up() -> None:
    """Start the forkserver now, without waiting for it: it imports :data:`PRELOAD` (~0.8 s) on another core
    while this process goes on importing and reading the part, so the first :func:`get_pool` finds it ready.
    Without forkserver support (spawn), nothing to do."""
    ctx = _context()
    if ctx.get_start_method() == "forkserver":
        with _one_thread_env():
            multiprocessing.forkserver.ensure_running()


def get_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes: the one kept from before when it has that size and works."""
    global _pool, _pool_size
    if _pool is None or _pool_size != workers or getattr(_pool, "_broken", False):
        close_pool()
        ctx = _context()
        _pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=worker_init, initargs=(os.getpid(),))
        _pool_size = workers
        with _one_thread_env():
            _pool.submit(int)  # start the workers now, not at the first shot
    return _pool


def close_pool() -> None:
    """Shut the kept pool down (queued work is cancelled); the next :func:`get_pool` starts a new one."""
    global _pool
    if _pool is not None:
        _pool.shutdown(wait=False, cancel_futures=True)
        _pool = None


atexit.register(close_pool)
