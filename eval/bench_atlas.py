"""``recon bench atlas``: every single-image method and setting that matters, on the
same held-out views in one run — accuracy (Chamfer, P2S, Normal, F@1 cm) against
seconds per image and peak memory — with the Pareto front of each method.

Each (method, extraction resolution, CPU threads) is one ``recon bench digitize`` run in
its own process (so its peak memory is its own and ``OMP_NUM_THREADS`` sets its
threads), adaptive on every view and, up to ``dense_max_resolution``, dense on every
view too. Each video model given (``--video-models``, calibrated ``recon video``
models: one per training budget or config) adds one ``recon bench video`` scoring
run (held-out PSNR; the first model's also scores the visual hulls, which become
points of their own) and one mesh-only run per resolution (its seconds are the
meshing's, its memory that process's peak). The runs' records stay under
``OUTPUT_DIR/runs/`` and a finished run is not redone (the atlas resumes).

Each point also says how much work went where the scene has nothing: the share of its
field evaluations farther than ``far_voxels`` voxels from the surface
(:func:`recon.extract.far_evaluation_fraction`).

Output: ``atlas.json`` (``rows``: one point per method and setting, ``pareto``: each
method's front), ``atlas.png`` (Chamfer against seconds, log scale, fronts drawn) and
``atlas.md`` (the table). ``--quick`` is a few-minute check: one view, two resolutions,
two threads.

Body-guided dense rows reuse the body fitted for the adaptive row (the fit is cached),
so their seconds leave the fit out; the adaptive rows include it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from recon.errors import InputError

__all__ = ["BenchAtlasConfig", "run_bench_atlas", "pareto_front", "digitize_points"]

QUICK = {"scans": 1, "views_per_scan": 1, "resolutions": (128, 192), "threads": (2,), "dense_max_resolution": 128}


@dataclass
class BenchAtlasConfig:
    views: Path = field(default=Path("data/pifu/heldout_views"),
                        metadata={"help": "held-out single-image set (recon synth single-image of scans never trained on)"})
    output_dir: Path = field(default=Path("out/atlas"), metadata={"help": "folder for atlas.json/.png/.md and runs/"})
    methods: tuple[str, ...] = field(default=("pifu", "pifuhd", "body-guided"),
                                     metadata={"help": "single-image methods (recon.methods); `none`: only the "
                                                       "video models"})
    checkpoints: tuple[str, ...] = field(
        default=(), metadata={"help": "METHOD=PATH: a method's model.safetensors (default: its shipped one)"})
    resolutions: tuple[int, ...] = field(default=(128, 192, 256, 384, 512),
                                         metadata={"help": "extraction resolutions"})
    threads: tuple[int, ...] = field(default=(1, 2), metadata={"help": "CPU threads per run (OMP_NUM_THREADS)"})
    dense_max_resolution: int = field(
        default=256, metadata={"help": "dense extraction too, at resolutions up to this (dense 512^3 takes minutes "
                                       "per image)"})
    scans: int = field(default=5, metadata={"help": "held-out scans (first N)"})
    views_per_scan: int = field(default=2, metadata={"help": "views per scan"})
    view_step: int = field(default=2, metadata={"help": "every N-th view of a scan (2 of a 90-degree turntable: "
                                                         "front and back)"})
    image_resolution: int = field(default=512, metadata={"help": "which rendered size to feed (rgb_<R>.png)"})
    video_models: tuple[Path, ...] = field(
        default=(), metadata={"help": "calibrated video models (recon video calibrate), one point each per "
                                      "resolution; labelled by their folder's name"})
    video_frames: tuple[int, ...] = field(default=(0,), metadata={"help": "frames each video model is scored on"})
    video_hull_voxel_m: float = field(default=0.005, metadata={"help": "grid spacing (m) of recon bench video's "
                                                                       "visual-hull baselines"})
    far_voxels: float = field(default=2.0, metadata={"help": "a field evaluation farther than this many voxels from "
                                                             "the surface counts as spent where the scene has nothing"})
    quick: bool = field(default=False, metadata={"help": "a few-minute check: 1 view, resolutions 128 and 192, "
                                                         "2 threads, dense at 128 only"})
    force: bool = field(default=False, metadata={"help": "redo finished runs and overwrite the atlas"})

    def resolved(self) -> "BenchAtlasConfig":
        """The settings run: ``--quick``'s in place of the grid."""
        import dataclasses

        cfg = dataclasses.replace(self, **QUICK) if self.quick else self
        if tuple(cfg.methods) == ("none",):
            cfg = dataclasses.replace(cfg, methods=())
        return cfg

    def validate(self) -> None:
        from recon.methods import load_method

        for m in self.methods:
            load_method(m, "image")  # an unknown method is refused by name
        for name in ("resolutions", "threads"):
            vals = getattr(self, name)
            if not vals or any(not isinstance(v, int) or v < 1 for v in vals):
                raise InputError(f"{name}: expected one or more positive integers, got {list(vals)}")
        for c in self.checkpoints:
            method, sep, path = c.partition("=")
            if not sep or method not in self.methods or not path:
                raise InputError(f"--checkpoints {c!r}: expected METHOD=PATH with METHOD one of {list(self.methods)}")
            if not Path(path).is_file():
                raise InputError(f"--checkpoints {c!r}: no such file {path}")
        for p in self.video_models:
            if not Path(p).is_file():
                raise InputError(f"--video-models {p}: no such file (expected a calibrated video model)")
        if not self.methods and not self.video_models:
            raise InputError("nothing to measure: give --methods and/or --video-models")
        if not Path(self.views).is_dir() and self.methods:
            raise InputError(f"views {self.views}: no such folder (see docs/PIFU.md for the held-out set)")


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (seconds, error) no other point beats in both (ties kept),
    in order of seconds."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def _run(words: list[str], threads: int, log: Path) -> float:
    """Run ``recon WORDS`` in a child process with ``threads`` CPU threads; its peak
    resident memory (MB)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    with open(log, "w") as out:
        child = subprocess.Popen([sys.executable, "-m", "recon.cli", *words], env=env, stdout=out,
                                 stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(child.pid, 0)  # this child's own rusage, not all children's
        child.returncode = rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-3:]
        raise InputError(f"atlas run `recon {' '.join(words[:2])} ...` failed (exit {rc}; log {log}): "
                         + " | ".join(tail))
    return usage.ru_maxrss / 1024.0  # Linux: kilobytes


def _same_run(record_path: Path, cfg: BenchAtlasConfig) -> bool:
    """Whether a finished run's record is of these views and this many images (else it is redone)."""
    try:
        record = json.loads(record_path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    rows = [r for r in record.get("rows", []) if r.get("mode") == "adaptive"]
    return record.get("views") == str(cfg.views) and len(rows) == cfg.scans * cfg.views_per_scan


def digitize_points(record: dict, method: str, resolution: int, threads: int, path: str) -> list[dict]:
    """One point per extraction mode of a ``recon bench digitize`` record."""
    out = []
    for mode in ("adaptive", "dense"):
        rows = [r for r in record.get("rows", []) if r.get("mode") == mode]
        if not rows:
            continue

        def mean(key, sub=None):
            vals = [(r.get(key) or {}).get(sub) if sub else r.get(key) for r in rows]
            vals = [v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
            return float(np.mean(vals)) if vals else None

        out.append({"method": method, "kind": "image", "resolution": resolution, "mode": mode, "threads": threads,
                    "images": len(rows), "chamfer_cm": mean("chamfer_cm"), "p2s_cm": mean("p2s_cm"),
                    "normal": mean("normal"), "fscore_1cm": mean("fscore", "1.0"),
                    "seconds_median": float(np.median([r["seconds"] for r in rows])),
                    "seconds_mean": float(np.mean([r["seconds"] for r in rows])),
                    "peak_rss_mb": float(max(r["peak_rss_mb"] for r in rows)),
                    "evaluations_median": float(np.median([r["evaluations"] for r in rows])) if all(
                        "evaluations" in r for r in rows) else None,
                    "far_evaluation_fraction": mean("far_evaluation_fraction"), "record": path})
    return out


def _video_point(record: dict, label: str, resolution: int, path: str, psnr: Optional[float],
                 peak_rss_mb: Optional[float], mesh: str = "method") -> dict:
    """One point of a ``recon bench video`` record: the mesh ``mesh`` (the method's, or a
    baseline's) over the scored frames; ``psnr`` from the run that rendered the held-out
    cameras (it does not depend on the extraction resolution)."""
    rows = [r["meshes"][mesh] for r in record.get("rows", []) if mesh in r.get("meshes", {})]

    def mean(get):
        vals = [get(r) for r in rows]
        vals = [v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
        return float(np.mean(vals)) if vals else None

    def median(key):
        vals = [r.get(key) for r in rows]
        return float(np.median(vals)) if vals and all(isinstance(v, (int, float)) for v in vals) else None

    return {"method": f"video: {label}", "kind": "video", "resolution": resolution, "mode": "adaptive",
            "threads": None, "images": len(rows), "chamfer_cm": mean(lambda r: r.get("chamfer_cm")),
            "p2s_cm": mean(lambda r: r.get("p2s_cm")), "normal": mean(lambda r: r.get("normal")),
            "fscore_1cm": mean(lambda r: (r.get("fscore") or {}).get("1.0")), "psnr": psnr,
            "evaluations_median": median("evaluations"), "far_evaluation_fraction": mean(
                lambda r: r.get("far_evaluation_fraction")),
            "seconds_median": median("seconds"), "seconds_mean": mean(lambda r: r.get("seconds")),
            "peak_rss_mb": peak_rss_mb, "training": record.get("model") if mesh == "method" else None,
            "record": path}


def _video_points(cfg: "BenchAtlasConfig", runs: Path) -> list[dict]:
    """Each video model: one scoring run (held-out PSNR; the first model's also scores
    the visual hulls) and one mesh-only run per resolution (seconds and memory of the
    meshing alone)."""
    points: list[dict] = []
    frames = [str(f) for f in cfg.video_frames]
    threads = cfg.threads[-1]
    for k, model in enumerate(cfg.video_models):
        label = Path(model).parent.name or Path(model).stem
        scores = runs / f"video_{label}_scores"
        if cfg.force or not (scores / "bench_video.json").is_file():
            scores.mkdir(parents=True, exist_ok=True)
            _run(["bench", "video", str(model), "--resolution", str(min(cfg.resolutions)), "--frames", *frames,
                  "--hull-voxel-m", str(cfg.video_hull_voxel_m), "--output-dir", str(scores), "--force",
                  *([] if k == 0 else ["--no-baselines"])], threads, scores / "log.txt")
        scored = json.loads((scores / "bench_video.json").read_text())
        psnr = scored.get("summary", {}).get("held_out_psnr")
        if k == 0:
            hulls = [m for m in (scored.get("rows") or [{}])[0].get("meshes", {}) if m.startswith("visual hull")]
            for m in hulls:
                point = _video_point(scored, m, 0, str(scores / "bench_video.json"), None, None, mesh=m)
                points.append({**point, "resolution": None, "setting": f"{cfg.video_hull_voxel_m * 1000:g} mm grid"})
        for res in cfg.resolutions:
            out = runs / f"video_{label}_r{res}"
            record_path, memory_path = out / "bench_video.json", out / "peak_memory.json"
            if cfg.force or not (record_path.is_file() and memory_path.is_file()):
                out.mkdir(parents=True, exist_ok=True)
                peak = _run(["bench", "video", str(model), "--resolution", str(res), "--frames", *frames,
                             "--no-baselines", "--no-renders", "--far-voxels", str(cfg.far_voxels),
                             "--output-dir", str(out), "--force"], threads, out / "log.txt")
                memory_path.write_text(json.dumps({"peak_rss_mb": peak}))
            peak = json.loads(memory_path.read_text())["peak_rss_mb"]
            points.append(_video_point(json.loads(record_path.read_text()), label, res, str(record_path), psnr, peak))
    return points


def run_bench_atlas(cmd: BenchAtlasConfig) -> int:
    from recon.io import check_output_files, prepare_output_folder, write_json

    cfg = cmd.resolved()
    cfg.validate()
    json_path, png_path, md_path = check_output_files(cfg.output_dir, ["atlas.json", "atlas.png", "atlas.md"],
                                                      force=cfg.force)
    prepare_output_folder(cfg.output_dir)
    runs = Path(cfg.output_dir) / "runs"
    runs.mkdir(exist_ok=True)
    ckpt = dict(c.split("=", 1) for c in cfg.checkpoints)
    points: list[dict] = []
    todo = [(m, r, t) for m in cfg.methods for r in cfg.resolutions for t in cfg.threads]
    for i, (method, res, threads) in enumerate(todo):
        name = f"{method}_r{res}_t{threads}"
        out = runs / name
        record_path = out / "bench_digitize.json"
        if cfg.force or not _same_run(record_path, cfg):
            images = cfg.scans * cfg.views_per_scan
            words = ["bench", "digitize", "--method", method, "--views", str(cfg.views), "--resolution", str(res),
                     "--scans", str(cfg.scans), "--views-per-scan", str(cfg.views_per_scan),
                     "--image-resolution", str(cfg.image_resolution),
                     "--dense-images", str(images if res <= cfg.dense_max_resolution else 0),
                     "--far-voxels", str(cfg.far_voxels),
                     "--output-dir", str(out), "--force"]
            if cfg.view_step != 1:
                words += ["--view-step", str(cfg.view_step)]
            if method in ckpt:
                words += ["--checkpoint", ckpt[method]]
            print(f"[{i + 1}/{len(todo)}] {name}", file=sys.stderr)
            out.mkdir(parents=True, exist_ok=True)
            _run(words, threads, out / "log.txt")
        record = json.loads(record_path.read_text())
        points += digitize_points(record, method, res, threads, str(record_path))
    points += _video_points(cfg, runs)
    fronts: dict[str, list[int]] = {}
    for method in sorted({p["method"] for p in points}):
        idx = [i for i, p in enumerate(points) if p["method"] == method
               and p["chamfer_cm"] is not None and p["seconds_median"] is not None]
        front = pareto_front([(points[i]["seconds_median"], points[i]["chamfer_cm"]) for i in idx])
        fronts[method] = [idx[j] for j in front]
        for j in fronts[method]:
            points[j]["pareto"] = True
    for p in points:
        p.setdefault("pareto", False)
    atlas = {"benchmark": "recon bench atlas", "views": str(cfg.views), "quick": cfg.quick,
             "settings": {"methods": list(cfg.methods), "resolutions": list(cfg.resolutions),
                          "threads": list(cfg.threads), "dense_max_resolution": cfg.dense_max_resolution,
                          "scans": cfg.scans, "views_per_scan": cfg.views_per_scan, "view_step": cfg.view_step,
                          "video_models": [str(v) for v in cfg.video_models]},
             "machine": _machine(), "pareto": fronts, "rows": points}
    write_json(atlas, json_path, force=True)
    md_path.write_text(_markdown(points))
    _chart(points, fronts, png_path)
    print(f"{len(points)} points; Pareto fronts: "
          + "; ".join(f"{m}: " + ", ".join(_label(points[i]) for i in f) for m, f in fronts.items()))
    print(f"wrote {json_path}, {png_path}, {md_path}")
    return 0


def _machine() -> dict:
    import platform

    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()}


def _label(p: dict) -> str:
    if p.get("setting"):
        return p["setting"]
    t = f" t{p['threads']}" if p.get("threads") else ""
    return f"{p['resolution']}³ {p['mode']}{t}"


def _fmt(v, digits=2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _count(v) -> str:
    return "–" if v is None else f"{v / 1e6:.2f} M"


def _pct(v) -> str:
    return "–" if v is None else f"{100 * v:.0f} %"


def _training(p: dict) -> str:
    """A video model's training: config, steps, minutes (what its budget was)."""
    t = p.get("training") or {}
    if not t:
        return "–"
    minutes = "" if t.get("train_seconds") is None else f", {t['train_seconds'] / 60:.1f} min"
    return f"{t.get('config') or '?'}, {t.get('step')} steps{minutes}"


def _markdown(points: list[dict]) -> str:
    lines = ["| method | setting | training | images | Chamfer (cm) | P2S (cm) | Normal | F@1 cm | PSNR "
             "| s / image (median) | peak MB | evaluations | far | Pareto |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in points:
        lines.append(f"| {p['method']} | {_label(p)} | {_training(p)} | {p['images']} | {_fmt(p['chamfer_cm'])} "
                     f"| {_fmt(p['p2s_cm'])} "
                     f"| {_fmt(p['normal'], 3)} | {_fmt(p['fscore_1cm'], 3)} | {_fmt(p.get('psnr'))} "
                     f"| {_fmt(p['seconds_median'])} | {_fmt(p['peak_rss_mb'], 0)} | {_count(p['evaluations_median'])} "
                     f"| {_pct(p['far_evaluation_fraction'])} | {'●' if p['pareto'] else ''} |")
    return "\n".join(lines) + "\n"


def _chart(points: list[dict], fronts: dict[str, list[int]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in ("image", "video") if any(p["kind"] == k for p in points)]
    fig, axes = plt.subplots(1, len(kinds), figsize=(7.5 * len(kinds), 5), dpi=110, squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        methods = sorted(m for m in fronts if any(p["method"] == m and p["kind"] == kind for p in points))
        for k, method in enumerate(methods):
            color = f"C{k % 10}"
            for p in (p for p in points if p["method"] == method and p["chamfer_cm"] is not None
                      and p["seconds_median"] is not None):
                marker = "o" if p["mode"] == "adaptive" else "s"
                ax.scatter(p["seconds_median"], p["chamfer_cm"], c=color, marker=marker,
                           alpha=1.0 if p["pareto"] else 0.45, s=28)
                # video fronts are flat over resolution: name only their cheapest point
                first = kind == "image" or fronts[method][:1] == [points.index(p)]
                if p["pareto"] and first:
                    label = _label(p) if kind == "image" else (p.get("setting") or f"{p['resolution']}³")
                    ax.annotate(label, (p["seconds_median"], p["chamfer_cm"]), fontsize=7,
                                xytext=(3, 3), textcoords="offset points")
            f = fronts[method]
            if f:
                ax.plot([points[i]["seconds_median"] for i in f], [points[i]["chamfer_cm"] for i in f], "-",
                        c=color, label=method, lw=1.2)
        ax.set_xscale("log")
        ax.set_xlabel("seconds per " + ("image" if kind == "image" else "frame") + " (median; log)")
        ax.set_ylabel("Chamfer (cm, mean)")
        ax.set_title(("single image" if kind == "image" else "video (meshing one trained frame)")
                     + ": o adaptive, □ dense; lines: Pareto fronts", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
