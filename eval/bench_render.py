"""``recon bench render``: seconds per view of the headless CPU renderer.

Renders an anny body (~27k faces, the size of a scan) from orthographic and
perspective cameras and reports the median time per view for the geometry passes
(mask, depth, normal), for all passes (plus albedo and shaded RGB), and, measured
in the same run, open3d's bare ``cast_rays`` for the same rays: the floor that
ray casting on this machine allows.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from recon.camera import OrthographicCamera, ring_rig
from recon.io import check_output_path, write_json
from recon.render import Renderer

__all__ = ["run_bench_render"]


def _median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run_bench_render(cmd) -> int:
    from recon.body import AnnyBody, Phenotype, preset_pose

    out = Path(cmd.output)
    check_output_path(out, force=cmd.force, suffixes=(".json",))
    mesh = AnnyBody().pose(Phenotype(), preset_pose("a-pose")).to_trimesh()
    renderer = Renderer(mesh)
    lo, hi = mesh.bounds
    center = (lo + hi) / 2
    rows = []
    for res in cmd.resolutions:
        cams = {
            "orthographic": OrthographicCamera.turntable(center, 1.1 * float((hi - lo).max()), 30.0, res),
            "perspective": ring_rig(1, radius=3.0, target=center, width=res, image_height=res)[0],
        }
        for kind, cam in cams.items():
            o, d = cam.rays()
            rays = np.concatenate([o, d], 1).astype(np.float32)
            tensor = renderer._o3d.core.Tensor(rays)
            row = {
                "resolution": res,
                "camera": kind,
                "faces": len(mesh.faces),
                "geometry_s": _median_seconds(lambda: renderer.render(cam, ("mask", "depth", "normal")), cmd.repeats),
                "all_passes_s": _median_seconds(
                    lambda: renderer.render(cam, ("mask", "depth", "normal", "albedo", "rgb")), cmd.repeats
                ),
                "cast_rays_only_s": _median_seconds(lambda: renderer.scene.cast_rays(tensor), cmd.repeats),
            }
            row["overhead_ratio"] = row["geometry_s"] / row["cast_rays_only_s"]
            rows.append(row)
            print(
                f"{res:5d}² {kind:12s}: mask+depth+normal {1e3 * row['geometry_s']:6.1f} ms, all passes "
                f"{1e3 * row['all_passes_s']:6.1f} ms, bare cast_rays {1e3 * row['cast_rays_only_s']:6.1f} ms"
            )
    record = {
        "benchmark": "render",
        "definition": f"median of {cmd.repeats} renders after one warm-up; anny a-pose body, one view",
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "rows": rows,
    }
    write_json(record, out, force=cmd.force)
    print(f"wrote {out}")
    return 0
