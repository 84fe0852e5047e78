"""The evaluation verbs of ``recon``: synthetic ground truth, metrics, benchmarks and
calibration, each a dataclass with ``main()`` (work is imported inside ``main``)."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError
from recon.parallel import ExecutorConfig

from .bench_atlas import BenchAtlasConfig
from .bench_stress import BenchStressConfig
from .bench_compare import BenchCompareConfig
from .bench_table import BenchTableConfig
from .bench_body import BenchFitBodyConfig
from .bench_digitize import BenchDigitizeConfig
from .bench_normals import BenchNormalsConfig
from .bench_segment import BenchSegmentConfig
from .bench_eval import BenchEvalConfig
from .bench_video import BenchVideoConfig
from .bench_video_curve import BenchVideoCurveConfig
from .calibrate import CalibrateConfig
from .datasets import SingleImageSetConfig
from .metrics import EvalConfig
from .report import ReportConfig
from .synth import ScanSetConfig
from .video import VideoConfig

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
        from .bench_extract import run_bench_extract

        return run_bench_extract(self)


@dataclass
class BenchExtractRepeatCommand:
    """Repeat one adaptive extraction against the dense one and count the runs that differ (a diagnostic, JSON)."""

    field_spec: str = field(default="torus", metadata={"help": "the field: sphere, box, torus, capsules or mesh:PATH",
                                                       "flag": "--field"})
    resolution: int = field(default=48, metadata={"help": "grid resolution"})
    runs: int = field(default=200, metadata={"help": "adaptive extractions to compare with the dense one"})
    load_workers: int = field(default=2, metadata={"help": "busy processes beside the loop (load exposed the fault)"})
    output_dir: Path = field(default=Path("out/bench_extract_repeat"), metadata={"help": "folder for the JSON"})
    force: bool = field(default=False, metadata={"help": "overwrite an existing record"})

    def main(self) -> int:
        from .bench_extract import run_bench_extract_repeat

        return run_bench_extract_repeat(self)


@dataclass
class BenchRenderCommand:
    """Benchmark the CPU renderer: milliseconds per view of an anny body (JSON)."""

    output: Path = field(default=Path("out/bench_render.json"), metadata={"help": "JSON record", "aliases": ("-o",)})
    resolutions: tuple[int, ...] = field(default=(512, 1024), metadata={"help": "image sizes"})
    repeats: int = field(default=15, metadata={"help": "timed renders per setting (the median is reported)"})
    force: bool = field(default=False, metadata={"help": "overwrite the output"})

    def main(self) -> int:
        from .bench_render import run_bench_render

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
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})

    def main(self) -> int:
        from .datasets import write_single_image_set

        if not self.scans.is_dir():
            raise InputError(f"scans folder {self.scans} does not exist")
        dirs = sorted(d for d in self.scans.iterdir() if d.is_dir() and not d.name.startswith("."))
        if self.limit is not None:
            dirs = dirs[: self.limit]
        if not dirs:
            raise InputError(f"scans folder {self.scans}: expected scan folders inside, found none")
        counts = write_single_image_set(dirs, self.output, self.config, executor=self.executor)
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
        from .metrics import evaluate_files, evaluate_folders, folder_table, match_folders, summary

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
            pairs = rows[:-1]  # the last row is the mean
            print(folder_table(rows, self.metrics), end="")
            failed = [r for r in pairs if r["status"] != "ok"]
            print(f"evaluated {len(pairs) - len(failed)} of {len(pairs)} pairs"
                  + (f"; tables in {self.output_dir}" if self.output_dir else ""))
            _, unmatched = match_folders(self.prediction, self.gt)
            for side, what in (("prediction_only", "predictions without GT"), ("gt_only", "GT without prediction")):
                if unmatched[side]:
                    print(f"unmatched {what}: {', '.join(unmatched[side])}", file=sys.stderr)
            for r in failed:
                print(f"failed: {r['name']}: {r['status'].removeprefix('error: ')}", file=sys.stderr)
            return 1 if failed else 0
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
        from .bench_eval import run_bench_eval

        return run_bench_eval(self)


@dataclass
class SynthScansCommand(ScanSetConfig):
    """Generate synthetic clothed-human scans (scan.ply + meta.json per folder), resumable."""

    output: Path = field(default=Path("out/scans"), metadata={"help": "output folder", "aliases": ("-o",)})
    force: bool = field(default=False, metadata={"help": "redo every scan, also in a folder made with other settings"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})

    def main(self) -> int:
        from .synth import write_scan_set

        counts = write_scan_set(self.output, self, force=self.force, executor=self.executor)
        print(f"{self.output}: {counts['written']} scans written, {counts['skipped']} already complete")
        return 0


@dataclass
class SynthVideoCommand(VideoConfig):
    """Generate a synthetic multi-view video of a clothed subject in the ZJU-MoCap layout, resumable."""

    output: Path = field(default=Path("out/video"), metadata={"help": "output folder", "aliases": ("-o",)})
    force: bool = field(default=False, metadata={"help": "rewrite annots.npy of a finished video"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})

    def main(self) -> int:
        from .video import write_video_set

        counts = write_video_set(self.output, self, force=self.force, executor=self.executor)
        print(
            f"{self.output}: {counts['frames']} frames x {counts['views']} views "
            f"(train {counts['train_views']}, held out {counts['test_views']}); {counts['rendered']} frames rendered"
        )
        return 0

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
    backends: tuple[str, ...] = field(
        default=("local",), metadata={"help": "where to run, one after the other on the same work: local and/or ray"})
    force: bool = field(default=False, metadata={"help": "overwrite the output and scratch folder"})

    def main(self) -> int:
        from .bench_synth import run_bench_synth

        return run_bench_synth(self)

@dataclass
class BenchNormalsCommand(BenchNormalsConfig):
    """Benchmark a front/back normal net on held-out views: mean angular error of each map (JSON)."""

    def main(self) -> int:
        from .bench_normals import run_bench_normals

        return run_bench_normals(self)


@dataclass
class BenchSegmentCommand(BenchSegmentConfig):
    """Benchmark the automatic segmenters on held-out views: mask IoU against the exact masks (JSON)."""

    def main(self) -> int:
        from .bench_segment import run_bench_segment

        return run_bench_segment(self)


@dataclass
class BenchDigitizeCommand(BenchDigitizeConfig):
    """Benchmark single-image digitization on held-out synthetic views: Chamfer/P2S/Normal and seconds (JSON + chart)."""

    def main(self) -> int:
        from .bench_digitize import run_bench_digitize

        return run_bench_digitize(self)


@dataclass
class BenchFitBodyCommand(BenchFitBodyConfig):
    """Benchmark body fitting on held-out views: joint and vertex errors, limb depth order, seconds (JSON)."""

    def main(self) -> int:
        from .bench_body import run_bench_fit_body

        return run_bench_fit_body(self)


@dataclass
class BenchCompareCommand(BenchCompareConfig):
    """Compare two benchmark records view by view: paired differences of each metric (JSON)."""

    def main(self) -> int:
        from .bench_compare import run_bench_compare

        return run_bench_compare(self)


@dataclass
class BenchTableCommand(BenchTableConfig):
    """Several benchmark records as one table (Markdown + JSON) and a Chamfer-vs-seconds chart."""

    def main(self) -> int:
        from .bench_table import run_bench_table

        return run_bench_table(self)


@dataclass
class BenchAtlasCommand(BenchAtlasConfig):
    """Every method and setting on the same held-out views: accuracy against seconds and memory, Pareto fronts."""

    def main(self) -> int:
        from .bench_atlas import run_bench_atlas

        return run_bench_atlas(self)


@dataclass
class BenchStressCommand(BenchStressConfig):
    """How each method degrades (masks, occlusion, framing, camera, pose, clothes, video noise): where each breaks."""

    def main(self) -> int:
        from .bench_stress import run_bench_stress

        return run_bench_stress(self)


@dataclass
class ReportCommand(ReportConfig):
    """One self-contained HTML page of a benchmark or run folder: tables, charts and a 3D mesh viewer."""

    def main(self) -> int:
        from .report import run_report

        return run_report(self)


@dataclass
class CalibrateCommand(CalibrateConfig):
    """Choose a model's inference settings (level, carving, fill) on validation views; writes a calibrated model."""

    def main(self) -> int:
        from .calibrate import run_calibrate

        return run_calibrate(self)


@dataclass
class VideoRenderCommand:
    """Render frames of a video into a camera with a trained video model; PSNR and SSIM against its images."""

    checkpoint: Path = field(metadata={"help": "model.safetensors from recon video train", "positional": True})
    output: Path = field(metadata={"help": "folder for <frame>.png and scores.json", "aliases": ("-o",)})
    view: int = field(default=0, metadata={"help": "the camera index (a held-out one for novel views)"})
    method: str = field(default="neuralbody", metadata={"help": "the video method (recon.methods)"})
    video: Optional[Path] = field(default=None, metadata={"help": "the video (default: the one it was trained on)"})
    frames: tuple[int, ...] = field(default=(), metadata={"help": "frames to render (default: every trained one)"})
    samples: int = field(default=64, metadata={"help": "samples per ray"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def main(self) -> int:
        import cv2
        import numpy as np

        from recon.io import check_output_path, prepare_output_folder, write_json
        from recon.methods import load_method
        from recon.video_set import read_trained_video

        from .image_scores import image_scores

        rec = load_method(self.method, "video").load(self.checkpoint)
        video = read_trained_video(rec.info, self.video, all_cameras=True)
        frames = list(self.frames) or video.frames
        out = prepare_output_folder(self.output)
        paths = [check_output_path(out / f"{f}.png", force=self.force, suffixes=(".png",)) for f in frames]
        scores_path = check_output_path(out / "scores.json", force=self.force, suffixes=(".json",))
        rows = []
        for f, path in zip(frames, paths):
            r = rec.render(video, f, self.view, samples=self.samples)
            img = (np.clip(r["rgb"], 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1]
            tmp = path.with_name(f".{path.name}.tmp.png")
            cv2.imwrite(str(tmp), img)
            tmp.replace(path)
            truth = video.image(f, self.view) * video.mask(f, self.view)[..., None]
            rows.append({"frame": f, "view": self.view, **image_scores(r["rgb"], truth, r["box"])})
            print(f"wrote {path}: PSNR {rows[-1]['psnr_image']:.2f} dB (box {rows[-1]['psnr_box']:.2f} dB), "
                  f"SSIM {rows[-1]['ssim_image']:.3f}")
        write_json({"view": self.view, "held_out": self.view not in rec.info.get("video_views", []), "frames": rows},
                   scores_path, force=self.force)
        return 0


@dataclass
class BenchVideoCommand(BenchVideoConfig):
    """Benchmark a video model's meshes and held-out renderings against GT, with the body and visual-hull baselines (JSON)."""

    def main(self) -> int:
        from .bench_video import run_bench_video

        return run_bench_video(self)


@dataclass
class BenchVideoCurveCommand(BenchVideoCurveConfig):
    """Benchmark a video model's accuracy against its training time, snapshot by snapshot (JSON + PNG chart)."""

    def main(self) -> int:
        from .bench_video_curve import run_bench_video_curve

        return run_bench_video_curve(self)
