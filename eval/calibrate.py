"""``recon calibrate``: choose a model's inference settings on validation views.

An under-trained occupancy network hedges (its occupancy stays above 0.5 over a
slab thicker than the body), so the 0.5 level is not where its surfaces are best.
This digitizes validation views (never the benchmark's held-out scans) with every
combination of the candidate settings — level, depth-carving margin (``inf``: no
carving), silhouette fill (0: no fill) and fill floor (:mod:`pifu.digitize`) — scores
Chamfer against the GT scans, and reports the best combination; with
``--output-model`` it writes a copy of the model whose
:class:`~pifu.config.InferenceConfig` is that combination, which ``recon digitize``
then uses by default, and whose info records the calibration.

The floor guards against sloppy mattes, which exact validation masks are not: score
its candidates on exact and grown masks (``--mask-offset-px``) with the other
settings fixed, then calibrate those on the exact masks with the chosen floor.
"""

from __future__ import annotations

import functools
import statistics
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Literal, Optional

from recon.errors import InputError
from recon.parallel import ExecutorConfig, run_jobs

__all__ = ["CalibrateConfig", "run_calibrate", "calibrate_view"]


@dataclass
class CalibrateConfig:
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
        metadata={"help": "candidate occupancies a masked ray must exceed to be filled, each tried with every fill"},
    )
    mask_offset_px: int = field(
        default=0,
        metadata={"help": "grow (> 0) or shrink (< 0) every validation mask by this many pixels (a disk): a sloppy "
                          "matte, to choose the fill floor on"},
    )
    normal_source: Literal["predicted", "gt"] = field(
        default="predicted",
        metadata={"help": "for a model that reads normal maps: the normal net's, or the scan's true normals (to "
                          "calibrate the upper bound as it is benched: recon bench digitize --normal-source gt)"},
    )
    view_step: int = field(default=4, metadata={"help": "use every N-th view of each scan (yaw order)"})
    image_resolution: int = field(default=256, metadata={"help": "which rendered size to feed"})
    resolution: int = field(default=128, metadata={"help": "extraction resolution"})
    output: Path = field(default=Path("out/calibrate.json"), metadata={"help": "JSON record", "aliases": ("-o",)})
    output_model: Optional[Path] = field(default=None, metadata={"help": "write the calibrated model here"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})
    workers: int = field(default=1, metadata={"help": "validation views scored at once (each worker loads the model)"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})


def run_calibrate(cmd: CalibrateConfig) -> int:
    import pifu
    from pifu.config import InferenceConfig
    from recon.io import check_output_path, write_json
    from recon.single_image_set import list_views

    from .metrics import DEFINITION_VERSION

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
    if not isinstance(cmd.workers, int) or cmd.workers < 1:
        raise InputError(f"workers: expected at least 1, got {cmd.workers!r}")
    cmd.executor.validate()
    # JSON has no inf: "no carving" is recorded as null, as the model file carries it; so is "no fill"
    margins = [None if m == float("inf") else float(m) for m in cmd.depth_margins_m]
    # a floor only means something with a fill: "no fill" is tried once
    fills = [(None, 0.0) if f == 0 else (float(f), float(floor))
             for f in dict.fromkeys(cmd.silhouette_fills) for floor in (cmd.silhouette_fill_floors if f else (0.0,))]
    settings = [InferenceConfig(level, margin, fill, floor)
                for fill, floor in fills for margin in margins for level in cmd.levels]
    for setting in settings:
        setting.validate()
    views = list_views(cmd.views, cmd.image_resolution, cmd.scans, exact=True, view_step=cmd.view_step)
    rec = _model(cmd.checkpoint)  # refuses a bad checkpoint before any work
    if rec.model.depth_head is None and any(m is not None for m in margins):
        raise InputError(f"depth_margins_m {list(cmd.depth_margins_m)}: this model predicts no depth maps to carve "
                         f"with (expected inf only)")
    # one job per view, every setting in it: a worker loads the model once for all of them
    results = sorted(run_jobs(calibrate_view, [(cmd, k, v, settings) for k, v in enumerate(views)],
                              workers=cmd.workers, executor=cmd.executor, memory_gb=2.0))
    rows = []
    for j, setting in enumerate(settings):
        ch = [chamfers[j] for _, chamfers in results]  # in view order, whatever order the jobs finished in
        rows.append({**asdict(setting), "chamfer_cm_mean": statistics.mean(ch), "chamfer_cm": ch})
        print(f"{_describe(setting)}: Chamfer {statistics.mean(ch):.3f} cm over {len(ch)} views")
    best = min(rows, key=lambda row: row["chamfer_cm_mean"])
    keys = [f.name for f in fields(InferenceConfig)]
    chosen = InferenceConfig(**{k: best[k] for k in keys})
    calibration = {"scans": list(cmd.scans), "views": len(views), "normal_source": cmd.normal_source, "resolution": cmd.resolution,
                   "image_resolution": cmd.image_resolution, "mask_offset_px": cmd.mask_offset_px,
                   "chamfer_cm": [{**{k: r[k] for k in keys}, "mean": r["chamfer_cm_mean"]} for r in rows]}
    record = {"metrics_definition": DEFINITION_VERSION, "checkpoint": str(cmd.checkpoint or pifu.SHIPPED_CHECKPOINT),
              **{k: v for k, v in calibration.items() if k != "chamfer_cm"}, "rows": rows, "best": asdict(chosen)}
    write_json(record, cmd.output, force=cmd.force)
    print(f"best {_describe(chosen)} (Chamfer {best['chamfer_cm_mean']:.3f} cm); wrote {cmd.output}")
    if cmd.output_model is not None:
        rec.save(cmd.output_model, inference=chosen, info={**rec.info, "calibration": calibration})
        print(f"wrote {cmd.output_model} with {_describe(chosen)}")
    return 0


@functools.lru_cache(maxsize=2)
def _model(checkpoint: Optional[Path]):
    """The model, loaded once per process (a worker scores many views); a body-guided one
    digitizes with the body fitted to each view (one fit per view, kept across settings)."""
    import pifu

    rec = pifu.load(checkpoint)
    if getattr(rec.model.cfg, "body_features", False):
        from pifu import guided

        rec = guided.load(checkpoint)
    return rec


def calibrate_view(cmd: CalibrateConfig, k: int, view, settings: list) -> tuple[int, list[float]]:
    """Digitize validation view ``view`` (the ``k``-th) with every setting and score each
    against its scan: ``(k, Chamfer in cm per setting)``. Runs in a worker."""
    from recon.extract import ExtractConfig
    from recon.image import read_image, read_mask
    from recon.io import read_mesh

    from .bench_digitize import offset_mask
    from .metrics import EvalConfig, evaluate_meshes

    rec = _model(cmd.checkpoint)
    mask = view.mask
    if cmd.mask_offset_px:
        mask = offset_mask(read_mask(view.mask, read_image(view.image)[0].shape[:2]), cmd.mask_offset_px)
    gt = read_mesh(view.gt)
    extract, metrics = ExtractConfig(resolution=cmd.resolution, progress=False), EvalConfig(normal=False, iou=False,
                                                                                            samples=20_000)
    chamfers = []
    normal_maps = None
    if cmd.normal_source == "gt":
        from .bench_digitize import true_normals

        normal_maps = true_normals(str(view.gt))
    for setting in settings:
        result = rec.digitize(view.image, mask, view.load_camera(), extract=extract, colors=False,
                              normal_maps=normal_maps, **_overrides(setting))
        chamfers.append(evaluate_meshes(result.mesh, gt, metrics).chamfer_cm)
    return k, chamfers


def _overrides(s) -> dict:
    """Digitize overrides that ask for exactly ``s`` (inf / 0: no carving / no fill)."""
    return {"level": s.level, "depth_margin_m": float("inf") if s.depth_margin_m is None else s.depth_margin_m,
            "silhouette_fill": 0.0 if s.silhouette_fill is None else s.silhouette_fill,
            "silhouette_fill_floor": s.silhouette_fill_floor}


def _describe(s) -> str:
    return (f"level {s.level:g}" + ("" if s.depth_margin_m is None else f", depth margin {s.depth_margin_m:g} m")
            + ("" if s.silhouette_fill is None else f", silhouette fill {s.silhouette_fill:g}")
            + ("" if not s.silhouette_fill_floor else f" (floor {s.silhouette_fill_floor:g})"))
