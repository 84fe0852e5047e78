"""``recon bench level``: choose a PIFu model's extraction level on validation views.

An under-trained occupancy network hedges (its occupancy stays above 0.5 over a
slab thicker than the body), so the 0.5 level is not where its surfaces are best.
This digitizes validation views (never the benchmark's held-out scans) at each
candidate level, scores Chamfer against the GT scans, and reports the best level;
with ``--output-model`` it writes a copy of the model whose metadata carries that
level as ``extraction_level``, which ``recon digitize`` then uses by default.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError

__all__ = ["LevelConfig", "run_calibrate_level"]


@dataclass
class LevelConfig:
    views: Path = field(metadata={"help": "single-image set holding the validation scans", "positional": True})
    scans: tuple[str, ...] = field(default=("scan_00078", "scan_00079"), metadata={"help": "validation scan folders"})
    checkpoint: Optional[Path] = field(default=None, metadata={"help": "model.safetensors (default: the shipped one)"})
    levels: tuple[float, ...] = field(default=(0.5, 0.6, 0.7, 0.8, 0.85, 0.9), metadata={"help": "candidate levels"})
    view_step: int = field(default=4, metadata={"help": "use every N-th view of each scan (yaw order)"})
    image_resolution: int = field(default=256, metadata={"help": "which rendered size to feed"})
    resolution: int = field(default=128, metadata={"help": "extraction resolution"})
    output: Path = field(default=Path("out/calibrate_level.json"), metadata={"help": "JSON record", "aliases": ("-o",)})
    output_model: Optional[Path] = field(default=None, metadata={"help": "write the calibrated model here"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


def run_calibrate_level(cmd: LevelConfig) -> int:
    import pifu
    from pifu.checkpoint import read_model_info, save_model
    from recon.camera import load_camera
    from recon.extract import ExtractConfig
    from recon.io import check_output_path, read_mesh, write_json

    from .metrics import DEFINITION_VERSION, EvalConfig, evaluate_meshes

    check_output_path(cmd.output, force=cmd.force, suffixes=(".json",))
    if cmd.output_model is not None:
        check_output_path(cmd.output_model, force=cmd.force, suffixes=(".safetensors",))
    if any(not 0 < lv < 1 for lv in cmd.levels):
        raise InputError(f"levels: expected occupancy levels in (0, 1), got {list(cmd.levels)}")
    items = []
    for scan in cmd.scans:
        folder = Path(cmd.views) / scan
        if not (folder / "scan.ply").is_file():
            raise InputError(f"scan {folder}: no scan.ply (expected a scan folder of a single-image set)")
        views = sorted(v for v in (folder / "views").glob("y*") if (v / "view.json").is_file())[:: cmd.view_step]
        items += [(folder, v) for v in views]
    if not items:
        raise InputError(f"views {cmd.views}: no finished views in {list(cmd.scans)}")
    rec = pifu.load_reconstructor(cmd.checkpoint)
    r = cmd.image_resolution
    gts = {folder: read_mesh(folder / "scan.ply") for folder, _ in items}
    rows = []
    for level in cmd.levels:
        ch = []
        for folder, v in items:
            mesh, _ = rec.digitize(v / f"rgb_{r}.png", v / f"mask_{r}.png", load_camera(v / f"camera_{r}.json"),
                                   extract=ExtractConfig(resolution=cmd.resolution), colors=False, level=level)
            ch.append(evaluate_meshes(mesh, gts[folder], EvalConfig(normal=False, iou=False, samples=20_000)).chamfer_cm)
        rows.append({"level": level, "chamfer_cm_mean": statistics.mean(ch), "chamfer_cm": ch})
        print(f"level {level:g}: Chamfer {statistics.mean(ch):.3f} cm over {len(ch)} views")
    best = min(rows, key=lambda row: row["chamfer_cm_mean"])
    record = {"metrics_definition": DEFINITION_VERSION, "checkpoint": str(cmd.checkpoint or pifu.SHIPPED_CHECKPOINT),
              "scans": list(cmd.scans), "views": len(items), "resolution": cmd.resolution, "rows": rows,
              "best_level": best["level"]}
    write_json(record, cmd.output, force=cmd.force)
    print(f"best level {best['level']:g} (Chamfer {best['chamfer_cm_mean']:.3f} cm); wrote {cmd.output}")
    if cmd.output_model is not None:
        cfg, info = read_model_info(cmd.checkpoint or pifu.SHIPPED_CHECKPOINT)
        info = {**info, "extraction_level": best["level"],
                "extraction_level_calibration": {"scans": list(cmd.scans), "views": len(items),
                                                 "chamfer_cm_by_level": {str(r_["level"]): r_["chamfer_cm_mean"] for r_ in rows}}}
        save_model(cmd.output_model, rec.model, cfg, info)
        print(f"wrote {cmd.output_model} with extraction_level {best['level']:g}")
    return 0
