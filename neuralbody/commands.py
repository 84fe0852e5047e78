"""The ``recon video`` verbs of the method: calibrate a trained model's density level, mesh frames
(``recon video render``, which scores against images, is :mod:`eval.commands`')."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError
from recon.extract import ExtractConfig
from recon.io import check_output_path
from recon.parallel import ExecutorConfig
from recon.post import PostConfig
from recon.video_set import read_trained_video

__all__ = ["VideoCalibrateCommand", "VideoMeshCommand"]


@dataclass
class VideoCalibrateCommand:
    """Choose a Neural Body model's surface level (density or distance) by its meshes' silhouette IoU in the training views."""

    checkpoint: Path = field(metadata={"help": "model.safetensors from recon video train", "positional": True})
    output: Path = field(metadata={"help": "the calibrated model file", "aliases": ("-o",)})
    video: Optional[Path] = field(default=None, metadata={"help": "the video (default: the one it was trained on)"})
    frames: tuple[int, ...] = field(default=(), metadata={"help": "frames to score (default: the first trained one)"})
    levels: tuple[float, ...] = field(
        default=(), metadata={"help": "candidate levels: densities per metre (default 2 5 10 20 50 100) or, for an "
                                      "SDF model, distances in metres (default -0.01 -0.005 0 0.005 0.01)"})
    resolution: int = field(default=96, metadata={"help": "extraction resolution while scoring"})
    force: bool = field(default=False, metadata={"help": "overwrite the output"})

    def main(self) -> int:
        import neuralbody

        check_output_path(self.output, force=self.force, suffixes=(".safetensors",))
        rec = neuralbody.load(self.checkpoint)
        if rec.is_sdf:
            if any(not abs(lv) < rec.band_m for lv in self.levels):
                raise InputError(f"levels: expected signed distances (m) within the band (|level| < {rec.band_m}) "
                                 f"for this SDF model, got {list(self.levels)}")
        elif any(not lv > 0 for lv in self.levels):
            raise InputError(f"levels: expected positive densities, got {list(self.levels)}")
        video = read_trained_video(rec.info, self.video)
        frames = list(self.frames) or video.frames[:1]
        result = rec.calibrate_level(video, frames, levels=self.levels or None, resolution=self.resolution)
        for row in result["rows"]:
            print(f"level {row['level']:g}: silhouette IoU {row['silhouette_iou']:.3f}")
        rec.save(self.output)
        print(f"best level {result['best']['level']:g}; wrote {self.output}")
        return 0


@dataclass
class VideoMeshCommand:
    """Mesh frames of a video with a trained (calibrated) Neural Body model: one watertight mesh per frame."""

    checkpoint: Path = field(metadata={"help": "a calibrated model.safetensors (recon video calibrate)",
                                       "positional": True})
    output: Path = field(metadata={"help": "folder for <frame>.ply", "aliases": ("-o",)})
    video: Optional[Path] = field(default=None, metadata={"help": "the video (default: the one it was trained on)"})
    frames: tuple[int, ...] = field(default=(), metadata={"help": "frames to mesh (default: every trained one)"})
    extract: ExtractConfig = field(default_factory=ExtractConfig, metadata={"group": "extraction"})
    post: PostConfig = field(default_factory=lambda: PostConfig(keep_largest=True), metadata={"group": "post-processing"})
    colors: bool = field(default=True, metadata={"help": "vertex colours, as the training cameras see them"})
    stats: Optional[Path] = field(default=None, metadata={"help": "write the frames' records here (JSON)"})
    workers: int = field(default=1, metadata={"help": "processes (or Ray tasks) meshing frames at once, each "
                                                      "loading the model"})
    executor: ExecutorConfig = field(default_factory=ExecutorConfig, metadata={"group": "execution"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def main(self) -> int:
        import neuralbody
        from recon.io import check_output_files, prepare_output_folder, write_json
        from recon.parallel import run_jobs

        if not isinstance(self.workers, int) or self.workers < 1:
            raise InputError(f"workers: expected at least 1, got {self.workers}")
        rec = neuralbody.load(self.checkpoint)
        video = read_trained_video(rec.info, self.video)
        frames = list(self.frames) or video.frames
        paths = check_output_files(self.output, [f"{f}.ply" for f in frames], force=self.force)
        if self.stats is not None:
            check_output_path(self.stats, force=self.force, suffixes=(".json",))
        prepare_output_folder(self.output)
        records = {}

        def report(record: dict) -> None:
            records[record["frame"]] = record
            print(f"wrote {record['output']}: {record['faces']} faces, watertight={record['watertight']}; "
                  f"{record['seconds']['total']:.1f} s")

        run_jobs(mesh_frame, [(self, f, str(path)) for f, path in zip(frames, paths)], workers=self.workers,
                 executor=self.executor, memory_gb=2.0, on_result=report)
        if self.stats is not None:
            write_json({"frames": [records[f] for f in frames]}, self.stats, force=self.force)
        return 0


@functools.lru_cache(maxsize=2)
def _loaded(checkpoint: Path, video: Optional[Path]):
    """The model and its video, loaded once per process (a worker meshes many frames)."""
    import neuralbody

    rec = neuralbody.load(checkpoint)
    return rec, read_trained_video(rec.info, video)


def mesh_frame(cmd: VideoMeshCommand, frame: int, path: str) -> dict:
    """One frame of ``recon video mesh`` (a job of :func:`recon.parallel.run_jobs`)."""
    from recon.io import write_mesh
    from recon.pipeline import field_to_mesh

    rec, video = _loaded(cmd.checkpoint, cmd.video)
    # --level (the extraction's) overrides the model file's calibrated level
    result = field_to_mesh(rec.field(video, frame, cmd.extract.level), cmd.extract, cmd.post, colors=cmd.colors)
    write_mesh(result.mesh, path, force=cmd.force)
    return {**result.record, "frame": frame, "output": path}
