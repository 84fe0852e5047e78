"""``recon bench video``: a trained video model's meshes and renderings against ground
truth, beside the baselines every such method must beat, measured in one run.

Per frame of a synthetic clip (``recon synth video``, whose ``scans/<frame>.ply`` are
the clothed GT scans): Chamfer / P2S / Normal / F-score (:mod:`eval.metrics`) of

* the method's mesh (through its public API and the shared pipeline);
* the **naked body**: the posed body model's own mesh (the video's vertices with the
  body model's faces), what a method adds clothes to;
* the **visual hull** of the training masks and of every camera's masks, carved on a
  grid of ``hull_voxel_m`` (what the masks alone say);

and, on the held-out cameras, PSNR and SSIM of the method's renderings (over the image
and inside the body's box). Writes ``bench_video.json``.
"""

from __future__ import annotations

import functools
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from recon.errors import InputError
from recon.field import Bounds, Field, FieldKind
from recon.parallel import ExecutorConfig, run_jobs

__all__ = ["BenchVideoConfig", "run_bench_video", "VisualHullField", "naked_body_mesh"]


class VisualHullField(Field):
    """Occupancy 1 where a world point lies inside the visual hull of the given cameras'
    masks (:class:`recon.visual_hull.MaskHull`), 0 elsewhere, over ``bounds``."""

    def __init__(self, cameras, masks, bounds: Bounds) -> None:
        from recon.visual_hull import MaskHull

        super().__init__(bounds, FieldKind.OCCUPANCY)
        self.hull = MaskHull(cameras, masks)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.hull.contains(points).to(torch.float32)


def naked_body_mesh(vertices: np.ndarray):
    """The body model's own mesh on a frame's vertices (anny's topology)."""
    import trimesh

    from recon.body import AnnyBody

    faces = AnnyBody().faces
    if int(faces.max()) + 1 != len(vertices):
        raise InputError(f"vertices: {len(vertices)} of them, but anny's topology has {int(faces.max()) + 1}; the naked "
                         f"body baseline needs the body model the video was made with")
    return trimesh.Trimesh(vertices, faces, process=False)


@dataclass
class BenchVideoConfig:
    checkpoint: Path = field(metadata={"help": "a calibrated video model (recon video calibrate)", "positional": True})
    video: Optional[Path] = field(default=None, metadata={"help": "the clip (default: the one it was trained on)"})
    method: str = field(default="neuralbody", metadata={"help": "the video method (recon.methods)"})
    frames: tuple[int, ...] = field(default=(), metadata={"help": "frames to score (default: every trained one)"})
    resolution: int = field(default=256, metadata={"help": "extraction resolution of the method's meshes"})
    hull_voxel_m: float = field(default=0.005, metadata={"help": "grid spacing (m) of the visual-hull baselines"})
    views: tuple[int, ...] = field(
        default=(), metadata={"help": "cameras to render and score (default: every held-out one); fixed ones "
                                      "compare models trained on other cameras"})
    samples: int = field(default=64, metadata={"help": "samples per ray when rendering held-out cameras"})
    baselines: bool = field(default=True, metadata={"help": "also score the naked body and the visual hulls"})
    renders: bool = field(default=True, metadata={"help": "render the held-out cameras for PSNR (they do not depend "
                                                          "on --resolution: leave them out of a resolution sweep)"})
    far_voxels: float = field(default=2.0, metadata={"help": "record the share of the method's field evaluations "
                                                             "farther than this many voxels from its mesh"})
    output_dir: Path = field(default=Path("out/bench_video"), metadata={"help": "folder for bench_video.json"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})
    workers: int = field(default=1, metadata={"help": "frames scored at once (each worker loads the model)"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})


@functools.lru_cache(maxsize=1)
def _loaded(method: str, checkpoint: Path, video: Optional[Path]):
    """``(model, video)``, loaded once per process (a worker scores many frames)."""
    from recon.methods import load_method
    from recon.video_set import read_trained_video

    rec = load_method(method, "video").load(checkpoint)
    return rec, read_trained_video(rec.info, video, all_cameras=True)


def bench_video_frame(cmd: BenchVideoConfig, f: int, held_out: list[int]) -> dict:
    """One frame's row: the method's mesh and the baselines against the GT scan, and the
    held-out renders' scores. Runs in a worker."""
    from recon.extract import ExtractConfig
    from recon.io import read_mesh
    from recon.pipeline import field_to_mesh
    from recon.post import PostConfig

    from .image_scores import image_scores
    from .metrics import EvalConfig, evaluate_meshes

    rec, video = _loaded(cmd.method, cmd.checkpoint, cmd.video)
    train_views = list(rec.info.get("video_views", range(len(video.cameras))))
    post = PostConfig(keep_largest=True)
    gt = read_mesh(video.root / "scans" / f"{video.number(f)}.ply")
    verts = video.vertices(f)
    lo, hi = verts.min(0) - 0.15, verts.max(0) + 0.15
    meshes, seconds = {}, {}
    t0 = time.perf_counter()
    result = field_to_mesh(rec.field(video, f), ExtractConfig(resolution=cmd.resolution, progress=False,
                                                              far_voxels=cmd.far_voxels), post, colors=False)
    meshes["method"] = result.mesh
    seconds["method"] = time.perf_counter() - t0
    hulls = ((f"visual hull ({len(train_views)} views)", train_views),
             (f"visual hull ({len(video.cameras)} views)", list(range(len(video.cameras))))) if cmd.baselines else ()
    if cmd.baselines:
        meshes["naked body"] = naked_body_mesh(verts)
    resolution = int(np.ceil((hi - lo).max() / cmd.hull_voxel_m)) + 1
    for name, views in hulls:
        t0 = time.perf_counter()
        hull = VisualHullField([video.cameras[v] for v in views], [video.mask(f, v) for v in views],
                               Bounds(tuple(lo), tuple(hi)))
        meshes[name] = field_to_mesh(hull, ExtractConfig(resolution=resolution, progress=False), post,
                                     colors=False).mesh
        seconds[name] = time.perf_counter() - t0
    row = {"frame": f, "meshes": {}}
    for name, mesh in meshes.items():
        m = evaluate_meshes(mesh, gt, EvalConfig())
        row["meshes"][name] = {"chamfer_cm": m.chamfer_cm, "p2s_cm": m.p2s_cm, "normal": m.normal,
                               "fscore": {str(t): v for t, v in m.fscore.items()}, "seconds": seconds.get(name)}
    row["meshes"]["method"]["evaluations"] = result.record["extraction"]["evaluations"]
    row["meshes"]["method"]["far_evaluation_fraction"] = result.record["extraction"].get("far_evaluation_fraction")
    row["held_out_views"] = []
    for v in held_out if cmd.renders else ():
        r = rec.render(video, f, v, samples=cmd.samples)
        truth = video.image(f, v) * video.mask(f, v)[..., None]
        row["held_out_views"].append({"view": v, **image_scores(r["rgb"], truth, r["box"])})
    return row


def run_bench_video(cmd: BenchVideoConfig) -> int:
    from recon.io import check_output_files, prepare_output_folder, write_json

    from .metrics import DEFINITION_VERSION

    if not cmd.hull_voxel_m > 0:
        raise InputError(f"hull_voxel_m: expected a positive spacing in metres, got {cmd.hull_voxel_m}")
    if not (isinstance(cmd.far_voxels, (int, float)) and cmd.far_voxels > 0):
        raise InputError(f"far_voxels: expected a positive number of voxels, got {cmd.far_voxels!r}")
    [json_path] = check_output_files(cmd.output_dir, ["bench_video.json"], force=cmd.force)
    if not isinstance(cmd.workers, int) or cmd.workers < 1:
        raise InputError(f"workers: expected at least 1, got {cmd.workers!r}")
    cmd.executor.validate()
    rec, video = _loaded(cmd.method, cmd.checkpoint, cmd.video)
    root = video.root
    train_views = list(rec.info.get("video_views", range(len(video.cameras))))
    held_out = [v for v in range(len(video.cameras)) if v not in train_views]
    if cmd.views:
        bad = [v for v in cmd.views if not 0 <= v < len(video.cameras) or v in train_views]
        if bad:
            raise InputError(f"views: expected held-out cameras of the clip (not {train_views}, which the model "
                             f"trained on; 0..{len(video.cameras) - 1}), got {bad}")
        held_out = list(cmd.views)
    frames = list(cmd.frames) or video.frames
    for f in frames:
        gt_path = root / "scans" / f"{video.number(f)}.ply"
        if not gt_path.is_file():
            raise InputError(f"scan {gt_path}: no GT scan for frame {f} (expected a clip from recon synth video)")
    rows: list = []
    run_jobs(bench_video_frame, [(cmd, f, held_out) for f in frames], workers=cmd.workers, executor=cmd.executor,
             memory_gb=2.0, on_result=lambda row: (rows.append(row), print(
                 f"frame {row['frame']}: " + ", ".join(f"{k} {v['chamfer_cm']:.2f} cm" for k, v in row["meshes"].items()),
                 flush=True)))
    rows.sort(key=lambda r: frames.index(r["frame"]))  # the frames' order, whatever order they finished in
    names = list(rows[0]["meshes"])
    summary = {name: {"chamfer_cm": statistics.mean(r["meshes"][name]["chamfer_cm"] for r in rows),
                      "p2s_cm": statistics.mean(r["meshes"][name]["p2s_cm"] for r in rows)} for name in names}
    psnr = [v["psnr_image"] for r in rows for v in r["held_out_views"]]
    record = {"benchmark": "recon bench video", "metrics_definition": DEFINITION_VERSION,
              "checkpoint": str(cmd.checkpoint),
              "model": {"config": getattr(getattr(rec.model, "cfg", None), "name", None), "step": rec.info.get("step"),
                        "train_seconds": rec.info.get("train_seconds")},
              "video": str(root), "train_views": train_views,
              "held_out_views": held_out if cmd.renders else [], "hull_voxel_m": cmd.hull_voxel_m,
              "resolution": cmd.resolution,
              "summary": {**summary, "held_out_psnr": statistics.mean(psnr) if psnr else None}, "rows": rows}
    prepare_output_folder(cmd.output_dir)
    write_json(record, json_path, force=cmd.force)
    for name in names:
        print(f"{name}: Chamfer {summary[name]['chamfer_cm']:.2f} cm, P2S {summary[name]['p2s_cm']:.2f} cm")
    if psnr:
        print(f"held-out cameras: PSNR {statistics.mean(psnr):.2f} dB")
    print(f"wrote {json_path}")
    return 0
