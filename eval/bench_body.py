"""``recon bench fit-body``: how well a body fitted to one image matches the body the
scan was made on.

Per held-out view (a single-image set of scans never trained on), the body-guided
method's fit (:meth:`pifu.guided.digitize.GuidedReconstructor.fit_body`: the view's GT
mask, the normal net's front normals) is compared with the scan's own anny body
(:func:`pifu.body_data.scan_body`), in the scan's world frame:

* ``mpjpe_cm``: mean distance of the main joints (hips, knees, ankles, shoulders,
  elbows, wrists, neck, head: :data:`recon.bodyfit.MAIN_JOINTS`); ``mpjpe_root_cm`` after moving
  the fit's root joint onto the true one (the pose without the placement: orthographic
  depth is a convention, not a measurement);
* ``v2v_cm``: mean distance of corresponding vertices (one topology);
* ``depth_order``: of the left/right pairs of knees, ankles, elbows and wrists whose
  true camera depths differ by more than :data:`ORDER_MIN_GAP_M`, the share the fit
  puts in the same front-back order (the question one image leaves open);
* the fit's silhouette IoU with the mask and its seconds.

Rows per view and a summary overall and per pose bucket go to ``bench_fit_body.json``.
"""

from __future__ import annotations

import dataclasses

import platform
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np

from recon.bodyfit import MAIN_JOINTS
from recon.errors import InputError

__all__ = ["BenchFitBodyConfig", "run_bench_fit_body", "MAIN_JOINTS", "ORDER_PAIRS", "ORDER_MIN_GAP_M",
           "body_errors"]

#: Left/right pairs whose front-back order is scored.
ORDER_PAIRS = (("lowerleg01.L", "lowerleg01.R"), ("foot.L", "foot.R"), ("lowerarm01.L", "lowerarm01.R"),
               ("wrist.L", "wrist.R"))
#: A pair counts only when its true depths differ by more than this (m).
ORDER_MIN_GAP_M = 0.05


@dataclass
class BenchFitBodyConfig:
    views: Path = field(default=Path("data/pifu/heldout_views"),
                        metadata={"help": "held-out single-image set (recon synth single-image of scans never trained on)"})
    checkpoint: Optional[Path] = field(
        default=None, metadata={"help": "a body-guided model.safetensors (its normal net and crop; default: the "
                                        "shipped one)"})
    output_dir: Path = field(default=Path("out/bench_fit_body"), metadata={"help": "folder for the JSON"})
    image_resolution: int = field(default=512, metadata={"help": "which rendered size to feed (rgb_<R>.png)"})
    scans: int = field(default=20, metadata={"help": "held-out scans to use (first N)"})
    views_per_scan: int = field(default=4, metadata={"help": "views per scan (first N, in yaw order)"})
    view_step: int = field(default=1, metadata={"help": "take every N-th view of a scan (e.g. 5 of a 20-degree "
                                                         "turntable: 0, 100, 200, 300 degrees)"})
    save_fits: Optional[Path] = field(
        default=None, metadata={"help": "also write each fit's parameters as <scan>/<view>.json here (recon-body-fit/1; "
                                        "recon train body-guided --fitted-bodies reads them)"})
    normals: Literal["predicted", "none"] = field(
        default="predicted", metadata={"help": "fit to the mask and the normal net's front normals, or to the mask alone"})
    estimator: Literal["fit", "fit-without-regressor", "regressor"] = field(
        default="fit", metadata={"help": "fit: optimised from four start yaws and the body regressor's estimate, with "
                                         "its pose prior (as recon digitize); fit-without-regressor: from the yaws "
                                         "alone, no prior; regressor: the regressor's estimate placed on the mask, "
                                         "not optimised"})
    regressor_checkpoint: Optional[Path] = field(
        default=None, metadata={"help": "the body regressor's model.safetensors (default: the shipped one)"})
    prior_weight: Optional[float] = field(
        default=None, metadata={"help": "the fit's pose-prior weight (recon.bodyfit.FitConfig.prior_weight; default: "
                                        "its default; 0: no prior)"})
    device: Literal["auto", "cpu", "cuda"] = field(default="cpu", metadata={"help": "where the normal net runs"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


def _joints(posed, names) -> np.ndarray:
    return np.stack([posed.joint(n) for n in names]).astype(np.float64)


def body_errors(fit_posed, true_posed, R: np.ndarray) -> dict:
    """The errors (module doc) of a fitted :class:`~recon.body.PosedBody` against the
    true one, both in the world frame; ``R`` (3, 3) the camera's world → camera rotation."""
    jf, jt = _joints(fit_posed, MAIN_JOINTS), _joints(true_posed, MAIN_JOINTS)
    root = fit_posed.joint("root") - true_posed.joint("root")
    pairs = {"correct": 0, "scored": 0}
    for a, b in ORDER_PAIRS:
        za_t, zb_t = (true_posed.joint(n) @ R[2] for n in (a, b))
        if abs(za_t - zb_t) <= ORDER_MIN_GAP_M:
            continue
        za_f, zb_f = (fit_posed.joint(n) @ R[2] for n in (a, b))
        pairs["scored"] += 1
        pairs["correct"] += int(np.sign(za_f - zb_f) == np.sign(za_t - zb_t))
    v2v = None
    if fit_posed.vertices.shape == true_posed.vertices.shape:
        v2v = float(np.linalg.norm(fit_posed.vertices - true_posed.vertices, axis=1).mean() * 100)
    return {"mpjpe_cm": float(np.linalg.norm(jf - jt, axis=1).mean() * 100),
            "mpjpe_root_cm": float(np.linalg.norm(jf - root - jt, axis=1).mean() * 100),
            "v2v_cm": v2v, "order_correct": pairs["correct"], "order_scored": pairs["scored"]}


def run_bench_fit_body(cmd: BenchFitBodyConfig) -> int:
    from recon.camera import load_camera
    from recon.image import load_subject
    from recon.io import check_output_files, prepare_output_folder, write_json
    from recon.train import resolve_device

    from pifu import guided
    from pifu.body_data import scan_body

    from .bench_digitize import heldout_images, photo_depth

    if cmd.normals not in ("predicted", "none"):
        raise InputError(f"normals: expected 'predicted' or 'none', got {cmd.normals!r}")
    if cmd.estimator not in ("fit", "fit-without-regressor", "regressor"):
        raise InputError(f"estimator: expected 'fit', 'fit-without-regressor' or 'regressor', got {cmd.estimator!r}")
    (json_path,) = check_output_files(cmd.output_dir, ["bench_fit_body.json"], force=cmd.force)
    items = heldout_images(cmd.views, cmd.image_resolution, cmd.scans, cmd.views_per_scan, cmd.view_step)
    if cmd.save_fits is not None:
        if cmd.save_fits.exists() and not cmd.save_fits.is_dir():
            raise InputError(f"--save-fits {cmd.save_fits}: exists and is not a folder")
        if not (cmd.save_fits.parent.is_dir() or cmd.save_fits.parent == cmd.output_dir):
            raise InputError(f"--save-fits {cmd.save_fits}: its parent {cmd.save_fits.parent} does not exist")
        fit_paths = [cmd.save_fits / it["scan"] / f"{it['view']}.json" for it in items]
        taken = [p for p in fit_paths if p.exists()]
        if taken and not cmd.force:
            raise InputError(f"--save-fits {cmd.save_fits}: {len(taken)} fit(s) exist already, e.g. {taken[0]} "
                             f"(--force overwrites them)")
    rec = guided.load(cmd.checkpoint, resolve_device(cmd.device))
    rec.use_regressor = cmd.estimator != "fit-without-regressor"
    rec.regressor_checkpoint = cmd.regressor_checkpoint
    from recon.bodyfit import FitConfig

    fit_cfg = FitConfig() if cmd.prior_weight is None else FitConfig(prior_weight=cmd.prior_weight)
    if cmd.estimator == "regressor":
        fit_cfg = dataclasses.replace(fit_cfg, start_yaws_deg=(), iterations=0, start_iterations=0,
                                      global_iterations=0)
    fit_cfg.validate()
    rec.fit_config = fit_cfg
    rec.regressor()  # a missing regressor is refused before the first image
    prepare_output_folder(cmd.output_dir)
    rows = []
    from tqdm import tqdm

    for it in tqdm(items, desc="fitting bodies", unit="image"):
        cam = load_camera(it["camera"])
        loaded = load_subject(it["image"], it["mask"])
        prepared = rec.prepare(loaded, cam, subject_depth_m=photo_depth(it))
        fit = rec.fit_body(prepared, use_normals=cmd.normals == "predicted")
        true = scan_body(Path(it["gt"]).parent)
        if cmd.save_fits is not None:
            path = cmd.save_fits / it["scan"] / f"{it['view']}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json({**fit.to_dict(), "image": str(it["image"]), "camera": str(it["camera"])}, path, force=True)
        rows.append({"scan": it["scan"], "view": it["view"], "pose": it["pose"],
                     **body_errors(fit.posed, true, np.asarray(cam.R, np.float64)),
                     "silhouette_iou": float(fit.silhouette_iou), "max_limit_excess_deg": float(fit.max_limit_excess_deg),
                     "seconds": float(fit.seconds), "start": fit.start, "plausible": rec.plausibility(fit) is None})

    def stat(rs, key):
        vals = [r[key] for r in rs if r[key] is not None]
        if not vals:
            return None
        sem = float(np.std(vals, ddof=1) / np.sqrt(len(vals))) if len(vals) > 1 else None
        return {"mean": float(np.mean(vals)), "median": float(statistics.median(vals)), "sem": sem}

    def summary_of(rs):
        scored = sum(r["order_scored"] for r in rs)
        return {"images": len(rs), "mpjpe_cm": stat(rs, "mpjpe_cm"), "mpjpe_root_cm": stat(rs, "mpjpe_root_cm"),
                "v2v_cm": stat(rs, "v2v_cm"), "silhouette_iou": stat(rs, "silhouette_iou"),
                "seconds_per_image": stat(rs, "seconds"),
                "depth_order_correct": (sum(r["order_correct"] for r in rs) / scored) if scored else None,
                "depth_order_pairs": scored, "plausible_fraction": float(np.mean([r["plausible"] for r in rs]))}

    record = {"benchmark": "recon bench fit-body", "checkpoint": str(cmd.checkpoint or guided.SHIPPED_CHECKPOINT),
              "normals": cmd.normals, "image_resolution": cmd.image_resolution, "estimator": cmd.estimator,
              "prior_weight": fit_cfg.prior_weight,
              "regressor_checkpoint": None if cmd.estimator == "fit-without-regressor" else
              str(cmd.regressor_checkpoint or "shipped"),
              "min_fit_iou": rec.min_fit_iou, "max_limit_excess_deg": rec.max_limit_excess_deg,
              "machine": {"cpu": platform.processor() or platform.machine(), "device": cmd.device},
              "summary": {**summary_of(rows),
                          "by_pose": {p: summary_of([r for r in rows if r["pose"] == p])
                                      for p in sorted({r["pose"] for r in rows})}},
              "rows": rows}
    write_json(record, json_path, force=cmd.force)
    s = record["summary"]
    order = s["depth_order_correct"]
    print(f"{s['images']} images: MPJPE {s['mpjpe_cm']['mean']:.1f} cm (root-aligned {s['mpjpe_root_cm']['mean']:.1f}), "
          f"v2v {s['v2v_cm']['mean']:.1f} cm, depth order "
          f"{'n/a' if order is None else f'{100 * order:.0f} %'} of {s['depth_order_pairs']} pairs, silhouette IoU "
          f"{s['silhouette_iou']['mean']:.3f}, {s['seconds_per_image']['median']:.1f} s per image (median)")
    print(f"wrote {json_path}")
    return 0
