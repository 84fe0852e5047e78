"""Worker processes for long jobs (dataset writers, batch runs).

Workers are started with ``spawn``, never ``fork``: the parent holds thread pools
(torch, OpenMP, open3d's TBB, the peak-memory sampler), and a child forked while one
of their locks is held deadlocks. Spawned workers import what they need afresh
(a few seconds each), which long jobs amortise.
"""

from __future__ import annotations

import multiprocessing

__all__ = ["worker_context"]


def worker_context():
    """The multiprocessing context for :class:`concurrent.futures.ProcessPoolExecutor`."""
    return multiprocessing.get_context("spawn")
