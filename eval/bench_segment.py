"""``recon bench segment``: how well each automatic segmenter finds the person.

Every view of a held-out single-image set is segmented by each of ``--segmenters``
(as ``recon digitize --segmenter`` segments an image without a mask:
:func:`pifu.digitize.segmenter_of`) and its mask compared with the view's exact mask:
mask IoU per view and per segmenter (mean, median, minimum, the share of views at or
above ``--iou-target``), and the seconds per image. Run it on the clean and on the
photo-like views (``recon synth single-image --photo``) to see where each one holds.
Writes ``bench_segment.json``.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

__all__ = ["BenchSegmentConfig", "run_bench_segment"]


@dataclass
class BenchSegmentConfig:
    views: Path = field(default=Path("data/pifu/heldout_photo"),
                        metadata={"help": "held-out single-image set (scans never trained on)"})
    segmenters: tuple[str, ...] = field(default=("auto", "learned", "grabcut"),
                                        metadata={"help": "segmenters to compare (recon digitize --segmenter)"})
    segmenter_weights: Optional[Path] = field(
        default=None, metadata={"help": "the learned segmenter's model.safetensors (default: the shipped one)"})
    image_resolution: int = field(default=512, metadata={"help": "which rendered size to segment (rgb_<R>.png)"})
    scans: int = field(default=20, metadata={"help": "held-out scans to use (first N by name)"})
    views_per_scan: int = field(default=4, metadata={"help": "views per scan (first N, in yaw order)"})
    iou_target: float = field(default=0.95, metadata={"help": "report the share of views whose IoU reaches this"})
    output_dir: Path = field(default=Path("out/bench_segment"), metadata={"help": "folder for bench_segment.json"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


def run_bench_segment(cmd: BenchSegmentConfig) -> int:
    from pifu.digitize import segmenter_of
    from pifu.segmenter import mask_iou
    from recon.errors import InputError
    from recon.image import read_image, read_mask
    from recon.io import check_output_files, prepare_output_folder, write_json

    from .bench_digitize import heldout_images

    [json_path] = check_output_files(cmd.output_dir, ["bench_segment.json"], force=cmd.force)
    if not cmd.segmenters:
        raise InputError("segmenters: expected at least one of auto, learned, grabcut")
    if not 0 < cmd.iou_target <= 1:
        raise InputError(f"iou_target: expected a fraction in (0, 1], got {cmd.iou_target}")
    segment = {name: segmenter_of(name, cmd.segmenter_weights if name != "grabcut" else None)
               for name in dict.fromkeys(cmd.segmenters)}  # refuses an unknown name before any work
    items = heldout_images(cmd.views, cmd.image_resolution, cmd.scans, cmd.views_per_scan)
    rows = []
    for it in items:
        rgb, _ = read_image(it["image"])
        gt = read_mask(it["mask"], rgb.shape[:2])
        row = {"scan": it["scan"], "view": it["view"], "pose": it["pose"]}
        for name, fn in segment.items():
            t0 = time.perf_counter()
            seg = fn(rgb)
            row[name] = {"iou": mask_iou(seg.mask, gt), "seconds": time.perf_counter() - t0,
                         "made_by": seg.source, "reliable": seg.confidence().startswith("likely reliable")}
        rows.append(row)

    def summary(name: str) -> dict:
        ious = [r[name]["iou"] for r in rows]
        trusted = [r[name]["iou"] for r in rows if r[name]["reliable"]]
        return {"mask_iou": {"mean": statistics.mean(ious), "median": statistics.median(ious), "min": min(ious)},
                "at_target": sum(i >= cmd.iou_target for i in ious) / len(ious),
                "seconds_per_image": statistics.median(r[name]["seconds"] for r in rows),
                "made_by": {s: sum(r[name]["made_by"] == s for r in rows) for s in sorted({r[name]["made_by"]
                                                                                          for r in rows})},
                # the note's "likely reliable": how often it is said, and how right it is then
                "called_reliable": len(trusted) / len(rows),
                "mask_iou_when_called_reliable": statistics.mean(trusted) if trusted else None}

    record = {"benchmark": "recon bench segment", "views": str(cmd.views), "image_resolution": cmd.image_resolution,
              "iou_target": cmd.iou_target, "images": len(rows),
              "summary": {name: summary(name) for name in segment}, "rows": rows}
    prepare_output_folder(cmd.output_dir)
    write_json(record, json_path, force=cmd.force)
    for name, s in record["summary"].items():
        print(f"{name}: mask IoU {s['mask_iou']['mean']:.3f} mean, {s['mask_iou']['median']:.3f} median, "
              f"{s['mask_iou']['min']:.3f} min; {100 * s['at_target']:.0f} % of {len(rows)} views at >= "
              f"{cmd.iou_target:g}; {s['seconds_per_image']:.2f} s per image")
    print(f"wrote {json_path}")
    return 0
