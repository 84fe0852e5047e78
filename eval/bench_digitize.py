"""``recon bench digitize``: accuracy and speed of single-image digitization.

Digitizes held-out synthetic views (a single-image set whose scans were never
trained on) through the public ``pifu`` API with each view's GT mask and camera,
so every mesh comes out in its scan's world frame, and scores it against the GT
scan with :mod:`eval.metrics` (Chamfer, P2S, Normal, F-score, IoU). Reports the
seconds per image (adaptive extraction; dense on the first few images for the
ratio) and writes ``bench_digitize.json`` and a Chamfer-vs-seconds chart.
"""

from __future__ import annotations

import platform
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError

__all__ = ["BenchDigitizeConfig", "run_bench_digitize", "heldout_images"]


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
    dense_images: int = field(default=2, metadata={"help": "also extract the first N images densely (slow) for the ratio"})
    device: str = field(default="cpu", metadata={"help": "cpu or cuda"})
    keep_meshes: bool = field(default=False, metadata={"help": "write each mesh to OUTPUT_DIR/meshes"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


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
    rec = pifu.load_reconstructor(cmd.checkpoint, cmd.device)
    eval_cfg = EvalConfig()
    gts: dict = {}
    rows, margin, fill = [], None, None
    from tqdm import tqdm

    for k, it in enumerate(tqdm(items, desc="digitizing", unit="image")):
        cam = load_camera(it["camera"])
        modes = [False] + ([True] if k < cmd.dense_images else [])
        for dense in modes:
            mesh, record = rec.digitize(it["image"], it["mask"], cam,
                                        extract=ExtractConfig(resolution=cmd.resolution, dense=dense), colors=False,
                                        level=cmd.level, depth_margin_m=cmd.depth_margin_m,
                                        silhouette_fill=cmd.silhouette_fill)
            if it["scan"] not in gts:
                gts[it["scan"]] = read_mesh(it["gt"])
            m = evaluate_meshes(mesh, gts[it["scan"]], eval_cfg)
            if cmd.keep_meshes and not dense:
                (out / "meshes").mkdir(exist_ok=True)
                write_mesh(mesh, out / "meshes" / f"{it['scan']}_{it['view']}.ply", force=cmd.force)
            margin, fill = record["depth_margin_m"], record["silhouette_fill"]  # one setting for every image
            rows.append({
                "scan": it["scan"], "view": it["view"], "pose": it["pose"], "mode": "dense" if dense else "adaptive",
                "seconds": record["seconds"]["total"], "seconds_by_stage": record["seconds"],
                "evaluations": record["extraction"]["evaluations"],
                "chamfer_cm": m.chamfer_cm, "p2s_cm": m.p2s_cm, "normal": m.normal,
                "normal_angle_deg": m.normal_angle_deg, "iou": m.iou,
                "fscore": {str(t): v for t, v in m.fscore.items()},
                "watertight": record["watertight"], "faces": record["faces"],
                "facing_error_deg": _facing_error_deg(record, cam),
                "fill": record["fill"],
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
        "image_resolution": cmd.image_resolution,
        "machine": {"cpu": platform.processor() or platform.machine(), "device": cmd.device},
        "summary": summary,
        "rows": rows,
    }
    write_json(record, json_path, force=cmd.force)
    _chart(rows, chart_path)
    s = summary
    print(
        f"{s['images']} images of {s['scans']} held-out scans: Chamfer {s['chamfer_cm']['mean']:.2f} cm "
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
