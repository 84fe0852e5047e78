"""``recon bench video-step``: what one training step costs, by model config and by
sample region, measured side by side in one run on the same rays.

For each config (``cpu``, ``paper``) and region (``box``: every sample, Neural Body's
own sampling; ``band``; ``band+hull``, see :mod:`neuralbody.region`) it times
``--steps`` full training steps (render, colour loss, backward, Adam) after one
warm-up step per frame (which builds the frame's voxel sites), on the same rays, and records the share of samples the network
evaluated. Figures: the median seconds per step (and of its forward pass, backward
pass and Adam update), the speed-up of each region against ``box`` within a config,
and of ``cpu`` against ``paper`` within a region. ``--profile N`` then runs N more
steps under ``torch.profiler`` and splits the forward pass into its labelled stages
(region test, sparse CNN, feature lookup, MLPs, compositing). Writes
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
    profile: int = field(default=0, metadata={"help": "then profile this many steps per row: the forward pass by stage"})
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
    if cmd.steps < 1 or cmd.profile < 0:
        raise InputError(f"steps >= 1 and profile >= 0: got {cmd.steps} and {cmd.profile}")
    model_cfgs = [named_config(c) for c in cmd.configs]  # refuses unknown names
    [json_path] = check_output_files(cmd.output_dir, ["bench_video_step.json"], force=cmd.force)
    if cmd.threads:
        torch.set_num_threads(cmd.threads)
    root = Path(cmd.video)
    video = read_video_set(root, list(cmd.frames), list(cmd.views) or training_views(cmd, root))
    rays = VideoRays(video, RayConfig(rays_per_step=cmd.rays_per_step, edge_px=cmd.edge_px), seed=0)
    vertex_count = len(video.vertices(video.frames[0]))
    warm = len(rays)  # one untimed step per frame: each frame's voxel sites and rule books are built once
    batches = [rays.item(i % len(rays), i // len(rays)) for i in range(warm + cmd.steps + cmd.profile)]
    rows = []
    for mcfg in model_cfgs:
        for kind in cmd.regions:
            torch.manual_seed(0)
            model = NeuralBody(mcfg, vertex_count, len(video.frames))
            opt = torch.optim.Adam(model.parameters(), lr=5e-4)

            def step(batch) -> tuple[float, float, float, float]:
                """One training step: (forward, backward, Adam) seconds and the evaluated share."""
                hull = rays.hull(batch["frame"], cmd.hull_dilate_px) if kind == "band+hull" else None
                t0 = time.perf_counter()
                out_, share = render_rays(model, batch, cmd.samples_per_ray,
                                          lambda verts: frame_region(kind, verts, cmd.band_m, hull), stratified=True)
                loss = torch.mean((out_.rgb - batch["rgb"]) ** 2)
                t1 = time.perf_counter()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                t2 = time.perf_counter()
                opt.step()
                return t1 - t0, t2 - t1, time.perf_counter() - t2, share

            timed = [step(b) for b in batches[:warm + cmd.steps]][warm:]
            part = lambda i: statistics.median(t[i] for t in timed)  # noqa: E731
            rows.append({"config": mcfg.name, "region": kind, "seconds_per_step": statistics.median(sum(t[:3]) for t in timed),
                         "forward_s": part(0), "backward_s": part(1), "optimizer_s": part(2),
                         "evaluated_share": statistics.mean(t[3] for t in timed), "samples_per_step":
                         len(batches[0]["rgb"]) * cmd.samples_per_ray,
                         "parameters": sum(p.numel() for p in model.parameters())})
            r = rows[-1]
            if cmd.profile:
                r["forward_stages_s"] = _profile_stages(step, batches[warm + cmd.steps:])
            print(f"{r['config']:>5} {r['region']:>9}: {r['seconds_per_step']:.3f} s/step (forward {r['forward_s']:.3f}, "
                  f"backward {r['backward_s']:.3f}, Adam {r['optimizer_s']:.3f}), {100 * r['evaluated_share']:.1f} % "
                  f"of samples evaluated", flush=True)
            if cmd.profile:
                print("       forward by stage: " + ", ".join(f"{k} {v:.3f} s" for k, v in r["forward_stages_s"].items()))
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


#: The forward pass's labelled stages (``torch.profiler.record_function`` in the model and renderer).
STAGES = {"nb.region": "region test", "nb.encode": "sparse CNN", "nb.features": "feature lookup", "nb.mlp": "MLPs",
          "nb.composite": "compositing", "nb.eikonal": "eikonal probes"}


def _profile_stages(step, batches) -> dict[str, float]:
    """Mean seconds per step of each labelled forward stage over ``batches``, run under
    the profiler (which slows them: compare the stages with each other, not with the
    timed steps)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for b in batches:
            step(b)
    totals = {e.key: e.cpu_time_total for e in prof.key_averages() if e.key in STAGES}
    return {STAGES[k]: totals[k] / 1e6 / len(batches) for k in STAGES if k in totals}
