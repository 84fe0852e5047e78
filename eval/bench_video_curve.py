"""``recon bench video-curve``: a video model's accuracy against its training time.

A run trained with ``--snapshot-every N`` keeps ``snapshots/step_<N>.safetensors``,
each with its ``train_seconds``. For every snapshot (and the run's final model) this
calibrates the density level as ``recon video calibrate`` does (on the first scored
frame), meshes the scored frames through the shared pipeline and scores them against
the clip's clothed GT scans (Chamfer, P2S), and renders one held-out camera (PSNR).
The naked posed body is scored on the same frames as the baseline line. Writes
``bench_video_curve.json`` and ``bench_video_curve.png``.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError
from recon.parallel import ExecutorConfig, run_jobs

__all__ = ["BenchVideoCurveConfig", "run_bench_video_curve", "curve_row"]


@dataclass
class BenchVideoCurveConfig:
    run: Path = field(metadata={"help": "a training run folder with snapshots/ (recon video train --snapshot-every)",
                                "positional": True})
    method: str = field(default="neuralbody", metadata={"help": "the video method (recon.methods)"})
    frames: tuple[int, ...] = field(default=(), metadata={"help": "frames to score (default: 3 spread over the clip)"})
    view: Optional[int] = field(default=None, metadata={"help": "held-out camera to render (default: the first)"})
    resolution: int = field(default=128, metadata={"help": "extraction resolution of the meshes"})
    calibration_resolution: int = field(default=64, metadata={"help": "extraction resolution while calibrating"})
    samples: int = field(default=64, metadata={"help": "samples per ray when rendering"})
    output_dir: Path = field(default=Path("out/bench_video_curve"), metadata={"help": "folder for the JSON and chart"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})
    workers: int = field(default=1, metadata={"help": "models scored at once (each worker loads its model and the "
                                                      "clip; the seconds are then shared-machine figures)"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})


def _models(run: Path) -> list[Path]:
    snaps = sorted((run / "snapshots").glob("step_*.safetensors")) if (run / "snapshots").is_dir() else []
    final = run / "model.safetensors"
    models = snaps + ([final] if final.is_file() else [])
    if not models:
        raise InputError(f"run {run}: no snapshots/step_*.safetensors and no model.safetensors (expected a run of "
                         f"recon video train, with --snapshot-every for a curve)")
    return models


def run_bench_video_curve(cmd: BenchVideoCurveConfig) -> int:
    from recon.io import check_output_files, prepare_output_folder, read_mesh, write_json
    from recon.methods import load_method
    from recon.video_set import read_trained_video

    from .bench_video import naked_body_mesh
    from .metrics import DEFINITION_VERSION, EvalConfig, evaluate_meshes

    run = Path(cmd.run)
    models = _models(run)
    json_path, png_path = check_output_files(cmd.output_dir, ["bench_video_curve.json", "bench_video_curve.png"],
                                             force=cmd.force)
    if not isinstance(cmd.workers, int) or cmd.workers < 1:
        raise InputError(f"workers: expected at least 1, got {cmd.workers!r}")
    cmd.executor.validate()
    method = load_method(cmd.method, "video")
    # every model file is read here first: a broken one is refused before any work, and
    # the final model is dropped when it is the last snapshot
    steps, todo = [], []
    for path in models:
        step = method.load(path).info.get("step")
        if not (todo and step == steps[-1]):
            steps.append(step)
            todo.append(path)
    first = method.load(models[-1])
    train_video = read_trained_video(first.info)
    video = read_trained_video(first.info, all_cameras=True)
    held_out = [v for v in range(len(video.cameras)) if v not in train_video.views]
    view = cmd.view if cmd.view is not None else (held_out[0] if held_out else None)
    if view is not None and not 0 <= view < len(video.cameras):
        raise InputError(f"view: expected a camera index in 0..{len(video.cameras) - 1}, got {view}")
    trained = train_video.frames
    frames = list(cmd.frames) or sorted({trained[0], trained[len(trained) // 2], trained[-1]})
    metrics, naked = EvalConfig(), []
    for f in frames:
        path = _gt_path(video, f)
        if not path.is_file():
            raise InputError(f"scan {path}: no GT scan for frame {f} (expected a clip from recon synth video)")
        naked.append(evaluate_meshes(naked_body_mesh(video.vertices(f)), read_mesh(path), metrics))
    baseline = {"chamfer_cm": statistics.mean(m.chamfer_cm for m in naked),
                "p2s_cm": statistics.mean(m.p2s_cm for m in naked)}
    prepare_output_folder(cmd.output_dir)

    def report(result: tuple[int, dict]) -> None:
        r = result[1]
        print(f"step {r['step']} ({r['train_minutes']:.1f} min): Chamfer {r['chamfer_cm']:.2f} cm, "
              f"P2S {r['p2s_cm']:.2f} cm" + (f", PSNR {r['psnr_image']:.2f} dB" if view is not None else ""),
              flush=True)

    results = run_jobs(curve_row, [(cmd, k, str(path), frames, view) for k, path in enumerate(todo)],
                       workers=cmd.workers, executor=cmd.executor, memory_gb=4.0, on_result=report)
    rows = [row for _, row in sorted(results, key=lambda r: r[0])]  # training order, whatever order they finished in
    record = {"benchmark": "recon bench video-curve", "metrics_definition": DEFINITION_VERSION, "run": str(run),
              "frames": frames, "view": view, "resolution": cmd.resolution, "naked_body": baseline,
              "workers": cmd.workers, "backend": cmd.executor.backend, "rows": rows}
    write_json(record, json_path, force=cmd.force)
    _chart(rows, baseline, png_path, view)
    print(f"naked body on the same frames: Chamfer {baseline['chamfer_cm']:.2f} cm; wrote {json_path}, {png_path}")
    return 0


def _gt_path(video, frame: int) -> Path:
    return video.root / "scans" / f"{video.number(frame)}.ply"


def curve_row(cmd: BenchVideoCurveConfig, k: int, path: str, frames: list[int], view: Optional[int]) -> tuple[int, dict]:
    """Score the ``k``-th model file: calibrate its level on the first frame, mesh and
    score ``frames`` against their GT scans, render held-out camera ``view`` (None:
    none). ``(k, row)``; runs in a worker."""
    from recon.extract import ExtractConfig
    from recon.io import read_mesh
    from recon.methods import load_method
    from recon.pipeline import field_to_mesh
    from recon.post import PostConfig
    from recon.video_set import read_trained_video

    from .image_scores import image_scores
    from .metrics import EvalConfig, evaluate_meshes

    rec = load_method(cmd.method, "video").load(Path(path))
    train_video = read_trained_video(rec.info)
    video = read_trained_video(rec.info, all_cameras=True)
    metrics, post = EvalConfig(), PostConfig(keep_largest=True)
    t0 = time.perf_counter()
    cal = rec.calibrate_level(train_video, frames[:1], resolution=cmd.calibration_resolution)
    scores = []
    for f in frames:
        mesh = field_to_mesh(rec.field(train_video, f), ExtractConfig(resolution=cmd.resolution, progress=False),
                             post, colors=False).mesh
        m = evaluate_meshes(mesh, read_mesh(_gt_path(video, f)), metrics)
        row = {"frame": f, "chamfer_cm": m.chamfer_cm, "p2s_cm": m.p2s_cm, "normal": m.normal}
        if view is not None:
            r = rec.render(video, f, view, samples=cmd.samples)
            row.update(image_scores(r["rgb"], video.image(f, view) * video.mask(f, view)[..., None], r["box"]))
        scores.append(row)
    return k, {"model": path, "step": rec.info.get("step"),
               "train_minutes": float(rec.info.get("train_seconds", float("nan"))) / 60,
               "density_level": cal["best"]["level"], "silhouette_iou": cal["best"]["silhouette_iou"],
               "chamfer_cm": statistics.mean(s["chamfer_cm"] for s in scores),
               "p2s_cm": statistics.mean(s["p2s_cm"] for s in scores),
               "psnr_image": statistics.mean(s["psnr_image"] for s in scores) if view is not None else None,
               "psnr_box": statistics.mean(s["psnr_box"] for s in scores) if view is not None else None,
               "seconds": time.perf_counter() - t0, "frames": scores}


def _chart(rows: list[dict], baseline: dict, path: Path, view) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    minutes = [r["train_minutes"] for r in rows]
    fig, axes = plt.subplots(1, 2 if view is not None else 1, figsize=(10 if view is not None else 5, 3.6), squeeze=False)
    ax = axes[0, 0]
    ax.plot(minutes, [r["chamfer_cm"] for r in rows], "o-", label="model")
    ax.axhline(baseline["chamfer_cm"], color="grey", ls="--", label="naked body")
    ax.set(xlabel="training minutes", ylabel="Chamfer (cm)", title="mesh vs clothed GT")
    ax.legend()
    if view is not None:
        ax = axes[0, 1]
        ax.plot(minutes, [r["psnr_image"] for r in rows], "o-", label="whole image")
        ax.plot(minutes, [r["psnr_box"] for r in rows], "s-", label="body box")
        ax.set(xlabel="training minutes", ylabel="PSNR (dB)", title=f"held-out camera {view}")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
