"""Worker processes for long jobs (dataset writers, batch runs).

Workers are started with ``spawn``, never ``fork``: the parent holds thread pools
(torch, OpenMP, open3d's TBB, the peak-memory sampler), and a child forked while one
of their locks is held deadlocks. Spawned workers import what they need afresh
(a few seconds each), which long jobs amortise.

:func:`run_jobs` is the one way long jobs use them. Its guarantees:

* **Ctrl-C stops the pool.** No job starts after the signal; running jobs are
  cancelled (their workers terminated), and ``KeyboardInterrupt`` reaches the caller,
  which says what was kept. Workers ignore SIGINT themselves (a terminal sends it to
  the whole process group), so they print no tracebacks.
* **No orphans.** A worker whose parent is gone (SIGKILL, a crash) exits within
  about a second instead of finishing its queue.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from typing import Any, Callable, Iterable, Sequence

__all__ = ["worker_context", "run_jobs", "PARENT_POLL_SECONDS"]

#: How often a worker checks that its parent is alive.
PARENT_POLL_SECONDS = 0.5


def worker_context():
    """The multiprocessing context for worker pools."""
    return multiprocessing.get_context("spawn")


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_POLL_SECONDS)
        if os.getppid() != parent:  # re-parented: the parent died without stopping us
            os._exit(1)


def _worker_init(parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="recon-parent-watch").start()


def _call(item: tuple[Callable, tuple]) -> Any:
    fn, args = item
    return fn(*args)


def run_jobs(fn: Callable, jobs: Sequence[tuple], *, workers: int,
             on_result: Callable[[Any], None] | None = None) -> list:
    """``fn(*job)`` for every job, in this process when ``workers == 1`` or there is one
    job, else in up to ``workers`` spawned processes (``fn`` must be a module-level
    function). ``on_result`` sees each result as it arrives (completion order); the
    results are returned in that order. A job's exception stops the pool and is raised
    here; so is ``KeyboardInterrupt`` (see the module doc)."""
    results: list = []

    def done(result: Any) -> None:
        results.append(result)
        if on_result is not None:
            on_result(result)

    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            done(fn(*job))
        return results
    # Workers inherit an ignored SIGINT across spawn's exec, so a Ctrl-C while they are
    # still starting (before their initializer runs) cannot print a traceback either.
    main_thread = threading.current_thread() is threading.main_thread()  # only it may set handlers
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    try:
        pool = worker_context().Pool(min(workers, len(jobs)), initializer=_worker_init, initargs=(os.getpid(),))
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
    try:
        items: Iterable = ((fn, tuple(job)) for job in jobs)
        for result in pool.imap_unordered(_call, items):
            done(result)
        pool.close()
    except BaseException:
        pool.terminate()  # running jobs are cancelled, queued ones never start
        raise
    finally:
        pool.join()
    return results
