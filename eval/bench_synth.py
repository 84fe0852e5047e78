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


def run_bench_synth(cmd) -> int:
    from eval.datasets import SingleImageSetConfig, write_single_image_set
    from eval.synth import ScanSetConfig, write_scan_set

    out = Path(cmd.output)
    check_output_path(out, force=cmd.force, suffixes=(".json",))
    work = Path(cmd.work_dir)
    if work.exists():
        if not cmd.force:
            from recon.errors import OutputExistsError

            raise OutputExistsError(f"work folder {work} exists; pass --force to replace it")
        shutil.rmtree(work)
    work.mkdir(parents=True)
    t0 = time.perf_counter()
    write_scan_set(work / "scans", ScanSetConfig(count=cmd.count, seed=cmd.seed, workers=cmd.workers, tiny=cmd.tiny))
    scans_s = time.perf_counter() - t0
    views = SingleImageSetConfig(yaw_step_deg=360.0 / cmd.views, resolutions=(cmd.resolution,), workers=cmd.workers)
    dirs = sorted((work / "scans").iterdir())
    t0 = time.perf_counter()
    write_single_image_set(dirs, work / "single_image", views)
    render_s = time.perf_counter() - t0
    per_scan, per_view = scans_s / cmd.count, render_s / (cmd.count * cmd.views)
    record = {
        "benchmark": "synth",
        "measured": {
            "scans": cmd.count,
            "views_per_scan": cmd.views,
            "resolution": cmd.resolution,
            "workers": cmd.workers,
            "tiny": cmd.tiny,
            "scan_seconds": scans_s,
            "render_seconds": render_s,
            "seconds_per_scan": per_scan,
            "seconds_per_view": per_view,
        },
        "projected_100_scans_x_36_views": {
            "scan_seconds": 100 * per_scan,
            "render_seconds": 3600 * per_view,
            "total_minutes": (100 * per_scan + 3600 * per_view) / 60,
            "note": "linear projection of the measured per-scan and per-view times",
        },
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
    }
    write_json(record, out, force=cmd.force)
    p = record["projected_100_scans_x_36_views"]
    print(
        f"measured {cmd.count} scans in {scans_s:.1f} s ({per_scan:.1f} s/scan), {cmd.count * cmd.views} views at "
        f"{cmd.resolution}² in {render_s:.1f} s ({per_view:.2f} s/view), {cmd.workers} workers\n"
        f"projected 100 scans x 36 views: {p['total_minutes']:.1f} min; wrote {out}"
    )
    return 0
