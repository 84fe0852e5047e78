"""``recon bench extract``: adaptive vs dense extraction on a human-shaped field.

The field is the signed distance to a posed anny body (:class:`recon.field.MeshField`)
in a cube around it (as PIFuHD's cubic evaluation box). For each resolution it
records, for both modes: field evaluations (and their fraction of the dense grid),
wall time per stage, peak resident memory, and, against the dense reference, the
number of inside/outside samples that differ and the Chamfer distance between the
two meshes. Writes ``bench_extract.json`` and ``bench_extract.png``.
"""

from __future__ import annotations

import gc
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from recon.errors import InputError
from recon.extract import ExtractConfig, Extractor
from recon.field import Bounds, MeshField
from recon.io import atomic_output, check_output_files, prepare_output_folder, write_json
from recon.meshquery import MeshQuery

__all__ = ["run_bench_extract", "human_field", "chamfer_cm"]


def human_field(pose: str = "a-pose", margin: float = 0.05) -> MeshField:
    """Signed distance to the default adult anny body in ``pose``, in a cube around it."""
    from recon.body import AnnyBody, Phenotype, preset_pose

    body = AnnyBody().pose(Phenotype(), preset_pose(pose)).to_trimesh()
    bounds = Bounds.around(body.vertices, margin).cube()
    return MeshField(body.vertices, body.faces, bounds, name=f"anny {pose}")


def chamfer_cm(a, b, samples: int = 100_000, seed: int = 0) -> float:
    """Symmetric point-to-surface Chamfer (mean of both one-sided means), in cm.

    Area-weighted surface samples, exact point-to-triangle distances
    (:meth:`recon.meshquery.MeshQuery.distance`, open3d)."""
    import trimesh

    def one_sided(src, dst) -> float:
        pts, _ = trimesh.sample.sample_surface(src, samples, seed=seed)
        return float(MeshQuery.from_trimesh(dst).distance(pts).mean())

    return 100.0 * 0.5 * (one_sided(a, b) + one_sided(b, a))


def _row(result, mode: str) -> dict:
    s = result.stats
    return {
        "mode": mode,
        "evaluations": s.evaluations,
        "dense_evaluations": s.dense_evaluations,
        "evaluated_percent": 100.0 * s.evaluated_fraction,
        "seconds": s.seconds,
        "stage_seconds": s.stage_seconds,
        "peak_rss_gb": s.peak_rss_bytes / 2**30,
        "peak_rss_delta_gb": s.peak_rss_delta_bytes / 2**30,
        "vertices": s.vertices,
        "faces": s.faces,
        "watertight": bool(result.mesh.is_watertight),
        "blocks_allocated": s.blocks_allocated,
        "blocks_total": s.blocks_total,
        "block_cells": s.block_cells,
        "refinement_rounds": s.refinement_rounds,
    }


def _outside_guarantee(adaptive, dense) -> int:
    """Differing samples that lie in an inside/outside component holding an evaluated
    sample: the adaptive guarantee says there are none (see docs/EXTRACTION.md)."""
    import scipy.ndimage as ndi

    wrong = adaptive.sign_grid != dense.sign_grid
    if not wrong.any():
        return 0
    count = 0
    for side in (True, False):
        labels, _ = ndi.label(dense.sign_grid == side)
        hit = np.unique(labels[wrong & (dense.sign_grid == side)])
        seen = np.unique(labels[adaptive.evaluated_grid & (dense.sign_grid == side)])
        bad = np.intersect1d(hit, seen)
        count += int(np.isin(labels[wrong], bad[bad > 0]).sum())
        del labels
    return count


def run_bench_extract(cmd) -> int:
    json_path, png_path = check_output_files(cmd.output_dir, ["bench_extract.json", "bench_extract.png"],
                                             force=cmd.force)
    if any(r < 8 for r in cmd.resolutions):
        raise InputError(f"--resolutions: expected integers >= 8, got {list(cmd.resolutions)}")
    prepare_output_folder(cmd.output_dir)

    field = human_field(cmd.pose)
    rows = []
    print(f"field: {field.describe()['type']} of anny ({cmd.pose}), {len(field.faces)} faces, cube {field.bounds.size[0]:.3f} m")
    for res in cmd.resolutions:
        with_dense = res <= cmd.dense_max
        adaptive = Extractor(ExtractConfig(resolution=res, coarse_resolution=cmd.coarse_resolution)).extract(
            field, keep_grid=with_dense
        )
        row = {"resolution": res, "adaptive": _row(adaptive, "adaptive")}
        if with_dense:
            gc.collect()
            dense = Extractor(ExtractConfig(resolution=res, dense=True)).extract(field, keep_grid=True)
            row["dense"] = _row(dense, "dense")
            row["sign_mismatches"] = int((adaptive.sign_grid != dense.sign_grid).sum())
            row["mismatches_outside_guarantee"] = _outside_guarantee(adaptive, dense)
            row["chamfer_adaptive_vs_dense_cm"] = chamfer_cm(adaptive.mesh, dense.mesh)
            row["meshes_identical"] = bool(
                adaptive.mesh.vertices.shape == dense.mesh.vertices.shape
                and len(adaptive.mesh.faces) == len(dense.mesh.faces)
                and np.array_equal(np.sort(adaptive.mesh.vertices, 0), np.sort(dense.mesh.vertices, 0))
            )
            row["speedup"] = dense.stats.seconds / adaptive.stats.seconds
            del dense
        del adaptive
        gc.collect()
        rows.append(row)
        a = row["adaptive"]
        line = (
            f"{res:5d}^3  adaptive: {a['evaluations']:>10,d} evals ({a['evaluated_percent']:.2f}% of dense) "
            f"{a['seconds']:7.2f} s  peak {a['peak_rss_gb']:.2f} GB"
        )
        if "dense" in row:
            d = row["dense"]
            line += (
                f" | dense: {d['seconds']:7.2f} s  peak {d['peak_rss_gb']:.2f} GB | mismatches {row['sign_mismatches']}"
                f" ({row['mismatches_outside_guarantee']} outside the guarantee)"
                f"  chamfer {row['chamfer_adaptive_vs_dense_cm']:.2e} cm  identical={row['meshes_identical']}"
            )
        print(line, flush=True)

    record = {
        "benchmark": "extract",
        "definition": "adaptive vs dense marching cubes of a MeshField (anny body) in a cube; "
        "evaluations = field points evaluated; peak_rss = process resident set peak during extraction; "
        "chamfer = mean of both one-sided point-to-surface means, 100k area-weighted samples, cm",
        "field": field.describe(),
        "pose": cmd.pose,
        "coarse_resolution": cmd.coarse_resolution,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "rows": rows,
    }
    write_json(record, json_path, force=cmd.force)
    _chart(rows, png_path, cmd.force)
    print(f"wrote {json_path} and {png_path}")
    return 0


def _chart(rows: list[dict], path: Path, force: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = [r["resolution"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for mode, colour in (("adaptive", "tab:blue"), ("dense", "tab:red")):
        xs = [r["resolution"] for r in rows if mode in r]
        if not xs:
            continue
        get = lambda k: [r[mode][k] for r in rows if mode in r]  # noqa: E731
        axes[0].plot(xs, get("evaluations"), "o-", color=colour, label=mode)
        axes[1].plot(xs, get("seconds"), "o-", color=colour, label=mode)
        axes[2].plot(xs, get("peak_rss_gb"), "o-", color=colour, label=mode)
    for ax, title in zip(axes, ("field evaluations", "wall time [s]", "peak RSS [GB]")):
        ax.set_xscale("log", base=2)
        ax.set_xticks(res, [str(r) for r in res])
        ax.set_xlabel("resolution")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_yscale("log")
    axes[1].set_yscale("log")
    fig.suptitle("recon extract: adaptive vs dense on an anny body (MeshField)")
    fig.tight_layout()
    with atomic_output(path, force=force, suffixes=(".png",)) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _busy(seconds: float) -> None:
    """One core of artificial load (a worker of ``bench extract-repeat --load-workers``)."""
    end = time.perf_counter() + seconds
    x = 0.0
    while time.perf_counter() < end:
        x = (x + 1.0) * 0.999


def run_bench_extract_repeat(cmd) -> int:
    """Extract the same field adaptively and densely ``cmd.runs`` times (optionally beside
    busy worker processes) and count the runs whose sign grids differ: the loop that found
    the VML sqrt fault behind the once-flaky torus case (docs/EXTRACTION.md)."""
    import multiprocessing

    from recon.field import field_from_spec

    [json_path] = check_output_files(cmd.output_dir, ["bench_extract_repeat.json"], force=cmd.force)
    if cmd.runs < 1 or cmd.load_workers < 0:
        raise InputError(f"runs, load_workers: expected >= 1 and >= 0, got {cmd.runs} and {cmd.load_workers}")
    field = field_from_spec(cmd.field_spec)
    ctx = multiprocessing.get_context("spawn")
    load = [ctx.Process(target=_busy, args=(3600.0,), daemon=True) for _ in range(cmd.load_workers)]
    for p in load:
        p.start()
    failures, seconds = [], []
    try:
        dense = Extractor(ExtractConfig(resolution=cmd.resolution, dense=True, progress=False)).extract(
            field, keep_grid=True).sign_grid
        for run in range(cmd.runs):
            t0 = time.perf_counter()
            adaptive = Extractor(ExtractConfig(resolution=cmd.resolution, progress=False)).extract(field, keep_grid=True)
            seconds.append(time.perf_counter() - t0)
            wrong = int((adaptive.sign_grid != dense).sum())
            if wrong:
                failures.append({"run": run, "samples_differing": wrong})
    finally:
        for p in load:
            p.terminate()
    prepare_output_folder(cmd.output_dir)
    record = {"field": cmd.field_spec, "resolution": cmd.resolution, "runs": cmd.runs, "load_workers": cmd.load_workers,
              "torch_threads": torch.get_num_threads(), "failures": failures,
              "median_seconds": statistics.median(seconds)}
    write_json(record, json_path, force=cmd.force)
    print(f"{cmd.field_spec} at {cmd.resolution}: {len(failures)} of {cmd.runs} adaptive runs differ from dense "
          f"(beside {cmd.load_workers} busy processes); wrote {json_path}")
    return 1 if failures else 0
