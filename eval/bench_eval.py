"""Speed of the evaluator (``eval.metrics``) against a PIFuHD/ICON-style evaluator.

For each test mesh size it times, in one run on this machine:

* **fast**: Chamfer + P2S (both directions) + F-scores at ``samples`` area-weighted
  samples per mesh: ``evaluate_meshes(..., EvalConfig(iou=False, normal=False))``
  end to end (validation, sampling, open3d scene builds, exact distances);
* **normal**: the normal metrics (``normal_metrics``: 4 views x 2 meshes at 512²,
  renderers built inside);
* **iou**: the volumetric IoU at its default point counts (for information);
* **slow**: the evaluator of PIFuHD (and ICON's first release): ``trimesh.sample`` +
  ``trimesh.proximity.closest_point`` in both directions, on ``slow_points`` points
  per direction (it takes seconds per 100k points), its time scaled linearly to
  ``samples`` (``trimesh.proximity`` uses ``rtree``, one of recon's dependencies).

Test meshes: marching cubes (``recon.extract``) of the built-in 1.8 m stick figure
(``capsules``) at grid resolutions giving ~30k and ~200k faces; the prediction is the
same mesh displaced along its normals by a smooth pattern of up to 1 cm (so distances
are realistic, not zero). Writes ``bench_eval.json`` and ``bench_eval.png`` and prints
a table. Timings are medians of ``repeats`` runs; compare them only as ratios within
one run (the machine is shared).
"""

from __future__ import annotations

import gc
import os
import platform
import statistics
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from recon.errors import InputError
from recon.io import atomic_output, check_output_files, prepare_output_folder, write_json

__all__ = ["BenchEvalConfig", "bench_eval", "run_bench_eval", "bench_meshes", "slow_chamfer_p2s"]


@dataclass
class BenchEvalConfig:
    """Benchmark the evaluator against a trimesh-closest-point (PIFuHD/ICON-style) one."""

    output_dir: Path = field(
        default=Path("out/bench_eval"), metadata={"help": "folder for bench_eval.json and bench_eval.png"}
    )
    samples: int = field(default=100_000, metadata={"help": "surface samples per mesh for the fast evaluator"})
    slow_points: int = field(
        default=2_000, metadata={"help": "points per direction for the slow evaluator (time scaled to --samples)"}
    )
    resolutions: tuple[int, ...] = field(
        default=(160, 416),
        metadata={"help": "marching-cubes resolutions of the test figure (160: ~30k faces, 416: ~200k faces)"},
    )
    repeats: int = field(default=3, metadata={"help": "timed repetitions (the median is reported)"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


def bench_meshes(resolution: int) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """``(pred, gt)``: the stick figure at ``resolution`` and a copy displaced along its
    vertex normals by ``0.01 m * sin(9 y) cos(7 x) sin(5 z + 1)`` (at most 1 cm)."""
    from recon.extract import ExtractConfig, Extractor
    from recon.field import field_from_spec

    gt = Extractor(ExtractConfig(resolution=resolution)).extract(field_from_spec("capsules")).mesh
    gt = trimesh.Trimesh(np.asarray(gt.vertices), np.asarray(gt.faces), process=False)
    v = gt.vertices
    bump = 0.01 * np.sin(9 * v[:, 1]) * np.cos(7 * v[:, 0]) * np.sin(5 * v[:, 2] + 1)
    pred = trimesh.Trimesh(v + gt.vertex_normals * bump[:, None], gt.faces, process=False)
    return pred, gt


def slow_chamfer_p2s(pred: trimesh.Trimesh, gt: trimesh.Trimesh, points: int, seed: int = 0) -> dict:
    """PIFuHD's evaluator (``get_chamfer_dist`` / ``get_surface_dist``): trimesh surface
    samples, ``trimesh.proximity.closest_point`` to the other mesh, means in cm."""
    sample_pred, _ = trimesh.sample.sample_surface(pred, points, seed=seed)
    sample_gt, _ = trimesh.sample.sample_surface(gt, points, seed=seed + 1)
    _, d_pg, _ = trimesh.proximity.closest_point(gt, sample_pred)  # needs rtree (a dependency)
    _, d_gp, _ = trimesh.proximity.closest_point(pred, sample_gt)
    return {
        "p2s_cm": 100 * float(d_pg.mean()),
        "p2s_gt_to_pred_cm": 100 * float(d_gp.mean()),
        "chamfer_cm": 50 * float(d_pg.mean() + d_gp.mean()),
        "points": (sample_pred, sample_gt),
        "distances": (d_pg, d_gp),
    }


def _timed(fn, repeats: int) -> tuple[list[float], Any]:
    times, out = [], None
    for _ in range(repeats):
        gc.collect()
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return times, out


def bench_eval(cfg: Any) -> dict:
    """Run the benchmark described in the module docstring; returns the JSON record."""
    from eval.metrics import EvalConfig, _prepare, evaluate_meshes, normal_metrics, point_to_surface_distance, volume_iou

    if cfg.samples < 10_000 or cfg.slow_points < 100 or cfg.repeats < 1:
        raise InputError(
            f"bench eval: expected samples >= 10000, slow_points >= 100 and repeats >= 1, got "
            f"{cfg.samples}, {cfg.slow_points}, {cfg.repeats}"
        )
    if any(r < 16 for r in cfg.resolutions):
        raise InputError(f"--resolutions: expected integers >= 16, got {list(cfg.resolutions)}")
    rows = []
    backend = "trimesh.proximity.closest_point"
    load_start = os.getloadavg()
    for res in cfg.resolutions:
        pred, gt = bench_meshes(res)
        fast_cfg = EvalConfig(samples=cfg.samples, iou=False, normal=False)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # MC meshes may hold a few zero-area faces
            evaluate_meshes(pred, gt, fast_cfg)  # warm-up (imports, thread pools)
            fast_times, fast = _timed(lambda: evaluate_meshes(pred, gt, fast_cfg), cfg.repeats)
            p = _prepare(pred, "prediction", "m", allow_empty=False, notes=[])
            g = _prepare(gt, "GT", "m", allow_empty=False, notes=[])
            normal_cfg = EvalConfig()
            normal_times, nm = _timed(lambda: normal_metrics(p, g, normal_cfg), cfg.repeats)
            iou_times, (iou, _) = _timed(
                lambda: volume_iou(p, g, uniform=normal_cfg.iou_uniform, near=normal_cfg.iou_near, seed=0), 1
            )
            full_times, full = _timed(lambda: evaluate_meshes(pred, gt, EvalConfig(samples=cfg.samples)), 1)
        slow_times, slow = _timed(lambda: slow_chamfer_p2s(pred, gt, cfg.slow_points), 1)
        # the fast distances on the slow evaluator's own points: same numbers?
        d_pg = point_to_surface_distance(slow["points"][0], g)
        d_gp = point_to_surface_distance(slow["points"][1], p)
        agree_um = 1e6 * max(np.abs(d_pg - slow["distances"][0]).max(), np.abs(d_gp - slow["distances"][1]).max())
        fast_s = statistics.median(fast_times)
        slow_scaled = slow_times[0] * cfg.samples / cfg.slow_points
        row = {
            "resolution": res,
            "faces_gt": len(gt.faces),
            "faces_pred": len(pred.faces),
            "samples": cfg.samples,
            "fast_seconds": fast_s,
            "fast_seconds_all": fast_times,
            "fast_stage_seconds": fast.seconds,
            "normal_seconds": statistics.median(normal_times),
            "normal_seconds_all": normal_times,
            "iou_seconds": iou_times[0],
            "full_evaluate_seconds": full_times[0],
            "slow_points": cfg.slow_points,
            "slow_seconds_measured": slow_times[0],
            "slow_seconds_scaled": slow_scaled,
            "speedup": slow_scaled / fast_s,
            "distance_agreement_um": agree_um,
            "chamfer_cm": fast.chamfer_cm,
            "p2s_cm": fast.p2s_cm,
            "p2s_gt_to_pred_cm": fast.p2s_gt_to_pred_cm,
            "slow_chamfer_cm": slow["chamfer_cm"],
            "normal": nm["normal"],
            "iou": iou,
            "full": {k: v for k, v in full.to_dict().items() if k not in ("definitions", "config", "normal_views")},
        }
        rows.append(row)
        print(
            f"{len(gt.faces):>8,d} faces | fast {fast_s:6.3f} s | normal {row['normal_seconds']:6.3f} s | "
            f"iou {row['iou_seconds']:6.3f} s | slow {slow_scaled:7.2f} s (scaled from {cfg.slow_points} pts: "
            f"{slow_times[0]:.3f} s) | x{row['speedup']:.0f} | agree {agree_um:.3f} um",
            flush=True,
        )
    return {
        "benchmark": "eval",
        "definition": "fast = evaluate_meshes(iou=False, normal=False): Chamfer + P2S both directions + F-scores, "
        "samples per mesh, end to end; normal = normal_metrics: 4 views x 2 meshes at 512^2 incl. renderer "
        "builds; slow = PIFuHD-style trimesh.sample + closest point both directions on slow_points per "
        "direction, time scaled linearly to samples; seconds are medians of repeats",
        "slow_backend": backend,
        "repeats": cfg.repeats,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "load_average_at_start": load_start,
        },
        "rows": rows,
    }


def _table(record: dict) -> str:
    head = (
        "| faces (GT) | fast: Chamfer+P2S+F @ {n} samples [s] | normal 4x2 @ 512² [s] | IoU [s] | "
        "slow (PIFuHD-style, scaled) [s] | speed-up |"
    )
    lines = [head.format(n=record["rows"][0]["samples"] if record["rows"] else "?"), "|---:|---:|---:|---:|---:|---:|"]
    for r in record["rows"]:
        lines.append(
            f"| {r['faces_gt']:,} | {r['fast_seconds']:.3f} | {r['normal_seconds']:.3f} | {r['iou_seconds']:.3f} | "
            f"{r['slow_seconds_scaled']:.2f} (from {r['slow_points']} pts) | x{r['speedup']:.0f} |"
        )
    return "\n".join(lines)


def _chart(record: dict, path: Path, force: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = record["rows"]
    labels = [f"{r['faces_gt'] / 1000:.0f}k faces" for r in rows]
    series = [
        ("fast Chamfer+P2S+F", "fast_seconds", "tab:blue"),
        ("normal (4 views x 2)", "normal_seconds", "tab:green"),
        ("IoU", "iou_seconds", "tab:orange"),
        ("PIFuHD-style (scaled)", "slow_seconds_scaled", "tab:red"),
    ]
    x = np.arange(len(rows))
    width = 0.2
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for k, (name, key, colour) in enumerate(series):
        ax.bar(x + (k - 1.5) * width, [r[key] for r in rows], width, label=name, color=colour)
    ax.set_xticks(x, labels)
    ax.set_yscale("log")
    ax.set_ylabel("seconds")
    ax.set_title(f"eval.metrics speed, {rows[0]['samples'] if rows else ''} samples per mesh")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_output(path, force=force, suffixes=(".png",)) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def run_bench_eval(cmd: Any = None, **overrides: Any) -> int:
    """``recon bench eval``: run :func:`bench_eval`, print a table, write
    ``bench_eval.json`` and ``bench_eval.png`` into ``cmd.output_dir``. ``cmd`` is a
    :class:`BenchEvalConfig` (or any object with its attributes); keyword arguments
    override its fields."""
    cfg = cmd if cmd is not None else BenchEvalConfig()
    if overrides:
        values = {k: getattr(cfg, k) for k in BenchEvalConfig.__dataclass_fields__}
        values.update(overrides)
        cfg = BenchEvalConfig(**values)
    json_path, png_path = check_output_files(cfg.output_dir, ["bench_eval.json", "bench_eval.png"], force=cfg.force)
    record = bench_eval(cfg)
    prepare_output_folder(cfg.output_dir)
    print(_table(record))
    print(f"slow evaluator: {record['slow_backend']}")
    write_json(record, json_path, force=cfg.force)
    _chart(record, png_path, cfg.force)
    print(f"wrote {json_path} and {png_path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(run_bench_eval())
