"""``recon bench digitize``: accuracy and speed of single-image digitization.

Digitizes held-out synthetic views (a single-image set whose scans were never
trained on) through a method's public API (:mod:`recon.methods`) with each view's GT
mask and camera, so every mesh comes out in its scan's world frame, and scores it
against the GT scan with :mod:`eval.metrics` (Chamfer, P2S, Normal, F-score, IoU).
The mask can be the GrabCut fallback's instead of the GT one, and grown or shrunk by
a number of pixels: how a sloppy matte moves the figures. Reports the seconds per
image (adaptive extraction; dense on the first few images for the ratio) and writes
``bench_digitize.json`` and a Chamfer-vs-seconds chart.
"""

from __future__ import annotations

import functools
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal, Optional

from recon.commands import SurfaceOverrides
from recon.errors import InputError
from recon.parallel import ExecutorConfig, run_jobs
from recon.post import PostConfig, digitize_post

#: ``--mask-source`` choices: the GT mask, or an automatic segmentation of the image,
#: as ``recon digitize --segmenter`` makes it (pifu.digitize.segmenter_of)
MASK_SOURCES = ("gt", "auto", "learned", "grabcut")

__all__ = ["BenchDigitizeConfig", "run_bench_digitize", "heldout_images", "offset_mask", "bench_mask", "true_normals"]


@dataclass
class BenchDigitizeConfig:
    views: Path = field(
        default=Path("data/pifu/heldout_views"),
        metadata={"help": "held-out single-image set (recon synth single-image of scans never trained on)"},
    )
    method: str = field(default="pifu", metadata={"help": "the single-image method (recon.methods)"})
    checkpoint: Optional[Path] = field(default=None, metadata={"help": "model.safetensors (default: the shipped one)"})
    output_dir: Path = field(default=Path("out/bench_digitize"), metadata={"help": "folder for the JSON, chart and meshes"})
    resolution: int = field(default=256, metadata={"help": "extraction resolution"})
    interpolation: Literal["auto", "linear", "logit"] = field(
        default="auto", metadata={"help": "vertex placement on grid edges (recon.extract; auto: logit for occupancy)"})
    image_resolution: int = field(default=512, metadata={"help": "which rendered size to feed (rgb_<R>.png)"})
    scans: int = field(default=20, metadata={"help": "held-out scans to use (first N)"})
    views_per_scan: int = field(default=4, metadata={"help": "views per scan (first N, in yaw order)"})
    view_step: int = field(default=1, metadata={"help": "take every N-th view of a scan (2 of a 90-degree turntable: "
                                                         "front and back)"})
    surface: SurfaceOverrides = field(default_factory=SurfaceOverrides, metadata={"group": "surface"})
    mask_source: Literal["gt", "auto", "learned", "grabcut"] = field(
        default="gt",
        metadata={"help": "the subject mask each view is digitized with: the view's GT mask, or an automatic "
                          "segmentation of the image as recon digitize --segmenter makes it (auto: its default)"},
    )
    segmenter_weights: Optional[Path] = field(
        default=None, metadata={"help": "with --mask-source auto or learned: the learned segmenter's "
                                        "model.safetensors (default: the shipped one)"})
    normal_source: Literal["predicted", "gt"] = field(
        default="predicted",
        metadata={"help": "for a model that reads normal maps: the normal net's (as recon digitize gives them) or "
                          "the scan's true normals along each pixel's ray (the upper bound of PIFuHD's Table 1)"},
    )
    body_source: Literal["fit", "gt", "alone"] = field(
        default="fit",
        metadata={"help": "for --method body-guided: the body fitted to each image (as recon digitize fits it), the "
                          "scan's true body (the upper bound), or the fitted body alone scored as the mesh"},
    )
    mask_offset_px: int = field(
        default=0,
        metadata={"help": "grow (> 0) or shrink (< 0) that mask by this many pixels of the fed image (a disk), to "
                          "measure a sloppy matte"},
    )
    dense_images: int = field(default=2, metadata={"help": "also extract the first N images densely (slow) for the ratio"})
    target_error_cm: Optional[float] = field(
        default=None, metadata={"flag": "--target-error", "metavar": "CM",
                                "help": "digitize with recon digitize --target-error CM (the resolution chosen coarse "
                                        "to fine) and check each choice against an extraction at "
                                        "--reference-resolution: how often the mesh is within CM of it"})
    max_resolution: int = field(default=512, metadata={"help": "with --target-error: the finest resolution tried"})
    reference_resolution: int = field(
        default=768, metadata={"help": "with --target-error: the extraction each chosen mesh is checked against"})
    far_voxels: Optional[float] = field(
        default=None, metadata={"help": "also measure each extraction's share of field evaluations farther than this "
                                        "many voxels from its surface (recon.extract; after the timed extraction)"})
    device: Literal["auto", "cpu", "cuda"] = field(
        default="cpu", metadata={"help": "where the network runs (auto: CUDA when torch sees a GPU)"})
    keep_meshes: bool = field(default=False, metadata={"help": "write each mesh to OUTPUT_DIR/meshes"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})
    post: PostConfig = field(default_factory=digitize_post, metadata={"group": "post-processing"})
    workers: int = field(default=1, metadata={"help": "views digitized at once (the per-image seconds are then "
                                                      "shared-machine figures)"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})


def offset_mask(mask, pixels: int):
    """``mask`` (H, W) bool grown (``pixels`` > 0) or shrunk (< 0) by a disk of that
    radius; an empty result is returned as it is (the digitizer refuses it by name)."""
    import cv2
    import numpy as np

    if pixels == 0:
        return mask
    r = abs(int(pixels))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disk = (yy**2 + xx**2 <= r * r).astype(np.uint8)  # cv2's MORPH_ELLIPSE reaches past r at (1, r)
    op = cv2.dilate if pixels > 0 else cv2.erode
    return op(mask.astype(np.uint8), disk, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def bench_mask(item: dict, source: str, offset_px: int, segmenter_weights: Optional[Path] = None):
    """``(mask, iou)``: the (H, W) bool mask a view is digitized with (its GT mask, or
    the learned segmenter's or GrabCut's on its image; then offset) and its IoU with the
    GT mask."""
    from recon.image import read_image, read_mask

    rgb, _ = read_image(item["image"])
    gt = read_mask(item["mask"], rgb.shape[:2])
    if source == "gt":
        m = gt
    elif source in MASK_SOURCES:
        from pifu.digitize import segmenter_of

        m = segmenter_of(source, segmenter_weights)(rgb).mask
    else:
        raise InputError(f"mask_source: expected {', '.join(MASK_SOURCES)}, got {source!r}")
    m = offset_mask(m, offset_px)
    union = int((m | gt).sum())
    return m, (float((m & gt).sum()) / union if union else 0.0)


def heldout_images(root: Path, resolution: int, scans: int, views_per_scan: int, view_step: int = 1) -> list[dict]:
    """``[{scan, view, pose, image, mask, camera, gt}]`` of the first ``scans`` scans of a
    single-image set, the first ``views_per_scan`` of every ``view_step``-th view of each
    (yaw order)."""
    from recon.single_image_set import list_views, pose_name, scan_names

    root = Path(root)
    if not root.is_dir():
        raise InputError(
            f"views {root}: no such folder; make one with `recon synth scans --seed 9000 ...` and "
            "`recon synth single-image ...` (see docs/PIFU.md)"
        )
    names = scan_names(root)[:scans]
    if len(names) < scans:
        raise InputError(f"views {root}: expected {scans} scans with views, found {len(names)}")
    views = list_views(root, resolution, names, exact=True, views_per_scan=views_per_scan, view_step=view_step)
    poses = {n: pose_name(root / n) for n in names}
    return [{"scan": v.scan, "view": v.view, "gt": v.gt, "pose": poses[v.scan], "image": v.image, "mask": v.mask,
             "camera": v.camera} for v in views]


def photo_depth(item: dict) -> float | None:
    """The subject's camera depth recorded for a photo-like view (``view.json``), else None."""
    import json

    view = Path(item["image"]).parent / "view.json"
    photo = json.loads(view.read_text()).get("photo") if view.is_file() else None
    return float(photo["subject_depth_m"]) if photo else None


def run_bench_digitize(cmd: BenchDigitizeConfig) -> int:
    import numpy as np

    from recon.io import check_output_files, prepare_output_folder, write_json
    from recon.methods import load_method

    from .metrics import DEFINITION_VERSION

    json_path, chart_path = check_output_files(cmd.output_dir, ["bench_digitize.json", "bench_digitize.png"],
                                               force=cmd.force)
    items = heldout_images(cmd.views, cmd.image_resolution, cmd.scans, cmd.views_per_scan, cmd.view_step)
    if cmd.mask_source not in MASK_SOURCES:
        raise InputError(f"mask_source: expected {', '.join(MASK_SOURCES)}, got {cmd.mask_source!r}")
    method = load_method(cmd.method, "image")
    if not isinstance(cmd.workers, int) or cmd.workers < 1:
        raise InputError(f"workers: expected at least 1, got {cmd.workers!r}")
    cmd.executor.validate()
    rec = _loaded_model(cmd.method, cmd.checkpoint, cmd.device)  # refuses a bad checkpoint before any work
    prepare_output_folder(cmd.output_dir)
    from tqdm import tqdm

    bar = tqdm(total=len(items), desc="digitizing", unit="image")
    results: list = []
    try:
        run_jobs(bench_item, [(cmd, k, it) for k, it in enumerate(items)], workers=cmd.workers,
                 executor=cmd.executor, memory_gb=2.0, on_result=lambda r: (results.append(r), bar.update(1)))
    finally:
        bar.close()
    results.sort(key=lambda r: r[0])  # the items' order, whatever order they finished in
    rows = [row for _, item_rows, _ in results for row in item_rows]
    inference = results[-1][2] if results else None  # one setting for every image
    ada = [r for r in rows if r["mode"] == "adaptive"]
    den = [r for r in rows if r["mode"] == "dense"]

    def stat(rs, key):
        """Mean, median and the mean's standard error over the images (Table 1's error bars)."""
        vals = [r[key] if not callable(key) else key(r) for r in rs]
        vals = [v for v in vals if v is not None]
        if not vals:
            return None
        sem = float(np.std(vals, ddof=1) / np.sqrt(len(vals))) if len(vals) > 1 else None
        return {"mean": float(np.mean(vals)), "median": float(statistics.median(vals)), "sem": sem}

    summary = {
        "images": len(ada),
        "scans": len({r["scan"] for r in ada}),
        "chamfer_cm": stat(ada, "chamfer_cm"),
        "p2s_cm": stat(ada, "p2s_cm"),
        "normal": stat(ada, "normal"),
        "normal_angle_deg": stat(ada, "normal_angle_deg"),
        "fscore": {t: stat(ada, lambda r, t=t: r["fscore"].get(t)) for t in (ada[0]["fscore"] if ada else {})},
        "iou": stat(ada, "iou"),
        "mask_iou": stat(ada, "mask_iou"),  # of the mask digitized with, against the GT mask
        "seconds_per_image": stat(ada, "seconds"),
        "peak_rss_mb_max": max(r["peak_rss_mb"] for r in ada) if ada else None,
        "watertight_fraction": float(np.mean([r["watertight"] for r in ada])),
        # where the error lies: a frontal view hides a stride's depth; random poses are hardest
        "chamfer_cm_by_view": {v: stat([r for r in ada if r["view"] == v], "chamfer_cm")
                               for v in sorted({r["view"] for r in ada})},
        "chamfer_cm_by_pose": {p: {"images": sum(r["pose"] == p for r in ada),
                                   **stat([r for r in ada if r["pose"] == p], "chamfer_cm")}
                               for p in sorted({r["pose"] for r in ada})},
        # every metric per pose bucket: body guidance is for the poses one image cannot resolve
        "by_pose": {p: {"images": len(rs), "chamfer_cm": stat(rs, "chamfer_cm"), "p2s_cm": stat(rs, "p2s_cm"),
                        "normal": stat(rs, "normal"), "fscore_1cm": stat(rs, lambda r: r["fscore"].get("1.0")),
                        "seconds_per_image": stat(rs, "seconds")}
                    for p in sorted({r["pose"] for r in ada}) for rs in [[r for r in ada if r["pose"] == p]]},
    }
    targets = [r["target_error"] for r in ada if "target_error" in r]
    if targets:
        summary["target_error"] = {
            "target_error_cm": cmd.target_error_cm, "reference_resolution": cmd.reference_resolution,
            "held_fraction": float(np.mean([t["held"] for t in targets])),  # within CM of the reference extraction
            "met_fraction": float(np.mean([t["met"] for t in targets])),  # the ladder stopped below its maximum
            "chosen_resolutions": {str(r): sum(t["chosen_resolution"] == r for t in targets)
                                   for r in sorted({t["chosen_resolution"] for t in targets})},
            "to_reference_cm": stat(targets, "to_reference_cm"),
            "ladder_seconds": stat(targets, "seconds"),
        }
    bodies = [r["body"] for r in ada if "body" in r]
    if bodies:
        summary["body_used_fraction"] = float(np.mean([b["used"] for b in bodies]))
    if den:
        pairs = [(a, d) for d in den for a in ada if (a["scan"], a["view"]) == (d["scan"], d["view"])]
        summary["dense"] = {
            "images": len(den),
            "seconds_per_image": stat(den, "seconds"),
            "chamfer_cm": stat(den, "chamfer_cm"),
            "peak_rss_mb_max": max(r["peak_rss_mb"] for r in den),
            "evaluations_median": statistics.median(d["evaluations"] for d in den),
            "adaptive_evaluations_same_images": statistics.median(a["evaluations"] for a, _ in pairs),
            "adaptive_seconds_same_images": statistics.median(a["seconds"] for a, _ in pairs),
            "speedup_median": statistics.median(d["seconds"] / a["seconds"] for a, d in pairs),
            "evaluated_fraction_median": statistics.median(a["evaluations"] / d["evaluations"] for a, d in pairs),
        }
    record = {
        "benchmark": "recon bench digitize",
        "metrics_definition": DEFINITION_VERSION,
        "views": str(cmd.views),
        "method": cmd.method,
        "checkpoint": str(cmd.checkpoint or method.SHIPPED_CHECKPOINT),
        "checkpoint_info": rec.info,
        "resolution": cmd.resolution,
        **({"target_error_cm": cmd.target_error_cm, "max_resolution": cmd.max_resolution}
           if cmd.target_error_cm else {}),
        "interpolation": cmd.interpolation,
        "post": asdict(cmd.post),
        "inference": inference,
        "mask_source": cmd.mask_source,
        "mask_offset_px": cmd.mask_offset_px,
        **({"body_source": cmd.body_source} if cmd.method == "body-guided" else {}),
        # "none" for a model that reads no normal maps, whatever was asked
        "normal_source": cmd.normal_source if rec.model.cfg.normal_maps else "none",
        "image_resolution": cmd.image_resolution,
        "machine": {"cpu": platform.processor() or platform.machine(), "device": cmd.device},
        "workers": cmd.workers, "backend": cmd.executor.backend,
        "summary": summary,
        "rows": rows,
    }
    write_json(record, json_path, force=cmd.force)
    _chart(rows, chart_path)
    s = summary
    print(
        f"{s['images']} images of {s['scans']} held-out scans ({cmd.mask_source} masks, offset {cmd.mask_offset_px} px, "
        f"mask IoU {s['mask_iou']['mean']:.3f}): Chamfer {s['chamfer_cm']['mean']:.2f} cm "
        f"(median {s['chamfer_cm']['median']:.2f}), P2S {s['p2s_cm']['mean']:.2f} cm, normal {s['normal']['mean']:.4f}; "
        f"{s['seconds_per_image']['median']:.2f} s per image (median, adaptive {cmd.resolution}^3)"
    )
    if "target_error" in s:
        t = s["target_error"]
        print(f"target error {cmd.target_error_cm:g} cm: within it of the {cmd.reference_resolution}^3 extraction in "
              f"{100 * t['held_fraction']:.0f}% of the images; resolutions chosen {t['chosen_resolutions']}; ladder "
              f"{t['ladder_seconds']['median']:.2f} s (median)")
    if den:
        print(f"dense {cmd.resolution}^3: {s['dense']['seconds_per_image']['median']:.1f} s per image, "
              f"{s['dense']['speedup_median']:.1f}x slower than adaptive on the same images")
    print(f"wrote {json_path} and {chart_path}")
    return 0


@functools.lru_cache(maxsize=2)
def _loaded_model(method: str, checkpoint: Optional[Path], device: str):
    """The method's model, loaded once per process (a worker digitizes many views)."""
    from recon.methods import load_method
    from recon.train import resolve_device

    return load_method(method, "image").load(checkpoint, resolve_device(device))


@functools.lru_cache(maxsize=4)
def _gt_mesh(path: str):
    from recon.io import read_mesh

    return read_mesh(path)


def bench_item(cmd: BenchDigitizeConfig, k: int, it: dict) -> tuple[int, list[dict], dict]:
    """Digitize held-out view ``it`` (the ``k``-th item) and score it against its scan:
    ``(k, rows, inference settings)``, one row per extraction mode. Runs in a worker."""
    from recon.camera import load_camera
    from recon.extract import ExtractConfig
    from recon.io import write_mesh

    from .metrics import EvalConfig, evaluate_meshes

    rec = _loaded_model(cmd.method, cmd.checkpoint, cmd.device)
    cam = load_camera(it["camera"])
    depth = photo_depth(it)  # a perspective (photo-like) view: the subject's depth, for weak perspective
    plain = cmd.mask_source == "gt" and cmd.mask_offset_px == 0
    t_mask = time.perf_counter()  # GrabCut's seconds are not in the digitize record's: the mask is passed in
    mask, mask_iou = ((it["mask"], 1.0) if plain
                      else bench_mask(it, cmd.mask_source, cmd.mask_offset_px, cmd.segmenter_weights))
    t_mask = time.perf_counter() - t_mask
    rows, inference = [], None
    normal_maps = true_normals(str(it["gt"])) if cmd.normal_source == "gt" else None
    guided = cmd.method == "body-guided"
    body = {"body": _gt_body(str(it["gt"]))} if guided and cmd.body_source == "gt" else {}
    if guided and cmd.body_source == "alone":
        return k, [_body_alone_row(rec, it, mask, cam, depth, mask_iou)], None
    target = {"target_error_cm": cmd.target_error_cm, "max_resolution": cmd.max_resolution}
    for dense in [False] + ([True] if k < cmd.dense_images else []):
        result = rec.digitize(it["image"], mask, cam,
                              extract=ExtractConfig(resolution=cmd.resolution, dense=dense,
                                                    interpolation=cmd.interpolation, far_voxels=cmd.far_voxels,
                                                    **(target if cmd.target_error_cm and not dense else {})),
                              post=cmd.post, colors=False,
                              subject_depth_m=depth, normal_maps=normal_maps, **body, **cmd.surface.as_kwargs())
        mesh, record = result.mesh, result.record
        m = evaluate_meshes(mesh, _gt_mesh(str(it["gt"])), EvalConfig())
        if cmd.keep_meshes and not dense:
            (Path(cmd.output_dir) / "meshes").mkdir(exist_ok=True)
            write_mesh(mesh, Path(cmd.output_dir) / "meshes" / f"{it['scan']}_{it['view']}.ply", force=cmd.force)
        inference = record["inference"]
        rows.append({
            "scan": it["scan"], "view": it["view"], "pose": it["pose"], "gt": str(it["gt"]),
            "mode": "dense" if dense else "adaptive",
            "seconds": record["seconds"]["total"], "seconds_by_stage": record["seconds"],
            "evaluations": record["extraction"]["evaluations"],
            "far_evaluation_fraction": record["extraction"].get("far_evaluation_fraction"),
            # the process's peak resident memory while extracting (model and image features included)
            "peak_rss_mb": record["extraction"]["peak_rss_bytes"] / 2**20,
            "chamfer_cm": m.chamfer_cm, "p2s_cm": m.p2s_cm, "normal": m.normal,
            "normal_angle_deg": m.normal_angle_deg, "iou": m.iou,
            "fscore": {str(t): v for t, v in m.fscore.items()},
            "watertight": record["watertight"], "faces": record["faces"],
            "fill": record["fill"], "mask_iou": mask_iou, "mask_seconds": t_mask,
            "components_removed": _components_removed(record),
            **({"body": record["body"]} if "body" in record else {}),
            **({"target_error": _target_check(cmd, rec, it, mask, cam, depth, normal_maps, body, mesh, record)}
               if cmd.target_error_cm and not dense else {}),
        })
    return k, rows, inference


def _target_check(cmd: BenchDigitizeConfig, rec, it: dict, mask, cam, depth, normal_maps, body: dict, mesh,
                  record: dict) -> dict:
    """The chosen resolution's record, and its mesh's distance to the same field
    extracted at ``--reference-resolution``: whether the target held."""
    from recon.extract import ExtractConfig
    from recon.target import mesh_change_cm

    ref = rec.digitize(it["image"], mask, cam, extract=ExtractConfig(resolution=cmd.reference_resolution,
                                                                      interpolation=cmd.interpolation),
                       post=cmd.post, colors=False, subject_depth_m=depth, normal_maps=normal_maps, **body,
                       **cmd.surface.as_kwargs())
    change = mesh_change_cm(mesh, ref.mesh)  # both in the world frame (metres)
    chosen = record["target_error"]
    return {**chosen, "to_reference_cm": change, "held": change <= cmd.target_error_cm,
            "reference_resolution": cmd.reference_resolution}


@functools.lru_cache(maxsize=2)
def _gt_body(gt_path: str):
    """``(vertices, faces)`` of the anny body a held-out scan was made on (world frame)."""
    from pifu.body_data import scan_body

    b = scan_body(Path(gt_path).parent)
    return b.vertices, b.faces


def _body_alone_row(rec, it: dict, mask, cam, depth, mask_iou: float) -> dict:
    """A row scoring the body fitted to a view as the reconstruction itself."""
    import trimesh

    from recon.image import load_subject

    from .metrics import EvalConfig, evaluate_meshes

    t0 = time.perf_counter()
    loaded = load_subject(it["image"], mask)
    fit = rec.fit_body(rec.prepare(loaded, cam, subject_depth_m=depth))
    seconds = time.perf_counter() - t0
    from pifu.body_features import main_component

    body = trimesh.Trimesh(*main_component(fit.posed.vertices, fit.posed.faces), process=False)  # skin only
    m = evaluate_meshes(body, _gt_mesh(str(it["gt"])), EvalConfig())
    return {"scan": it["scan"], "view": it["view"], "pose": it["pose"], "mode": "adaptive", "seconds": seconds,
            "seconds_by_stage": {"body_fit": fit.seconds, "total": seconds}, "evaluations": 0, "peak_rss_mb": 0.0,
            "chamfer_cm": m.chamfer_cm, "p2s_cm": m.p2s_cm, "normal": m.normal, "normal_angle_deg": m.normal_angle_deg,
            "iou": m.iou, "fscore": {str(t): v for t, v in m.fscore.items()}, "watertight": bool(body.is_watertight),
            "faces": len(body.faces), "fill": None, "mask_iou": mask_iou, "mask_seconds": 0.0,
            "components_removed": None, "body": {"source": "fitted", "used": True, "silhouette_iou": fit.silhouette_iou}}


def true_normals(gt_path: str):
    """``(frame, size) -> (6, size, size)``: the scan's front and back normals along each
    pixel's ray of the network's crop (:func:`pifu.data.front_back_maps`)."""
    from pifu.data import front_back_maps
    from recon.meshquery import MeshQuery

    query = MeshQuery.from_trimesh(_gt_mesh(gt_path), name=gt_path)
    return lambda frame, size: front_back_maps(query, frame, size)[1]


def _components_removed(record: dict) -> int | None:
    """How many connected components post-processing dropped (None: the step did not run)."""
    for step in record.get("post", {}).get("steps", []):
        if step.get("name") == "remove_small_components":
            return int(step.get("details", {}).get("components_removed", 0))
    return None


def _chart(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=120)
    for mode, marker in (("adaptive", "o"), ("dense", "s")):
        rs = [r for r in rows if r["mode"] == mode]
        if rs:
            ax.scatter([r["seconds"] for r in rs], [r["chamfer_cm"] for r in rs], marker=marker, label=mode, alpha=0.7)
    ax.set_xscale("log")
    ax.set_xlabel("seconds per image")
    ax.set_ylabel("Chamfer (cm)")
    ax.set_title("recon digitize: accuracy vs time")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
