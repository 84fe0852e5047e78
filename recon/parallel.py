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
* **The parent's numbers.** Local workers run torch at the parent's CPU thread count:
  a float reduction's order depends on it, so a job computes bit for bit what it
  would in the parent (a bench's rows do not change with ``--workers``).

Two backends run the jobs (:class:`ExecutorConfig`, ``--backend``): ``local``, the
spawn pool above (the default), and ``ray``, tasks on a Ray cluster (``--address``;
without one, a Ray instance on this machine). Ray is an optional extra (``pip install
recon[ray]``). On Ray each job declares one CPU and, where the caller knows it, its
memory; at most one task per cluster CPU is in flight. A job that fails is retried
``--retries`` times before its error is raised (no new jobs start, running ones
finish), and Ctrl-C ends running tasks (by shutting down the Ray connection this
call opened; none further start). Jobs write their outputs themselves,
atomically, so the output folder may be on storage the cluster's nodes share, and
resuming works the same on either backend.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Literal, Optional, Sequence

from .errors import InputError

__all__ = ["worker_context", "run_jobs", "ExecutorConfig", "PARENT_POLL_SECONDS"]


@dataclass
class ExecutorConfig:
    """Where batch work runs."""

    backend: Literal["local", "ray"] = field(
        default="local", metadata={"help": "local: worker processes on this machine; ray: tasks on a Ray cluster "
                                           "(pip install recon[ray])"})
    address: Optional[str] = field(
        default=None, metadata={"help": "ray: the cluster to join, e.g. 10.0.0.1:6379 or auto (default: start a Ray "
                                        "instance on this machine with --workers CPUs)"})
    retries: int = field(default=1, metadata={"help": "ray: times a failed item is retried before the run stops"})

    def validate(self) -> None:
        if self.backend not in ("local", "ray"):
            raise InputError(f"backend: expected 'local' or 'ray', got {self.backend!r}")
        if self.address is not None and self.backend != "ray":
            raise InputError(f"address: only --backend ray joins a cluster, got --address {self.address} with "
                             f"--backend {self.backend}")
        if not isinstance(self.retries, int) or self.retries < 0:
            raise InputError(f"retries: expected an integer >= 0, got {self.retries!r}")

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


def _worker_init(parent: int, torch_threads: Optional[int] = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if torch_threads is not None:
        import torch

        torch.set_num_threads(torch_threads)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="recon-parent-watch").start()


def _call(item: tuple[Callable, tuple]) -> Any:
    fn, args = item
    return fn(*args)


def run_jobs(fn: Callable, jobs: Sequence[tuple], *, workers: int,
             on_result: Callable[[Any], None] | None = None, executor: ExecutorConfig | None = None,
             memory_gb: float | None = None) -> list:
    """``fn(*job)`` for every job (``fn`` a module-level function). ``executor`` picks the
    backend (default: local). Locally: in this process when ``workers == 1`` or there is
    one job, else in up to ``workers`` spawned processes. On Ray: one task per job, each
    asking for one CPU and ``memory_gb``. ``on_result`` sees each result as it arrives
    (completion order); the results are returned in that order. A job's exception stops
    the run and is raised here; so is ``KeyboardInterrupt`` (see the module doc)."""
    results: list = []

    def done(result: Any) -> None:
        results.append(result)
        if on_result is not None:
            on_result(result)

    executor = executor or ExecutorConfig()
    executor.validate()
    if executor.backend == "ray":
        _run_on_ray(fn, jobs, workers, done, executor, memory_gb)
        return results
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            done(fn(*job))
        return results
    # Workers inherit an ignored SIGINT across spawn's exec, so a Ctrl-C while they are
    # still starting (before their initializer runs) cannot print a traceback either.
    main_thread = threading.current_thread() is threading.main_thread()  # only it may set handlers
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    torch = sys.modules.get("torch")  # only a parent that computes with torch has a thread count to pass on
    threads = torch.get_num_threads() if torch is not None else None
    try:
        pool = worker_context().Pool(min(workers, len(jobs)), initializer=_worker_init,
                                     initargs=(os.getpid(), threads))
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


def _run_on_ray(fn: Callable, jobs: Sequence[tuple], workers: int, done: Callable[[Any], None],
                cfg: ExecutorConfig, memory_gb: float | None) -> None:
    from .errors import require

    ray = require("ray", "--backend ray (the optional extra: pip install recon[ray])")
    if not jobs:
        return
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=cfg.address, num_cpus=None if cfg.address else workers, include_dashboard=False,
                     logging_level="ERROR", log_to_driver=True, configure_logging=True)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise InputError(f"--address {cfg.address}: could not join a Ray cluster there ({exc}); expected the "
                             "address `ray start --head` prints, or no --address for a local instance") from None
    options: dict[str, Any] = {"num_cpus": 1, "max_retries": cfg.retries, "retry_exceptions": True}
    if memory_gb:
        options["memory"] = int(memory_gb * 2**30)
    task = ray.remote(**options)(fn)
    # At most one task per CPU of the cluster is in flight, the rest wait here: so a
    # failed job stops the run without cancelling anything. Ray's cancel can race a task
    # that is completing and abort this whole process on a failed internal check (seen
    # with Ray 2.61); a task that is running is left to finish instead (outputs are
    # written atomically, so what it writes is whole).
    capacity = max(1, int(ray.cluster_resources().get("CPU", workers)))
    queue = iter(jobs)
    in_flight: list = []

    def submit() -> None:
        for job in queue:
            in_flight.append(task.remote(*job))
            if len(in_flight) >= capacity:
                return

    try:
        submit()
        while in_flight:
            ready, in_flight[:] = ray.wait(in_flight, num_returns=1)
            for ref in ready:
                done(ray.get(ref))  # a task's exception is raised here as its own type (RayTaskError subclasses it)
            submit()
    except Exception:
        for ref in in_flight:  # no new tasks; the running ones finish, their errors are not the first
            try:
                done(ray.get(ref))
            except Exception:
                pass
        raise
    except BaseException:  # Ctrl-C: running tasks end with the Ray instance we started (below)
        if not started:  # the caller's instance lives on, so its tasks are cancelled here
            for ref in in_flight:
                ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
