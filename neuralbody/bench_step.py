"""``recon bench video-step``: what one training step costs, by model config and by
sample region, measured side by side in one run on the same rays.

For each config (``cpu``, ``paper``) and region (``box``: every sample, Neural Body's
own sampling; ``band``; ``band+hull``, see :mod:`neuralbody.region`) it times
``--steps`` full training steps (render, colour loss, backward, Adam) after one
warm-up step per frame (which builds the frame's voxel sites), on the same rays, and records the share of samples the network
evaluated. Figures: the median seconds per step, the speed-up of each region against
``box`` within a config, and of ``cpu`` against ``paper`` within a region. Writes
``bench_video_step.json``.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from recon.errors import InputError

from .region import REGION_KINDS

__all__ = ["BenchVideoStepCommand", "run_bench_video_step"]


@dataclass
class BenchVideoStepCommand:
    """Benchmark the cost of a Neural Body training step by config and sample region, side by side (JSON)."""

    video: Path = field(metadata={"help": "a video (ZJU-MoCap or EasyMocap layout)", "positional": True})
    configs: tuple[str, ...] = field(default=("cpu", "paper"), metadata={"help": "model configs to time"})
    regions: tuple[str, ...] = field(default=REGION_KINDS, metadata={"help": "sample regions to time"})
    frames: tuple[int, ...] = field(default=(0, 1), metadata={"help": "frames whose rays the steps cycle through"})
    views: tuple[int, ...] = field(default=(), metadata={"help": "training cameras (default: splits.json's)"})
    steps: int = field(default=5, metadata={"help": "timed steps per config and region (after one warm-up per frame)"})
    rays_per_step: int = field(default=1024, metadata={"help": "rays per step"})
    samples_per_ray: int = field(default=64, metadata={"help": "samples per ray"})
    edge_px: int = field(default=5, metadata={"help": "leave out pixels within this many of the mask's edge"})
    band_m: float = field(default=0.1, metadata={"help": "the band's reach (m)"})
    hull_dilate_px: int = field(default=3, metadata={"help": "mask growth (px) for the hull"})
    threads: int = field(default=0, metadata={"help": "torch CPU threads (0: torch's default)"})
    output_dir: Path = field(default=Path("out/bench_video_step"), metadata={"help": "folder for the JSON"})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})

    def main(self) -> int:
        return run_bench_video_step(self)


def run_bench_video_step(cmd: BenchVideoStepCommand) -> int:
    from recon.io import check_output_files, prepare_output_folder, write_json
    from recon.video_set import read_video_set

    from .config import named_config
    from .data import RayConfig, VideoRays
    from .model import NeuralBody
    from .region import frame_region
    from .training import render_rays, training_views

    bad = [r for r in cmd.regions if r not in REGION_KINDS]
    if bad or not cmd.regions:
        raise InputError(f"regions: expected some of {list(REGION_KINDS)}, got {list(cmd.regions)}")
    if cmd.steps < 1:
        raise InputError(f"steps: expected at least 1, got {cmd.steps}")
    model_cfgs = [named_config(c) for c in cmd.configs]  # refuses unknown names
    [json_path] = check_output_files(cmd.output_dir, ["bench_video_step.json"], force=cmd.force)
    if cmd.threads:
        torch.set_num_threads(cmd.threads)
    root = Path(cmd.video)
    video = read_video_set(root, list(cmd.frames), list(cmd.views) or training_views(cmd, root))
    rays = VideoRays(video, RayConfig(rays_per_step=cmd.rays_per_step, edge_px=cmd.edge_px), seed=0)
    vertex_count = len(video.vertices(video.frames[0]))
    warm = len(rays)  # one untimed step per frame: each frame's voxel sites and rule books are built once
    batches = [rays.item(i % len(rays), i // len(rays)) for i in range(warm + cmd.steps)]
    rows = []
    for mcfg in model_cfgs:
        for kind in cmd.regions:
            torch.manual_seed(0)
            model = NeuralBody(mcfg, vertex_count, len(video.frames))
            opt = torch.optim.Adam(model.parameters(), lr=5e-4)
            seconds, shares = [], []
            for k, batch in enumerate(batches):
                hull = rays.hull(batch["frame"], cmd.hull_dilate_px) if kind == "band+hull" else None
                t0 = time.perf_counter()
                out_, share = render_rays(model, batch, cmd.samples_per_ray,
                                          lambda verts: frame_region(kind, verts, cmd.band_m, hull), stratified=True)
                loss = torch.mean((out_.rgb - batch["rgb"]) ** 2)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if k >= warm:
                    seconds.append(time.perf_counter() - t0)
                    shares.append(share)
            rows.append({"config": mcfg.name, "region": kind, "seconds_per_step": statistics.median(seconds),
                         "evaluated_share": statistics.mean(shares), "samples_per_step": len(batch["rgb"]) *
                         cmd.samples_per_ray, "parameters": sum(p.numel() for p in model.parameters())})
            r = rows[-1]
            print(f"{r['config']:>5} {r['region']:>9}: {r['seconds_per_step']:.3f} s/step, "
                  f"{100 * r['evaluated_share']:.1f} % of samples evaluated", flush=True)
    by = {(r["config"], r["region"]): r for r in rows}
    for r in rows:
        box = by.get((r["config"], "box"))
        r["speedup_vs_box"] = box["seconds_per_step"] / r["seconds_per_step"] if box else None
        paper = by.get(("paper", r["region"]))
        r["speedup_vs_paper"] = paper["seconds_per_step"] / r["seconds_per_step"] if paper else None
    record = {"benchmark": "recon bench video-step", "video": str(root), "frames": video.frames, "views": video.views,
              "steps": cmd.steps, "rays_per_step": cmd.rays_per_step, "samples_per_ray": cmd.samples_per_ray,
              "edge_px": cmd.edge_px, "band_m": cmd.band_m, "threads": torch.get_num_threads(), "rows": rows}
    prepare_output_folder(cmd.output_dir)
    write_json(record, json_path, force=cmd.force)
    for r in rows:
        extra = [f"{r['speedup_vs_box']:.2f}x vs box" if r["speedup_vs_box"] else "",
                 f"{r['speedup_vs_paper']:.1f}x vs paper" if r["speedup_vs_paper"] and r["config"] != "paper" else ""]
        print(f"{r['config']:>5} {r['region']:>9}: " + ", ".join(e for e in extra if e))
    print(f"wrote {json_path}")
    return 0
