"""``recon bench normals``: the angular error of a front/back normal net on held-out views.

Each view of a held-out single-image set is cropped as the net was trained to see it
(its ``image_size`` and ``margin``, no augmentation), its normals predicted, and
compared with the exact normals of the scan along each pixel's ray
(:func:`pifu.data.front_back_maps`) where the ray meets the scan: the mean angle in
degrees of the front and of the back map, per view and over the set, and the seconds
per image; beside it, in the same run, the error of normals that all face the camera
(front) or away from it (back), as a flat board's would. Photo-like (perspective) views are taken as weak perspective, as
digitization takes them, so their targets are the weak-perspective ones. Writes
``bench_normals.json``.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

__all__ = ["BenchNormalsConfig", "run_bench_normals"]


@dataclass
class BenchNormalsConfig:
    checkpoint: Optional[Path] = field(
        default=None, metadata={"help": "a normal net (recon train normals: model.safetensors; default: the shipped "
                                        "one)"})
    views: Path = field(default=Path("data/pifu/heldout_views"),
                        metadata={"help": "held-out single-image set (scans never trained on)"})
    scans: int = field(default=20, metadata={"help": "held-out scans to use (first N by name)"})
    output_dir: Path = field(default=Path("out/bench_normals"), metadata={"help": "folder for bench_normals.json"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


def run_bench_normals(cmd: BenchNormalsConfig) -> int:
    import torch

    from pifu.data import SingleImageDataset
    from pifu.normals import angular_error_deg
    from pifu.normals_training import load_normal_net
    from recon.errors import InputError
    from recon.io import check_output_files, prepare_output_folder, write_json
    from recon.single_image_set import list_views

    [json_path] = check_output_files(cmd.output_dir, ["bench_normals.json"], force=cmd.force)
    net, info = load_normal_net(cmd.checkpoint)
    size, margin = int(info.get("image_size", 256)), float(info.get("margin", 1.1))
    if cmd.scans < 1:
        raise InputError(f"scans: expected at least 1, got {cmd.scans}")
    names = sorted({v.scan for v in list_views(cmd.views, size)})
    ds = SingleImageDataset(cmd.views, size, margin, None, None, scans=names[:cmd.scans], normal_map_size=size)
    # the baseline: every surface faces the camera (front) or away from it (back), the
    # normals a flat board would have; what a net must beat to have learnt any shape
    facing = torch.zeros(1, 6, size, size)
    facing[:, 2], facing[:, 5] = -1.0, 1.0
    rows = []
    for i, view in enumerate(ds.views):
        item = ds.item(i, 0)
        valid = (item["normals"].unflatten(0, (2, 3)).abs().sum(1) > 0)[None]
        t0 = time.perf_counter()
        with torch.no_grad():
            pred = net(item["image"][None])
        seconds = time.perf_counter() - t0
        err = angular_error_deg(pred, item["normals"][None], valid)[0]
        base = angular_error_deg(facing, item["normals"][None], valid)[0]
        rows.append({"scan": view.scan, "view": view.view, "front_angle_deg": float(err[0]),
                     "back_angle_deg": float(err[1]), "baseline_front_angle_deg": float(base[0]),
                     "baseline_back_angle_deg": float(base[1]), "seconds": seconds})

    def stat(key):
        vals = [r[key] for r in rows]
        return {"mean": statistics.mean(vals), "median": statistics.median(vals)}

    summary = {"images": len(rows), "scans": len({r["scan"] for r in rows}), "front_angle_deg": stat("front_angle_deg"),
               "back_angle_deg": stat("back_angle_deg"), "seconds_per_image": stat("seconds"),
               "baseline_facing_camera": {"front_angle_deg": stat("baseline_front_angle_deg"),
                                          "back_angle_deg": stat("baseline_back_angle_deg")}}
    from pifu.normals_training import SHIPPED_NORMAL_NET

    record = {"benchmark": "recon bench normals", "checkpoint": str(cmd.checkpoint or SHIPPED_NORMAL_NET), "checkpoint_info": info,
              "views": str(cmd.views), "image_size": size, "summary": summary, "rows": rows}
    prepare_output_folder(cmd.output_dir)
    write_json(record, json_path, force=cmd.force)
    print(f"{len(rows)} views of {summary['scans']} held-out scans: front {summary['front_angle_deg']['mean']:.1f}°, "
          f"back {summary['back_angle_deg']['mean']:.1f}° mean angular error (facing the camera: "
          f"{summary['baseline_facing_camera']['front_angle_deg']['mean']:.1f}° / "
          f"{summary['baseline_facing_camera']['back_angle_deg']['mean']:.1f}°); "
          f"{summary['seconds_per_image']['median'] * 1000:.0f} ms per image (median)")
    print(f"wrote {json_path}")
    return 0
