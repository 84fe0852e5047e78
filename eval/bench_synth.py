"""``recon bench synth``: how long synthetic ground truth takes on this machine.

Times ``count`` scans (``recon synth scans``) and their single-image renders at one
resolution (``recon synth single-image``), both with the given worker processes,
and reports the measured totals, the per-scan and per-view figures, and the
projection to 100 scans × 36 views (linear in both counts: every scan and every
view is independent work). The projection is labelled as such.
"""

from __future__ import annotations

import os
import platform
import shutil
import time
from pathlib import Path

from recon.io import check_output_path, write_json

__all__ = ["run_bench_synth"]


def _measure(cmd, work: Path, executor) -> dict:
    from eval.datasets import SingleImageSetConfig, write_single_image_set
    from eval.synth import ScanSetConfig, write_scan_set

    work.mkdir()
    t0 = time.perf_counter()
    write_scan_set(work / "scans", ScanSetConfig(count=cmd.count, seed=cmd.seed, workers=cmd.workers, tiny=cmd.tiny),
                   executor=executor)
    scans_s = time.perf_counter() - t0
    views = SingleImageSetConfig(yaw_step_deg=360.0 / cmd.views, resolutions=(cmd.resolution,), workers=cmd.workers)
    dirs = sorted(d for d in (work / "scans").iterdir() if d.is_dir())
    t0 = time.perf_counter()
    write_single_image_set(dirs, work / "single_image", views, executor=executor)
    render_s = time.perf_counter() - t0
    return {"scans": cmd.count, "views_per_scan": cmd.views, "resolution": cmd.resolution, "workers": cmd.workers,
            "tiny": cmd.tiny, "scan_seconds": scans_s, "render_seconds": render_s,
            "seconds_per_scan": scans_s / cmd.count, "seconds_per_view": render_s / (cmd.count * cmd.views)}


def run_bench_synth(cmd) -> int:
    from recon.errors import InputError
    from recon.parallel import ExecutorConfig

    out = Path(cmd.output)
    check_output_path(out, force=cmd.force, suffixes=(".json",))
    bad = [b for b in cmd.backends if b not in ("local", "ray")]
    if bad or not cmd.backends:
        raise InputError(f"backends: expected local and/or ray, got {list(cmd.backends)}")
    work = Path(cmd.work_dir)
    if work.exists():
        if not cmd.force:
            from recon.errors import OutputExistsError

            raise OutputExistsError(f"work folder {work} exists; pass --force to replace it")
        shutil.rmtree(work)
    work.mkdir(parents=True)
    measured, startup = {}, None
    for backend in cmd.backends:
        if backend == "ray":  # started once here, so its start-up is timed apart from the work
            from recon.errors import require

            ray = require("ray", "bench synth --backends ray (pip install recon[ray])")
            t0 = time.perf_counter()
            ray.init(num_cpus=cmd.workers, include_dashboard=False, logging_level="ERROR")
            startup = time.perf_counter() - t0
        try:
            measured[backend] = _measure(cmd, work / backend, ExecutorConfig(backend=backend))
        finally:
            if backend == "ray":
                ray.shutdown()
    first = measured[cmd.backends[0]]
    per_scan, per_view = first["seconds_per_scan"], first["seconds_per_view"]
    record = {
        "benchmark": "synth",
        "measured": first,
        "backends": measured,
        "ray_startup_seconds": startup,
        "projected_100_scans_x_36_views": {
            "backend": cmd.backends[0],
            "scan_seconds": 100 * per_scan,
            "render_seconds": 3600 * per_view,
            "total_minutes": (100 * per_scan + 3600 * per_view) / 60,
            "note": "linear projection of the measured per-scan and per-view times",
        },
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
    }
    write_json(record, out, force=cmd.force)
    for backend, m in measured.items():
        print(f"{backend}: {cmd.count} scans in {m['scan_seconds']:.1f} s ({m['seconds_per_scan']:.1f} s/scan), "
              f"{cmd.count * cmd.views} views at {cmd.resolution}² in {m['render_seconds']:.1f} s "
              f"({m['seconds_per_view']:.2f} s/view), {cmd.workers} workers")
    if startup is not None:
        print(f"ray: start-up {startup:.1f} s (not in the figures above)")
    p = record["projected_100_scans_x_36_views"]
    print(f"projected 100 scans x 36 views ({cmd.backends[0]}): {p['total_minutes']:.1f} min; wrote {out}")
    return 0
