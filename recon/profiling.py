"""Small measurement helpers: per-stage wall time and peak resident memory.

Peak memory is sampled from the process's resident set size (``/proc/self/statm``)
by a background thread, so it sees every allocator (numpy, torch, open3d, libigl),
not only Python's; the sampling period bounds how short a spike it can miss.
"""

from __future__ import annotations

import os
import resource
import threading
import time
from collections import defaultdict
from contextlib import contextmanager

__all__ = ["Stopwatch", "PeakMemory", "current_rss_bytes", "available_memory_bytes"]

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def current_rss_bytes() -> int:
    """Resident set size of this process now (bytes); falls back to the lifetime peak."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * _PAGE
    except OSError:  # not Linux: the best portable figure is the lifetime maximum
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def available_memory_bytes() -> int:
    """Memory the machine can still give this process (MemAvailable), in bytes."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")


class PeakMemory:
    """Context manager recording the peak RSS while it is active.

    ``peak_bytes`` is the absolute peak; ``delta_bytes`` the peak above the RSS at
    entry (what the measured work itself needed)."""

    def __init__(self, period_s: float = 0.005) -> None:
        self.period_s = period_s
        self.start_bytes = 0
        self.peak_bytes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.peak_bytes = max(self.peak_bytes, current_rss_bytes())

    def __enter__(self) -> "PeakMemory":
        self.start_bytes = self.peak_bytes = current_rss_bytes()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="recon-peak-memory", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak_bytes = max(self.peak_bytes, current_rss_bytes())

    @property
    def delta_bytes(self) -> int:
        return self.peak_bytes - self.start_bytes


class Stopwatch:
    """Accumulates wall time per named stage: ``with watch("evaluate"): ...``."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, stage: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] += time.perf_counter() - t0

    def to_dict(self) -> dict[str, float]:
        return {k: round(v, 6) for k, v in self.seconds.items()}
