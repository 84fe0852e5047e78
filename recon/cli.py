"""The ``recon`` command line: one verb per job, each a dataclass with ``main()``.

This is the one module that knows every package; it only parses and dispatches.
Heavy imports happen inside ``main()`` so that ``recon --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Sequence

from .cliargs import add_dataclass_arguments, dataclass_from_args, describe
from .errors import InputError, ReconError
from .extract import ExtractConfig
from .post import PostConfig

# The CLI is the one module that knows every package (see DESIGN.md); only light
# config dataclasses are imported here, the work itself is imported inside main().
from eval.bench_eval import BenchEvalConfig  # noqa: E402
from eval.datasets import SingleImageSetConfig  # noqa: E402
from eval.metrics import EvalConfig  # noqa: E402
from eval.synth import ScanSetConfig  # noqa: E402
from eval.video import VideoConfig  # noqa: E402
from eval.bench_digitize import BenchDigitizeConfig  # noqa: E402
from eval.calibrate_level import LevelConfig  # noqa: E402
from pifu.train_config import TrainConfig as PifuTrainConfig  # noqa: E402

__all__ = ["main", "ExtractCommand"]


@dataclass
class ExtractCommand:
    """Extract a mesh from a field (built-in shape or mesh file) and write it."""

    field_spec: str = field(
        metadata={
            "help": "the field: sphere, box, torus, capsules (a 1.8 m stick figure) or mesh:PATH",
            "flag": "--field",
            "metavar": "FIELD",
        }
    )
    output: Path = field(metadata={"help": "output mesh (.obj, .ply or .glb)", "aliases": ("-o",)})
    extract: ExtractConfig = field(default_factory=ExtractConfig, metadata={"group": "extraction"})
    post: PostConfig = field(default_factory=PostConfig, metadata={"group": "post-processing"})
    bounds: Optional[tuple[float, float, float, float, float, float]] = field(
        default=None,
        metadata={"help": "override the field's box: XMIN YMIN ZMIN XMAX YMAX ZMAX in metres", "metavar": "M"},
    )
    stats: Optional[Path] = field(default=None, metadata={"help": "write a JSON record of the run here"})
    force: bool = field(default=False, metadata={"help": "overwrite existing output files"})

    def main(self) -> int:
        from .field import Bounds, field_from_spec
        from .io import check_output_path, write_json, write_mesh
        from .post import postprocess

        # Check every output before any heavy work, so a typo costs nothing.
        check_output_path(self.output, force=self.force)
        if self.stats is not None:
            check_output_path(self.stats, force=self.force, suffixes=(".json",))
        bounds = None
        if self.bounds is not None:
            bounds = Bounds(tuple(self.bounds[:3]), tuple(self.bounds[3:]))
        fld = field_from_spec(self.field_spec, bounds)
        from .extract import Extractor

        result = Extractor(self.extract).extract(fld)
        mesh, report = postprocess(result.mesh, self.post)
        watertight = bool(mesh.is_watertight)
        write_mesh(mesh, self.output, force=self.force)
        s = result.stats
        print(
            f"wrote {self.output}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
            f"watertight={watertight}; {s.mode} {s.resolution}: {s.evaluations} evaluations "
            f"({100 * s.evaluated_fraction:.2f}% of dense), {s.seconds:.2f} s"
        )
        if self.stats is not None:
            record = {
                **s.to_dict(),
                "vertices": len(mesh.vertices),
                "faces": len(mesh.faces),
                "watertight": watertight,
                "extraction_vertices": s.vertices,
                "extraction_faces": s.faces,
                "field": fld.describe(),
                "post": report.to_dict(),
                "output": str(self.output),
            }
            write_json(record, self.stats, force=self.force)
        return 0


@dataclass
class BenchExtractCommand:
    """Benchmark adaptive vs dense extraction on a posed anny body (JSON + PNG chart)."""

    output_dir: Path = field(
        default=Path("out/bench_extract"), metadata={"help": "folder for bench_extract.json and the chart"}
    )
    resolutions: tuple[int, ...] = field(default=(128, 256, 512), metadata={"help": "grid resolutions to run"})
    dense_max: int = field(
        default=512, metadata={"help": "run the dense reference only up to this resolution (it is slow)"}
    )
    coarse_resolution: int = field(default=32, metadata={"help": "adaptive: blocks along the longest axis"})
    pose: str = field(default="a-pose", metadata={"help": "body pose preset"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def main(self) -> int:
        from eval.bench_extract import run_bench_extract

        return run_bench_extract(self)


@dataclass
class BenchRenderCommand:
    """Benchmark the CPU renderer: milliseconds per view of an anny body (JSON)."""

    output: Path = field(default=Path("out/bench_render.json"), metadata={"help": "JSON record", "aliases": ("-o",)})
    resolutions: tuple[int, ...] = field(default=(512, 1024), metadata={"help": "image sizes"})
    repeats: int = field(default=15, metadata={"help": "timed renders per setting (the median is reported)"})
    force: bool = field(default=False, metadata={"help": "overwrite the output"})

    def main(self) -> int:
        from eval.bench_render import run_bench_render

        return run_bench_render(self)


@dataclass
class SynthSingleImageCommand:
    """Render a single-image (PIFu-style) set from scan folders: RGB, mask, normals, depth, cameras."""

    scans: Path = field(
        metadata={"help": "folder of scan folders (each with scan.ply, as `recon synth scans` writes)", "positional": True}
    )
    output: Path = field(metadata={"help": "output folder (created if its parent exists; resumable)", "aliases": ("-o",)})
    config: SingleImageSetConfig = field(default_factory=SingleImageSetConfig, metadata={"group": "views"})
    limit: Optional[int] = field(default=None, metadata={"help": "render only the first N scans"})

    def main(self) -> int:
        from eval.datasets import write_single_image_set

        if not self.scans.is_dir():
            raise InputError(f"scans folder {self.scans} does not exist")
        dirs = sorted(d for d in self.scans.iterdir() if d.is_dir() and not d.name.startswith("."))
        if self.limit is not None:
            dirs = dirs[: self.limit]
        if not dirs:
            raise InputError(f"scans folder {self.scans}: expected scan folders inside, found none")
        counts = write_single_image_set(dirs, self.output, self.config)
        print(
            f"{self.output}: {counts['scans']} scans x {counts['views_per_scan']} views; "
            f"{counts['views_written']} written, {counts['views_skipped']} already complete"
        )
        return 0


@dataclass
class EvalCommand:
    """Evaluate a reconstruction (or a folder of them) against ground truth: Chamfer, P2S, Normal, F-score, IoU."""

    prediction: Path = field(metadata={"help": "predicted mesh, or a folder of them", "positional": True})
    gt: Path = field(metadata={"help": "GT mesh, or a folder of them (matched by file stem)", "positional": True})
    json: Optional[Path] = field(default=None, metadata={"help": "one pair: write the JSON record here"})
    heatmap: tuple[Path, ...] = field(
        default=(), metadata={"help": "one pair: heatmap outputs (.ply/.glb/.obj mesh and/or .png picture)"}
    )
    output_dir: Optional[Path] = field(default=None, metadata={"help": "folders: write metrics.md/.csv/.json here"})
    heatmap_dir: Optional[Path] = field(default=None, metadata={"help": "folders: write <stem> heatmaps here"})
    metrics: EvalConfig = field(default_factory=EvalConfig, metadata={"group": "metrics"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def main(self) -> int:
        from eval.metrics import evaluate_files, evaluate_folders, summary

        if self.prediction.is_dir() != self.gt.is_dir():
            raise InputError(
                f"expected two mesh files or two folders, got {self.prediction} "
                f"({'folder' if self.prediction.is_dir() else 'file'}) and {self.gt} "
                f"({'folder' if self.gt.is_dir() else 'file'})"
            )
        if self.prediction.is_dir():
            rows = evaluate_folders(
                self.prediction, self.gt, self.metrics,
                output_dir=self.output_dir, heatmap_dir=self.heatmap_dir, force=self.force,
            )  # fmt: skip
            print(f"evaluated {len(rows)} pairs" + (f"; tables in {self.output_dir}" if self.output_dir else ""))
            return 0
        result = evaluate_files(
            self.prediction, self.gt, self.metrics,
            json_path=self.json, heatmap=list(self.heatmap) or None, force=self.force,
        )  # fmt: skip
        print(summary(result))
        return 0


@dataclass
class BenchEvalCommand(BenchEvalConfig):
    """Benchmark the evaluator against a PIFuHD/ICON-style trimesh evaluator (JSON + PNG chart)."""

    def main(self) -> int:
        from eval.bench_eval import run_bench_eval

        return run_bench_eval(self)


@dataclass
class SynthScansCommand(ScanSetConfig):
    """Generate synthetic clothed-human scans (scan.ply + meta.json per folder), resumable."""

    output: Path = field(default=Path("out/scans"), metadata={"help": "output folder", "aliases": ("-o",)})

    def main(self) -> int:
        from eval.synth import write_scan_set

        counts = write_scan_set(self.output, self)
        print(f"{self.output}: {counts['written']} scans written, {counts['skipped']} already complete")
        return 0


@dataclass
class SynthVideoCommand(VideoConfig):
    """Generate a synthetic multi-view video of a clothed subject in the ZJU-MoCap layout, resumable."""

    output: Path = field(default=Path("out/video"), metadata={"help": "output folder", "aliases": ("-o",)})
    force: bool = field(default=False, metadata={"help": "rewrite annots.npy of a finished video"})

    def main(self) -> int:
        from eval.video import write_video_set

        counts = write_video_set(self.output, self, force=self.force)
        print(
            f"{self.output}: {counts['frames']} frames x {counts['views']} views "
            f"(train {counts['train_views']}, held out {counts['test_views']}); {counts['rendered']} frames rendered"
        )
        return 0


SYNTH_VERBS: dict[str, type] = {
    "scans": SynthScansCommand,
    "single-image": SynthSingleImageCommand,
    "video": SynthVideoCommand,
}


@dataclass
class BenchSynthCommand:
    """Benchmark synthetic data generation: scans and 512² single-image views (JSON)."""

    output: Path = field(default=Path("out/bench_synth.json"), metadata={"help": "JSON record", "aliases": ("-o",)})
    work_dir: Path = field(default=Path("out/bench_synth"), metadata={"help": "scratch folder (replaced)"})
    count: int = field(default=10, metadata={"help": "scans to generate and render"})
    views: int = field(default=36, metadata={"help": "yaw views per scan"})
    resolution: int = field(default=512, metadata={"help": "image size"})
    workers: int = field(default=2, metadata={"help": "worker processes"})
    tiny: bool = field(default=False, metadata={"help": "coarse garments (not the default quality)"})
    seed: int = field(default=0, metadata={"help": "seed of scan 0"})
    force: bool = field(default=False, metadata={"help": "overwrite the output and scratch folder"})

    def main(self) -> int:
        from eval.bench_synth import run_bench_synth

        return run_bench_synth(self)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def _default_post() -> PostConfig:
    return PostConfig(keep_largest=True)


@dataclass
class DigitizeCommand:
    """Digitize a person from one image (or a folder of images) into a watertight mesh (PIFu)."""

    image: Path = field(metadata={"help": "RGB/RGBA image, or a folder of images", "positional": True})
    output: Path = field(metadata={"help": "output mesh (.ply/.obj/.glb), or a folder for a folder of images", "aliases": ("-o",)})
    mask: Optional[Path] = field(
        default=None,
        metadata={"help": "subject mask (white = person), or a folder of masks named like the images; "
                          "default: the alpha channel, else GrabCut"},
    )
    segmentation_seed: Literal["background", "box"] = field(
        default="background",
        metadata={"help": "without a mask or alpha: what seeds GrabCut; background: a model of the background fitted "
                          "to the image (a smooth backdrop, else the colours of the image's border); box: a centred box "
                          "only (GrabCut as before; it takes in blobs of a gradient backdrop)"},
    )
    camera: Optional[Path] = field(
        default=None,
        metadata={"help": "camera JSON (as recon synth writes): the mesh comes out in its world frame; or a folder "
                          "of <image stem>.json; default: the image's own orthographic frame"},
    )
    checkpoint: Optional[Path] = field(
        default=None, metadata={"help": "model.safetensors from recon train pifu (default: the shipped small model)"}
    )
    resolution: int = field(default=256, metadata={"help": "extraction grid resolution along the view cube"})
    dense: bool = field(default=False, metadata={"help": "evaluate the dense grid instead of adaptively"})
    level: Optional[float] = field(
        default=None,
        metadata={"help": "occupancy level of the surface (default: the checkpoint's calibrated level, else 0.5)"},
    )
    depth_margin_m: Optional[float] = field(
        default=None,
        metadata={"help": "carve away occupancy more than this (m) in front of or behind the model's predicted depth "
                          "maps (default: the checkpoint's calibrated margin, else none; inf: none)"},
    )
    silhouette_fill: Optional[float] = field(
        default=None,
        metadata={"help": "fill rays through the mask that never reach the level: their surface goes where the "
                          "occupancy is at least this fraction of the ray's maximum (default: the checkpoint's "
                          "calibrated fraction, else none; 0: none)"},
    )
    silhouette_fill_floor: Optional[float] = field(
        default=None,
        metadata={"help": "do not fill a masked ray whose occupancy never exceeds this: the mask is taken to be wrong "
                          "there (a sloppy matte; default: the checkpoint's floor, else 0)"},
    )
    mirror_average: Optional[bool] = field(
        default=None,
        metadata={"help": "average the field with that of the image's left-right mirror (twice the network's work, "
                          "about 1.5x the time; default: the checkpoint's setting, else off)"},
    )
    colors: bool = field(default=True, metadata={"help": "vertex colours sampled from the image (front projection)"})
    subject_size_m: float = field(
        default=1.7, metadata={"help": "without a camera: the larger side of the subject's mask box in metres"}
    )
    subject_depth_m: Optional[float] = field(
        default=None, metadata={"help": "with a camera: camera depth of the subject's centre (default: width/scale)"}
    )
    device: str = field(default="auto", metadata={"help": "auto, cpu or cuda"})
    post: PostConfig = field(default_factory=_default_post, metadata={"group": "post-processing"})
    stats: Optional[Path] = field(default=None, metadata={"help": "write a JSON record of the run here"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def main(self) -> int:
        from pifu import load_reconstructor
        from recon.camera import load_camera
        from recon.io import check_output_path, prepare_output_folder, write_json, write_mesh

        from .extract import ExtractConfig

        if not self.image.exists():
            raise InputError(f"image {self.image}: no such file or folder")
        jobs = []  # (image, mask, camera file, output)
        if self.image.is_dir():
            images = sorted(p for p in self.image.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not images:
                raise InputError(f"image folder {self.image}: no images inside (expected {', '.join(IMAGE_SUFFIXES)})")
            for name, path in (("mask", self.mask), ("camera", self.camera)):
                if path is not None and not path.is_dir():
                    raise InputError(f"--{name} {path}: expected a folder when IMAGE is a folder")
            out_dir = prepare_output_folder(self.output)
            for img in images:
                mask = None
                if self.mask is not None:
                    found = sorted(p for p in self.mask.iterdir() if p.stem == img.stem)
                    if not found:
                        raise InputError(f"mask folder {self.mask}: no mask for {img.name} (expected {img.stem}.<ext>)")
                    mask = found[0]
                cam = None
                if self.camera is not None:
                    cam = self.camera / f"{img.stem}.json"
                    if not cam.is_file():
                        raise InputError(f"camera folder {self.camera}: no {cam.name} for {img.name}")
                jobs.append((img, mask, cam, check_output_path(out_dir / f"{img.stem}.ply", force=self.force)))
        else:
            jobs.append((self.image, self.mask, self.camera, check_output_path(self.output, force=self.force)))
        if self.stats is not None:
            check_output_path(self.stats, force=self.force, suffixes=(".json",))
        device = ("cuda" if _cuda() else "cpu") if self.device == "auto" else self.device
        rec = load_reconstructor(self.checkpoint, device)
        records = []
        for img, mask, cam, out in jobs:
            camera = load_camera(cam) if cam is not None else None
            mesh, record = rec.digitize(
                img, mask, camera, extract=ExtractConfig(resolution=self.resolution, dense=self.dense),
                post=self.post, colors=self.colors, subject_depth_m=self.subject_depth_m,
                subject_size_m=self.subject_size_m, level=self.level, depth_margin_m=self.depth_margin_m,
                silhouette_fill=self.silhouette_fill, silhouette_fill_floor=self.silhouette_fill_floor,
                segmentation_seed=self.segmentation_seed, mirror_average=self.mirror_average,
            )
            write_mesh(mesh, out, force=self.force)
            record["output"] = str(out)
            records.append(record)
            for note in record["notes"]:
                print(f"note: {note}", file=sys.stderr)
            print(
                f"wrote {out}: {record['vertices']} vertices, {record['faces']} faces, "
                f"watertight={record['watertight']}; {record['seconds']['total']:.2f} s"
            )
        if self.stats is not None:
            write_json(records[0] if len(records) == 1 else {"images": records}, self.stats, force=self.force)
        return 0


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


@dataclass
class TrainPifuCommand(PifuTrainConfig):
    """Train a PIFu model on a single-image set (one process; under torchrun: DDP)."""


@dataclass
class BenchDigitizeCommand(BenchDigitizeConfig):
    """Benchmark single-image digitization on held-out synthetic views: Chamfer/P2S/Normal and seconds (JSON + chart)."""

    def main(self) -> int:
        from eval.bench_digitize import run_bench_digitize

        return run_bench_digitize(self)


@dataclass
class BenchLevelCommand(LevelConfig):
    """Choose a PIFu model's extraction level on validation views (Chamfer per level; JSON, calibrated model)."""

    def main(self) -> int:
        from eval.calibrate_level import run_calibrate_level

        return run_calibrate_level(self)


VERBS: dict[str, type] = {"extract": ExtractCommand, "eval": EvalCommand, "digitize": DigitizeCommand}
TRAIN_VERBS: dict[str, type] = {"pifu": TrainPifuCommand}
BENCH_VERBS: dict[str, type] = {
    "extract": BenchExtractCommand,
    "render": BenchRenderCommand,
    "eval": BenchEvalCommand,
    "synth": BenchSynthCommand,
    "digitize": BenchDigitizeCommand,
    "level": BenchLevelCommand,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="recon",
        description="Reconstruct clothed people as 3D meshes through implicit fields.",
    )
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for name, cls in VERBS.items():
        p = sub.add_parser(name, help=describe(cls), description=describe(cls))
        add_dataclass_arguments(p, cls)
        p.set_defaults(command_cls=cls)
    groups = {
        "synth": ("Generate synthetic ground truth: scans, single-image sets, multi-view videos.", SYNTH_VERBS),
        "train": ("Train a method's model.", TRAIN_VERBS),
        "bench": ("Benchmarks that print figures and write JSON (+ a chart).", BENCH_VERBS),
    }
    for group, (help_text, verbs) in groups.items():
        gp = sub.add_parser(group, help=help_text, description=help_text)
        gsub = gp.add_subparsers(dest=f"{group}_verb", metavar=group.upper(), required=True)
        for name, cls in verbs.items():
            p = gsub.add_parser(name, help=describe(cls), description=describe(cls))
            add_dataclass_arguments(p, cls)
            p.set_defaults(command_cls=cls)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        command = dataclass_from_args(ns.command_cls, ns)
        return int(command.main() or 0)
    except ReconError as exc:
        print(f"recon: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("recon: interrupted; no partial output was left behind", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
