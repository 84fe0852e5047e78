"""``recon bench digitize``: accuracy and speed of single-image digitization.

Digitizes held-out synthetic views (a single-image set whose scans were never
trained on) through the public ``pifu`` API with each view's GT mask and camera,
so every mesh comes out in its scan's world frame, and scores it against the GT
scan with :mod:`eval.metrics` (Chamfer, P2S, Normal, F-score, IoU). The mask can be
GrabCut's instead of the GT one (seeded by a model of the background, or by a box),
and grown or shrunk by a number of pixels: how a sloppy matte moves the figures
(docs/PIFU.md "Stage 8" and "Stage 9"). Reports the
seconds per image (adaptive extraction; dense on the first few images for the
ratio) and writes ``bench_digitize.json`` and a Chamfer-vs-seconds chart.
"""

from __future__ import annotations

import platform
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from recon.errors import InputError

#: ``--mask-source`` choices: the GT mask, the fallback of recon digitize, the box-seeded GrabCut
MASK_SOURCES = ("gt", "grabcut", "grabcut-box")

__all__ = ["BenchDigitizeConfig", "run_bench_digitize", "heldout_images", "offset_mask", "bench_mask"]


@dataclass
class BenchDigitizeConfig:
    views: Path = field(
        default=Path("data/pifu/heldout_views"),
        metadata={"help": "held-out single-image set (recon synth single-image of scans never trained on)"},
    )
    checkpoint: Optional[Path] = field(default=None, metadata={"help": "model.safetensors (default: the shipped one)"})
    output_dir: Path = field(default=Path("out/bench_digitize"), metadata={"help": "folder for the JSON, chart and meshes"})
    resolution: int = field(default=256, metadata={"help": "extraction resolution"})
    image_resolution: int = field(default=512, metadata={"help": "which rendered size to feed (rgb_<R>.png)"})
    scans: int = field(default=20, metadata={"help": "held-out scans to use (first N)"})
    views_per_scan: int = field(default=4, metadata={"help": "views per scan (first N, in yaw order)"})
    level: Optional[float] = field(
        default=None, metadata={"help": "occupancy level (default: the checkpoint's calibrated level, else 0.5)"}
    )
    depth_margin_m: Optional[float] = field(
        default=None,
        metadata={"help": "depth carving margin in m (default: the checkpoint's calibrated margin, else none; inf: none)"},
    )
    silhouette_fill: Optional[float] = field(
        default=None,
        metadata={"help": "silhouette fill fraction (default: the checkpoint's calibrated fraction, else none; 0: none)"},
    )
    silhouette_fill_floor: Optional[float] = field(
        default=None,
        metadata={"help": "occupancy a masked ray must exceed to be filled (default: the checkpoint's floor, else 0)"},
    )
    mask_source: Literal["gt", "grabcut", "grabcut-box"] = field(
        default="gt",
        metadata={"help": "the subject mask each view is digitized with: the view's GT mask; GrabCut on the image as "
                          "recon digitize seeds it for plain RGB (a model of the background); or GrabCut seeded by "
                          "the centred box only (the fallback before stage 9)"},
    )
    mask_offset_px: int = field(
        default=0,
        metadata={"help": "grow (> 0) or shrink (< 0) that mask by this many pixels of the fed image (a disk), to "
                          "measure a sloppy matte"},
    )
    mirror_average: Optional[bool] = field(
        default=None,
        metadata={"help": "average each view's field with that of its left-right mirror (recon digitize "
                          "--mirror-average; default: the checkpoint's setting, else off)"},
    )
    dense_images: int = field(default=2, metadata={"help": "also extract the first N images densely (slow) for the ratio"})
    device: str = field(default="cpu", metadata={"help": "cpu or cuda"})
    keep_meshes: bool = field(default=False, metadata={"help": "write each mesh to OUTPUT_DIR/meshes"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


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


def bench_mask(item: dict, source: str, offset_px: int):
    """``(mask, iou)``: the (H, W) bool mask a view is digitized with (its GT mask, or
    GrabCut on its image; then offset) and its IoU with the GT mask."""
    import numpy as np

    from pifu.image import grabcut_mask, read_image, read_mask

    rgb, _ = read_image(item["image"])
    gt = read_mask(item["mask"], rgb.shape[:2])
    if source == "gt":
        m = gt
    elif source in ("grabcut", "grabcut-box"):
        m = grabcut_mask(rgb, seed="box" if source == "grabcut-box" else "background")
    else:
        raise InputError(f"mask_source: expected {', '.join(MASK_SOURCES)}, got {source!r}")
    m = offset_mask(m, offset_px)
    union = int((m | gt).sum())
    return m, (float((m & gt).sum()) / union if union else 0.0)


def heldout_images(root: Path, resolution: int, scans: int, views_per_scan: int) -> list[dict]:
    """``[{scan, view, image, mask, camera, gt}]`` of a single-image set."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(
            f"views {root}: no such folder; make one with `recon synth scans --seed 9000 ...` and "
            "`recon synth single-image ...` (see docs/PIFU.md)"
        )
    items = []
    scan_dirs = sorted(p for p in root.iterdir() if p.is_dir() and (p / "scan.ply").is_file())[:scans]
    for sd in scan_dirs:
        views = sorted(v for v in (sd / "views").glob("y*") if (v / "view.json").is_file())[:views_per_scan]
        pose = _pose_name(sd)
        for v in views:
            r = resolution
            files = {"image": v / f"rgb_{r}.png", "mask": v / f"mask_{r}.png", "camera": v / f"camera_{r}.json"}
            missing = [str(p) for p in files.values() if not p.is_file()]
            if missing:
                raise InputError(f"view {v}: missing {missing} (rendered at another --image-resolution?)")
            items.append({"scan": sd.name, "view": v.name, "gt": sd / "scan.ply", "pose": pose, **files})
    if len(scan_dirs) < scans or not items:
        raise InputError(f"views {root}: expected {scans} scans with views, found {len(scan_dirs)}")
    return items


def _pose_name(scan_dir: Path) -> str:
    """The pose of a synthetic scan (its ``meta.json`` spec: a preset's name, or the
    pose kind), or ``"unknown"`` for a scan that does not say."""
    import json

    try:
        pose = json.loads((scan_dir / "meta.json").read_text(encoding="utf-8"))["spec"]["pose"]
        return str(pose.get("name") or pose["kind"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return "unknown"


def _facing_error_deg(record: dict, camera) -> float | None:
    """The angle (degrees) between the facing the model predicted (``record["facing"]``,
    camera axes) and the synthetic subject's true one (it faces
    ``pifu.data.SUBJECT_FACING`` in the world); None for a model without facing."""
    import numpy as np

    from pifu.data import SUBJECT_FACING

    if "facing" not in record:
        return None
    true = np.asarray(camera.R, np.float64) @ np.asarray(SUBJECT_FACING)
    pred = np.asarray(record["facing"]["camera_axes"])
    cos = float(pred @ true / (np.linalg.norm(pred) * np.linalg.norm(true)))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def run_bench_digitize(cmd: BenchDigitizeConfig) -> int:
    import numpy as np

    import pifu
    from recon.camera import load_camera
    from recon.extract import ExtractConfig
    from recon.io import check_output_path, prepare_output_folder, read_mesh, write_json, write_mesh

    from .metrics import DEFINITION_VERSION, EvalConfig, evaluate_meshes

    out = prepare_output_folder(cmd.output_dir)
    json_path = check_output_path(out / "bench_digitize.json", force=cmd.force, suffixes=(".json",))
    chart_path = check_output_path(out / "bench_digitize.png", force=cmd.force, suffixes=(".png",))
    items = heldout_images(cmd.views, cmd.image_resolution, cmd.scans, cmd.views_per_scan)
    if cmd.mask_source not in MASK_SOURCES:
        raise InputError(f"mask_source: expected {', '.join(MASK_SOURCES)}, got {cmd.mask_source!r}")
    rec = pifu.load_reconstructor(cmd.checkpoint, cmd.device)
    eval_cfg = EvalConfig()
    gts: dict = {}
    rows, margin, fill, floor, mirror = [], None, None, None, None
    from tqdm import tqdm

    for k, it in enumerate(tqdm(items, desc="digitizing", unit="image")):
        cam = load_camera(it["camera"])
        plain = cmd.mask_source == "gt" and cmd.mask_offset_px == 0
        t_mask = time.perf_counter()  # GrabCut's seconds are not in the digitize record's: the mask is passed in
        mask, mask_iou = (it["mask"], 1.0) if plain else bench_mask(it, cmd.mask_source, cmd.mask_offset_px)
        t_mask = time.perf_counter() - t_mask
        modes = [False] + ([True] if k < cmd.dense_images else [])
        for dense in modes:
            mesh, record = rec.digitize(it["image"], mask, cam,
                                        extract=ExtractConfig(resolution=cmd.resolution, dense=dense), colors=False,
                                        level=cmd.level, depth_margin_m=cmd.depth_margin_m,
                                        silhouette_fill=cmd.silhouette_fill,
                                        silhouette_fill_floor=cmd.silhouette_fill_floor,
                                        mirror_average=cmd.mirror_average)
            if it["scan"] not in gts:
                gts[it["scan"]] = read_mesh(it["gt"])
            m = evaluate_meshes(mesh, gts[it["scan"]], eval_cfg)
            if cmd.keep_meshes and not dense:
                (out / "meshes").mkdir(exist_ok=True)
                write_mesh(mesh, out / "meshes" / f"{it['scan']}_{it['view']}.ply", force=cmd.force)
            # one setting for every image
            margin, fill, floor = record["depth_margin_m"], record["silhouette_fill"], record["silhouette_fill_floor"]
            mirror = record["mirror_average"]
            rows.append({
                "scan": it["scan"], "view": it["view"], "pose": it["pose"], "mode": "dense" if dense else "adaptive",
                "seconds": record["seconds"]["total"], "seconds_by_stage": record["seconds"],
                "evaluations": record["extraction"]["evaluations"],
                "chamfer_cm": m.chamfer_cm, "p2s_cm": m.p2s_cm, "normal": m.normal,
                "normal_angle_deg": m.normal_angle_deg, "iou": m.iou,
                "fscore": {str(t): v for t, v in m.fscore.items()},
                "watertight": record["watertight"], "faces": record["faces"],
                "facing_error_deg": _facing_error_deg(record, cam),
                "fill": record["fill"], "mask_iou": mask_iou, "mask_seconds": t_mask,
            })
    ada = [r for r in rows if r["mode"] == "adaptive"]
    den = [r for r in rows if r["mode"] == "dense"]

    def stat(rs, key):
        vals = [r[key] for r in rs if r[key] is not None]
        return {"mean": float(np.mean(vals)), "median": float(statistics.median(vals))} if vals else None

    summary = {
        "images": len(ada),
        "scans": len({r["scan"] for r in ada}),
        "chamfer_cm": stat(ada, "chamfer_cm"),
        "p2s_cm": stat(ada, "p2s_cm"),
        "normal": stat(ada, "normal"),
        "iou": stat(ada, "iou"),
        "mask_iou": stat(ada, "mask_iou"),  # of the mask digitized with, against the GT mask
        "seconds_per_image": stat(ada, "seconds"),
        "watertight_fraction": float(np.mean([r["watertight"] for r in ada])),
        "facing_error_deg": stat(ada, "facing_error_deg"),  # None for a model without facing
        # where the error lies: a frontal view hides a stride's depth; random poses are hardest
        "chamfer_cm_by_view": {v: stat([r for r in ada if r["view"] == v], "chamfer_cm")
                               for v in sorted({r["view"] for r in ada})},
        "chamfer_cm_by_pose": {p: {"images": sum(r["pose"] == p for r in ada),
                                   **stat([r for r in ada if r["pose"] == p], "chamfer_cm")}
                               for p in sorted({r["pose"] for r in ada})},
    }
    if den:
        pairs = [(a, d) for d in den for a in ada if (a["scan"], a["view"]) == (d["scan"], d["view"])]
        summary["dense"] = {
            "images": len(den),
            "seconds_per_image": stat(den, "seconds"),
            "chamfer_cm": stat(den, "chamfer_cm"),
            "adaptive_seconds_same_images": statistics.median(a["seconds"] for a, _ in pairs),
            "speedup_median": statistics.median(d["seconds"] / a["seconds"] for a, d in pairs),
            "evaluated_fraction_median": statistics.median(a["evaluations"] / d["evaluations"] for a, d in pairs),
        }
    record = {
        "benchmark": "recon bench digitize",
        "metrics_definition": DEFINITION_VERSION,
        "checkpoint": str(cmd.checkpoint or pifu.SHIPPED_CHECKPOINT),
        "checkpoint_info": rec.info,
        "resolution": cmd.resolution,
        "level": rec.level if cmd.level is None else cmd.level,
        "depth_margin_m": margin,
        "silhouette_fill": fill,
        "silhouette_fill_floor": floor,
        "mirror_average": mirror,
        "mask_source": cmd.mask_source,
        "mask_offset_px": cmd.mask_offset_px,
        "image_resolution": cmd.image_resolution,
        "machine": {"cpu": platform.processor() or platform.machine(), "device": cmd.device},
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
    if den:
        print(f"dense {cmd.resolution}^3: {s['dense']['seconds_per_image']['median']:.1f} s per image, "
              f"{s['dense']['speedup_median']:.1f}x slower than adaptive on the same images")
    print(f"wrote {json_path} and {chart_path}")
    return 0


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
