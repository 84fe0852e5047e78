"""``recon bench level``: choose a PIFu model's extraction level on validation views.

An under-trained occupancy network hedges (its occupancy stays above 0.5 over a
slab thicker than the body), so the 0.5 level is not where its surfaces are best.
This digitizes validation views (never the benchmark's held-out scans) at each
candidate level, scores Chamfer against the GT scans, and reports the best level;
with ``--output-model`` it writes a copy of the model whose metadata carries that
level as ``extraction_level``, which ``recon digitize`` then uses by default.

A model with depth maps can also carve its occupancy to its predicted depth interval
(``pifu.digitize``, depth carving); ``--depth-margins-m`` adds carving margins as
candidates (``inf``: no carving), the pair with the lowest Chamfer wins, and the
calibrated model carries its margin as ``extraction_depth_margin_m``. Likewise
``--silhouette-fills`` adds silhouette fill fractions (``pifu.digitize``; 0: no fill),
carried as ``extraction_silhouette_fill``, and ``--silhouette-fill-floors`` the
occupancy a masked ray must exceed to be filled, carried as
``extraction_silhouette_fill_floor``. The floor guards against sloppy mattes, which
the exact validation masks are not: score its candidates on the exact masks and on
grown ones (``--mask-offset-px``) with the other settings fixed, then calibrate those
on the exact masks with the chosen floor (docs/PIFU.md "Stage 8"). With
``--mirror-average`` every candidate is scored with the field averaged with that of the
image's mirror, and the calibrated model carries ``extraction_mirror_average``.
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
    depth_margins_m: tuple[float, ...] = field(
        default=(float("inf"),),
        metadata={"help": "candidate depth carving margins in m, each tried with every level (inf: no carving; "
                          "only models with depth maps carve)"},
    )
    silhouette_fills: tuple[float, ...] = field(
        default=(0.0,),
        metadata={"help": "candidate silhouette fill fractions, each tried with every level and margin (0: no fill)"},
    )
    silhouette_fill_floors: tuple[float, ...] = field(
        default=(0.0,),
        metadata={"help": "candidate occupancies a masked ray must exceed to be filled, each tried with every fill "
                          "(score them on exact and grown masks, --mask-offset-px: docs/PIFU.md \"Stage 8\")"},
    )
    mask_offset_px: int = field(
        default=0,
        metadata={"help": "grow (> 0) or shrink (< 0) every validation mask by this many pixels (a disk): a sloppy "
                          "matte, to choose the fill floor on"},
    )
    mirror_average: bool = field(
        default=False,
        metadata={"help": "digitize with the mirror average (recon digitize --mirror-average); the calibrated model "
                          "then carries it as extraction_mirror_average"},
    )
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
    if not cmd.levels or any(not 0 < lv < 1 for lv in cmd.levels):
        raise InputError(f"levels: expected occupancy levels in (0, 1), got {list(cmd.levels)}")
    if not cmd.depth_margins_m or any(not m >= 0 for m in cmd.depth_margins_m):
        raise InputError(f"depth_margins_m: expected margins >= 0 m (inf: no carving), got {list(cmd.depth_margins_m)}")
    if not cmd.silhouette_fills or any(not 0 <= f <= 1 for f in cmd.silhouette_fills):
        raise InputError(f"silhouette_fills: expected fractions in [0, 1] (0: no fill), got {list(cmd.silhouette_fills)}")
    if not cmd.silhouette_fill_floors or any(not 0 <= f < 1 for f in cmd.silhouette_fill_floors):
        raise InputError(f"silhouette_fill_floors: expected occupancies in [0, 1), got {list(cmd.silhouette_fill_floors)}")
    # JSON has no inf: "no carving" is recorded as null, as the checkpoint carries it; so is "no fill"
    margins = [None if m == float("inf") else float(m) for m in cmd.depth_margins_m]
    # a floor only means something with a fill: "no fill" is tried once
    fills = [(None, None) if f == 0 else (float(f), float(floor))
             for f in dict.fromkeys(cmd.silhouette_fills) for floor in (cmd.silhouette_fill_floors if f else (0.0,))]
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
    if rec.model.depth_head is None and any(m is not None for m in margins):
        raise InputError(f"depth_margins_m {list(cmd.depth_margins_m)}: this model predicts no depth maps to carve "
                         f"with (expected inf only)")
    r = cmd.image_resolution
    gts = {folder: read_mesh(folder / "scan.ply") for folder, _ in items}
    rows = []
    masks = {}
    if cmd.mask_offset_px:
        from pifu.image import read_image, read_mask

        from .bench_digitize import offset_mask

        for _, v in items:
            shape = read_image(v / f"rgb_{r}.png")[0].shape[:2]
            masks[v] = offset_mask(read_mask(v / f"mask_{r}.png", shape), cmd.mask_offset_px)
    for fill, floor in fills:
        for margin in margins:
            setting = ("no carving" if margin is None else f"margin {margin:g} m") + \
                ("" if fill is None else f", fill {fill:g}") + (f" (floor {floor:g})" if floor else "")
            for level in cmd.levels:
                ch = []
                for folder, v in items:
                    mesh, _ = rec.digitize(v / f"rgb_{r}.png", masks.get(v, v / f"mask_{r}.png"),
                                           load_camera(v / f"camera_{r}.json"),
                                           extract=ExtractConfig(resolution=cmd.resolution), colors=False,
                                           level=level, depth_margin_m=float("inf") if margin is None else margin,
                                           silhouette_fill=0.0 if fill is None else fill,
                                           silhouette_fill_floor=floor or 0.0, mirror_average=cmd.mirror_average)
                    ch.append(evaluate_meshes(mesh, gts[folder],
                                              EvalConfig(normal=False, iou=False, samples=20_000)).chamfer_cm)
                rows.append({"level": level, "depth_margin_m": margin, "silhouette_fill": fill,
                             "silhouette_fill_floor": floor,
                             "chamfer_cm_mean": statistics.mean(ch), "chamfer_cm": ch})
                print(f"level {level:g}, {setting}: Chamfer {statistics.mean(ch):.3f} cm over {len(ch)} views")
    best = min(rows, key=lambda row: row["chamfer_cm_mean"])
    record = {"metrics_definition": DEFINITION_VERSION, "checkpoint": str(cmd.checkpoint or pifu.SHIPPED_CHECKPOINT),
              "scans": list(cmd.scans), "views": len(items), "resolution": cmd.resolution,
              "mask_offset_px": cmd.mask_offset_px, "mirror_average": cmd.mirror_average, "rows": rows,
              "best_level": best["level"], "best_depth_margin_m": best["depth_margin_m"],
              "best_silhouette_fill": best["silhouette_fill"],
              "best_silhouette_fill_floor": best["silhouette_fill_floor"]}
    write_json(record, cmd.output, force=cmd.force)
    what = f"level {best['level']:g}" + ("" if best["depth_margin_m"] is None else f", depth margin {best['depth_margin_m']:g} m") \
        + ("" if best["silhouette_fill"] is None else f", silhouette fill {best['silhouette_fill']:g}") \
        + ("" if not best["silhouette_fill_floor"] else f" (floor {best['silhouette_fill_floor']:g})")
    print(f"best {what} (Chamfer {best['chamfer_cm_mean']:.3f} cm); wrote {cmd.output}")
    if cmd.output_model is not None:
        cfg, info = read_model_info(cmd.checkpoint or pifu.SHIPPED_CHECKPOINT)
        info = {k: v for k, v in info.items() if k not in ("extraction_depth_margin_m", "extraction_silhouette_fill",
                                                            "extraction_silhouette_fill_floor",
                                                            "extraction_mirror_average")}
        info["extraction_level"] = best["level"]
        if best["depth_margin_m"] is not None:
            info["extraction_depth_margin_m"] = best["depth_margin_m"]
        if best["silhouette_fill"] is not None:
            info["extraction_silhouette_fill"] = best["silhouette_fill"]
            if best["silhouette_fill_floor"]:
                info["extraction_silhouette_fill_floor"] = best["silhouette_fill_floor"]
        if cmd.mirror_average:
            info["extraction_mirror_average"] = True
        info["extraction_level_calibration"] = {
            "scans": list(cmd.scans), "views": len(items), "resolution": cmd.resolution,
            "mask_offset_px": cmd.mask_offset_px, "mirror_average": cmd.mirror_average,
            "chamfer_cm": [{"level": r_["level"], "depth_margin_m": r_["depth_margin_m"],
                            "silhouette_fill": r_["silhouette_fill"],
                            "silhouette_fill_floor": r_["silhouette_fill_floor"], "mean": r_["chamfer_cm_mean"]}
                           for r_ in rows],
        }
        save_model(cmd.output_model, rec.model, cfg, info)
        print(f"wrote {cmd.output_model} with {what}")
    return 0
