"""``recon bench stress``: how each method degrades where methods fail.

Single-image curves (each a list of levels, the clean reference first; see
:data:`IMAGE_CURVES`), on held-out scans the methods never trained on:

* **the matte**: the GT mask grown or shrunk by a disk of N px, or its boundary moved
  by smooth random noise of N px RMS (:func:`eval.stress.noisy_mask`; what a sloppy
  segmenter does);
* **occlusion**: a flat grey box over N % of the person's pixels, cut from the mask
  too (what a segmenter would see);
* **input resolution**: the view rendered at 1024 … 128 px;
* **framing**: the subject moved off-centre by N % of the width, or cut at the bottom
  by N % of its height (the frame ends there);
* **camera**: pitched ±15/30° (above / below the horizon), and a perspective camera N m
  away instead of the orthographic one (digitized with its depth, weak perspective);
* **the scene**: poses drawn farther out than the training scans' (random poses at
  scale 0.7 … 1.0; training: 0.3 … 0.7), and loose outfits (skirt, dress, coat over
  wide trousers) against a tight one, on the same subjects.

Each view is digitized through the method's public API with the view's camera and
mask, scored against its GT scan (:mod:`eval.metrics`), and checked: a crash (with its
message), a refusal (``InputError``: the method said why), a non-finite vertex or an
empty mesh. Every level of every curve is rendered from the same subjects, yaws and
lights, so two levels differ only by the factor studied. The video curves come from
:mod:`eval.stress_video` (``--video CLIP``). Points are kept one file each
(:mod:`eval.stress`), so a run resumes; ``bench_stress.json`` / ``.png`` / ``.md``
collect them, with the level where each curve breaks (its Chamfer doubles).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from recon.errors import InputError

from .stress import (FORMAT, chart_curves, check_mesh, curve_summary, curves_markdown, noisy_mask, point_summary,
                     read_point, write_point)

__all__ = ["BenchStressConfig", "IMAGE_CURVES", "run_bench_stress", "perturb_view", "occlude", "variant_of"]

#: Curve -> (unit, levels: the clean reference first, then by severity).
IMAGE_CURVES: dict[str, tuple[str, tuple]] = {
    "mask-grow": ("px", (0, 2, 4, 8, 16)),
    "mask-shrink": ("px", (0, 2, 4, 8, 16)),
    "mask-noise": ("RMS boundary displacement (px)", (0, 2, 4, 8, 16)),
    "occlusion": ("% of the person", (0, 10, 20, 30, 40)),
    "resolution": ("px", (1024, 512, 256, 128)),
    "off-centre": ("% of the width", (0, 10, 20, 30)),
    "cut-off": ("% of the height, at the feet", (0, 10, 20, 30)),
    "pitch-up": ("degrees above the horizon", (0, 15, 30)),
    "pitch-down": ("degrees below the horizon", (0, 15, 30)),
    "perspective": ("camera distance (m)", ("ortho", 5, 3, 2, 1.5)),
    "unseen-pose": ("random-pose scale (training: 0.3-0.7)", (0.5, 0.7, 0.85, 1.0)),
    "loose-clothes": ("outfit", ("tight", "skirt", "dress", "coat")),
}
#: The input size every image curve but ``resolution`` feeds (the methods' own).
BASE_RESOLUTION = 512
#: Seeds of the random poses of the unseen-pose scans (one per subject, offset by its index).
POSE_SEED = 4242


@dataclass
class BenchStressConfig:
    scans: Path = field(default=Path("data/pifu/heldout_scans"),
                        metadata={"help": "held-out scans (recon synth scans, never trained on); the first --subjects"})
    output_dir: Path = field(default=Path("out/stress"), metadata={"help": "folder for bench_stress.json/.png/.md, "
                                                                            "points/ and data/"})
    methods: tuple[str, ...] = field(default=("pifu", "pifuhd"), metadata={"help": "single-image methods "
                                                                                  "(recon.methods; none: video only)"})
    checkpoints: tuple[str, ...] = field(default=(), metadata={"help": "METHOD=model.safetensors (default: shipped)"})
    curves: tuple[str, ...] = field(default=tuple(IMAGE_CURVES),
                                    metadata={"help": "single-image curves: " + ", ".join(IMAGE_CURVES)})
    subjects: int = field(default=4, metadata={"help": "held-out scans (first N)"})
    yaws: tuple[float, ...] = field(default=(0.0, 90.0), metadata={"help": "views of each subject (degrees of yaw)"})
    resolution: int = field(default=256, metadata={"help": "extraction resolution"})
    seed: int = field(default=0, metadata={"help": "seed of lights, noise and box positions"})
    video: Optional[Path] = field(default=None, metadata={"help": "a synthetic clip (recon synth video): also the "
                                                                  "video curves (eval.stress_video)"})
    video_steps: int = field(default=1500, metadata={"help": "training steps of each video point"})
    video_curves: tuple[str, ...] = field(default=(), metadata={"help": "video curves (default: all of them)"})
    video_threads: int = field(default=2, metadata={"help": "torch CPU threads of each video point's training (two "
                                                            "runs with disjoint --video-curves side by side at 1 "
                                                            "thread each share one output folder)"})
    quick: bool = field(default=False, metadata={"help": "a CI-sized check: 1 subject, 1 view, the reference and the "
                                                         "most severe level of each curve, 64³, tiny scans"})
    device: str = field(default="cpu", metadata={"help": "where the networks run (auto, cpu, cuda)"})
    force: bool = field(default=False, metadata={"help": "recompute finished points and overwrite the outputs"})

    def validate(self) -> None:
        unknown = sorted(set(self.curves) - set(IMAGE_CURVES))
        if unknown:
            raise InputError(f"curves: unknown {unknown}; expected some of {', '.join(IMAGE_CURVES)}")
        if self.subjects < 1:
            raise InputError(f"subjects: expected at least 1, got {self.subjects}")
        if not self.yaws:
            raise InputError("yaws: expected at least one view angle")
        if self.resolution < 16:
            raise InputError(f"resolution: expected at least 16, got {self.resolution}")
        for c in self.checkpoints:
            if "=" not in c:
                raise InputError(f"checkpoints: expected METHOD=PATH, got {c!r}")
        if self.video is not None and not (Path(self.video) / "annots.npy").is_file():  # before hours of image curves
            raise InputError(f"video {self.video}: expected a clip of recon synth video (annots.npy, images, masks, "
                             "vertices/, params/, scans/)")
        if self.methods == ("none",) and self.video is None:
            raise InputError("methods none: expected --video CLIP (nothing would be measured)")
        from recon.methods import METHODS

        for m in self.methods:
            if m != "none" and (m not in METHODS or METHODS[m].input != "image"):
                images = sorted(k for k, v in METHODS.items() if v.input == "image")
                raise InputError(f"methods: {m!r} is not a single-image method; expected some of {', '.join(images)}")
        if not Path(self.scans).is_dir() and self.methods != ("none",):
            raise InputError(f"scans {self.scans}: no such folder; expected held-out scans (recon synth scans "
                             "--seed 9000 ..., see docs/PIFU.md)")

    def levels(self, curve: str) -> tuple:
        lv = IMAGE_CURVES[curve][1]
        return (lv[0], lv[-1]) if self.quick else lv

    def settings(self) -> dict:
        """What decides a point's figures (a finished point with other settings is redone)."""
        return {"scans": str(self.scans), "subjects": self.item_subjects(), "yaws": list(self.item_yaws()),
                "resolution": self.item_resolution(), "seed": self.seed, "quick": self.quick,
                "checkpoints": sorted(self.checkpoints)}

    def item_subjects(self) -> int:
        return 1 if self.quick else self.subjects

    def item_yaws(self) -> tuple[float, ...]:
        return self.yaws[:1] if self.quick else self.yaws

    def item_resolution(self) -> int:
        return 64 if self.quick else self.resolution


# ------------------------------------------------------------------------------------
# Variants: what one level of a curve changes
# ------------------------------------------------------------------------------------


def variant_of(curve: str, level) -> dict:
    """The view a curve's level is measured on: ``scan`` (base, a pose scale or an
    outfit), ``render`` (resolution, pitch, camera) and ``image`` (an operation on the
    rendered view). Equal variants are digitized once."""
    v: dict[str, Any] = {"scan": "base", "res": BASE_RESOLUTION, "pitch": 0.0, "camera": "ortho", "op": None,
                         "amount": 0}
    if curve in ("mask-grow", "mask-shrink", "mask-noise", "occlusion", "off-centre", "cut-off") and level:
        v.update(op=curve, amount=level)
    elif curve == "resolution":
        v["res"] = int(level)
    elif curve in ("pitch-up", "pitch-down"):
        v["pitch"] = float(level) * (1 if curve == "pitch-up" else -1) + 0.0
    elif curve == "perspective" and level != "ortho":
        v["camera"] = float(level)
    elif curve == "unseen-pose":  # the in-distribution reference is a new scan too: same subject, same kind of pose
        v["scan"] = f"pose-{level}"
    elif curve == "loose-clothes":
        v["scan"] = f"outfit-{level}"
    return v


def variant_key(v: dict) -> str:
    cam = "ortho" if v["camera"] == "ortho" else f"d{v['camera']:g}"
    op = f"_{v['op']}{v['amount']:g}" if v["op"] else ""
    return f"{v['scan']}/r{v['res']}_p{v['pitch']:+g}_{cam}{op}"


# ------------------------------------------------------------------------------------
# Scans
# ------------------------------------------------------------------------------------


def _outfit(rng: np.random.Generator, name: str) -> tuple:
    """Garments of the loose-clothes curve, drawn like the training outfits' but with
    the loose parameters at their wide end."""
    from eval.scans import _random_garment

    def g(kind: str, **params):
        garment = _random_garment(rng, kind)
        return dataclasses.replace(garment, params={**garment.params, **params})

    shoes = g("shoes")
    if name == "tight":
        return (g("long-sleeve"), g("leggings"), shoes)
    if name == "skirt":
        return (g("t-shirt"), g("skirt", length=1.4, flare=0.15, ease=0.03), shoes)
    if name == "dress":
        return (g("dress", length=1.6, flare=0.2, ease=0.03), shoes)
    if name == "coat":
        return (g("t-shirt"), g("wide-trousers", flare=0.1, ease=0.025), g("jacket", hem=0.5, ease=0.05, flare=0.06),
                shoes)
    raise InputError(f"outfit: unknown {name!r}; expected one of {', '.join(IMAGE_CURVES['loose-clothes'][1])}")


def variant_spec(base_meta: dict, scan_variant: str, index: int, tiny: bool):
    """The :class:`eval.scans.ScanSpec` of a scan variant of a held-out subject: its
    own random spec (phenotype, hair, skin) with the pose or outfit replaced."""
    from eval.scans import PoseSpec, random_scan_spec

    seed = base_meta.get("seed")
    if not isinstance(seed, int):
        raise InputError("scan meta.json: expected the 'seed' recon synth scans records (the unseen-pose and "
                         "loose-clothes curves rebuild the subject from it)")
    spec = random_scan_spec(seed, tiny=tiny)
    kind, value = scan_variant.split("-", 1)
    if kind == "pose":
        return dataclasses.replace(spec, pose=PoseSpec("random", seed=POSE_SEED + index, scale=float(value)))
    rng = np.random.default_rng([seed, 77])
    return dataclasses.replace(spec, garments=_outfit(rng, value))


def scan_folder(cfg: BenchStressConfig, subject: Path, index: int, scan_variant: str) -> Path:
    """The folder of a subject's scan variant (``base``: the held-out scan itself),
    generated on first use."""
    if scan_variant == "base":
        return subject
    from eval.scans import generate_scan, save_scan

    folder = Path(cfg.output_dir) / "data" / "scans" / ("tiny" if cfg.quick else "full") / scan_variant / subject.name
    if not (folder / "meta.json").is_file():
        meta = json.loads((subject / "meta.json").read_text())
        spec = variant_spec(meta, scan_variant, index, tiny=cfg.quick)
        folder.parent.mkdir(parents=True, exist_ok=True)
        save_scan(generate_scan(spec), folder, force=True)
    return folder


# ------------------------------------------------------------------------------------
# Views
# ------------------------------------------------------------------------------------


def _camera(mesh, yaw: float, v: dict):
    from eval.datasets import subject_centre, turntable_size
    from recon.camera import OrthographicCamera, PinholeCamera, look_at

    center = subject_centre(mesh)
    size = turntable_size(mesh, center, 1.1)
    ortho = OrthographicCamera.turntable(center, size, yaw, v["res"], pitch_deg=v["pitch"])
    if v["camera"] == "ortho":
        return ortho, None
    d = float(v["camera"])
    a, b = math.radians(yaw), math.radians(v["pitch"])
    eye = center + d * np.array([math.cos(b) * math.sin(a), math.sin(b), math.cos(b) * math.cos(a)])
    R, t = look_at(eye, center)
    f = ortho.scale * d  # the subject's centre plane at the orthographic view's pixels per metre
    res = v["res"]
    cam = PinholeCamera(np.array([[f, 0, res / 2], [0, f, res / 2], [0, 0, 1.0]]), R, t, res, res)
    return cam, float(cam.world_to_camera(center[None])[0, 2])


def render_view(mesh, yaw: float, v: dict, seed: tuple) -> dict:
    """``{rgb (H, W, 3) uint8, mask (H, W) bool, camera, depth}`` of a variant's render
    (before any image operation): a plain background and a light drawn from ``seed``
    alone, so every variant of a view is lit alike."""
    from recon.render import Lighting, Renderer

    rng = np.random.default_rng(list(seed))
    light = Lighting.random(rng)
    bg = np.broadcast_to(rng.uniform(0.1, 0.9, 3), (v["res"], v["res"], 3)).astype(np.float32)
    cam, depth = _camera(mesh, yaw, v)
    out = Renderer(mesh).render(cam, ("mask", "rgb"), lighting=light, background=bg)
    rgb = (np.clip(out["rgb"], 0, 1) * 255 + 0.5).astype(np.uint8)
    return {"rgb": rgb, "mask": out["mask"].astype(bool), "camera": cam, "depth": depth}


def occlude(rgb: np.ndarray, mask: np.ndarray, share: float, rng: np.random.Generator):
    """A flat grey square (centred at a random pixel of the person) grown until it
    covers ``share`` of the person's pixels: ``(rgb, mask, box)``, the box painted into
    the image and cut from the mask."""
    ys, xs = np.nonzero(mask)
    k = int(rng.integers(len(ys)))
    cy, cx = int(ys[k]), int(xs[k])
    total = len(ys)
    lo, hi = 1, max(mask.shape)
    while lo < hi:  # the smallest half-side whose box covers the share
        r = (lo + hi) // 2
        covered = mask[max(0, cy - r):cy + r + 1, max(0, cx - r):cx + r + 1].sum()
        lo, hi = (r + 1, hi) if covered < share * total else (lo, r)
    box = (max(0, cy - lo), min(mask.shape[0], cy + lo + 1), max(0, cx - lo), min(mask.shape[1], cx + lo + 1))
    rgb, mask = rgb.copy(), mask.copy()
    rgb[box[0]:box[1], box[2]:box[3]] = 128
    mask[box[0]:box[1], box[2]:box[3]] = False
    return rgb, mask, box


def perturb_view(view: dict, op: Optional[str], amount, rng: np.random.Generator) -> dict:
    """A rendered view after one image operation (module doc); the camera follows the
    image (a shift moves the principal point, a cut shortens the frame)."""
    from eval.bench_digitize import offset_mask

    rgb, mask, cam = view["rgb"], view["mask"], view["camera"]
    if op in (None, 0):
        return view
    if op == "mask-grow":
        mask = offset_mask(mask, int(amount))
    elif op == "mask-shrink":
        mask = offset_mask(mask, -int(amount))
    elif op == "mask-noise":
        mask, _ = noisy_mask(mask, float(amount), rng)
    elif op == "occlusion":
        rgb, mask, _ = occlude(rgb, mask, float(amount) / 100, rng)
    elif op == "off-centre":
        dx = int(round(rgb.shape[1] * float(amount) / 100))
        rgb = np.concatenate([np.repeat(rgb[:, :1], dx, 1), rgb[:, :rgb.shape[1] - dx]], 1)
        mask = np.concatenate([np.zeros((mask.shape[0], dx), bool), mask[:, :mask.shape[1] - dx]], 1)
        cam = dataclasses.replace(cam, cx=cam.cx + dx) if hasattr(cam, "cx") else _shift_pinhole(cam, dx)
    elif op == "cut-off":
        rows = np.nonzero(mask.any(1))[0]
        keep = int(rows[-1] + 1 - round((rows[-1] + 1 - rows[0]) * float(amount) / 100))
        rgb, mask = rgb[:keep], mask[:keep]
        cam = dataclasses.replace(cam, height=keep)
    else:
        raise InputError(f"image operation: unknown {op!r}")
    return {**view, "rgb": rgb, "mask": mask, "camera": cam}


def _shift_pinhole(cam, dx: int):
    K = cam.K.copy()
    K[0, 2] += dx
    return dataclasses.replace(cam, K=K)


def prepare_view(cfg: BenchStressConfig, subject: Path, index: int, yaw: float, v: dict) -> dict:
    """An item of a variant: its files on disk (``rgb.png``, ``mask.png``,
    ``camera.json``, ``item.json``), rendered and perturbed on first use."""
    import cv2

    from recon.camera import camera_from_dict
    from recon.io import read_mesh

    folder = Path(cfg.output_dir) / "data" / "views" / ("tiny" if cfg.quick else "full") / variant_key(v) / \
        f"{subject.name}_y{yaw:05.1f}"
    record = folder / "item.json"
    if not record.is_file():
        scan = scan_folder(cfg, subject, index, v["scan"])
        mesh = read_mesh(scan / "scan.ply")
        seed = (cfg.seed, index, int(round(yaw * 10)))
        view = render_view(mesh, yaw, v, seed)
        view = perturb_view(view, v["op"], v["amount"], np.random.default_rng([*seed, 1]))
        folder.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(folder / "rgb.png"), view["rgb"][..., ::-1])
        cv2.imwrite(str(folder / "mask.png"), view["mask"].astype(np.uint8) * 255)
        (folder / "camera.json").write_text(json.dumps(view["camera"].to_dict(), indent=1))
        tmp = folder / ".item.json.tmp"  # written last: a folder without it is redone
        tmp.write_text(json.dumps({"gt": str(scan / "scan.ply"), "depth": view["depth"], "variant": v,
                                   "scan": subject.name, "yaw": yaw}))
        tmp.replace(record)
    item = json.loads(record.read_text())
    cam = camera_from_dict(json.loads((folder / "camera.json").read_text()))
    return {**item, "image": folder / "rgb.png", "mask": folder / "mask.png", "camera": cam}


# ------------------------------------------------------------------------------------
# Measuring
# ------------------------------------------------------------------------------------


def digitize_item(rec, item: dict, resolution: int) -> dict:
    """One view digitized and scored: a row for :func:`eval.stress.point_summary`."""
    from recon.extract import ExtractConfig
    from recon.image import read_mask
    from recon.io import read_mesh

    from .metrics import EvalConfig, evaluate_meshes

    row: dict[str, Any] = {"scan": item["scan"], "yaw": item["yaw"], "failure": None}
    t = time.perf_counter()
    try:
        cam = item["camera"]
        mask = read_mask(item["mask"], (cam.height, cam.width))
        result = rec.digitize(str(item["image"]), mask, cam, extract=ExtractConfig(resolution=resolution),
                              colors=False, subject_depth_m=item["depth"])
    except InputError as exc:  # the method refused the input and said why
        row.update(failure="refused", error=str(exc).splitlines()[0][:300])
        return row
    except Exception as exc:  # noqa: BLE001 - a crash is what this bench counts; its message is kept
        row.update(failure="crash", error=f"{type(exc).__name__}: {str(exc).splitlines()[0][:300] if str(exc) else ''}")
        return row
    row["seconds"] = time.perf_counter() - t
    row["failure"] = check_mesh(result.mesh)
    if row["failure"] is None:
        m = evaluate_meshes(result.mesh, read_mesh(item["gt"]), EvalConfig())
        row.update(chamfer_cm=m.chamfer_cm, p2s_cm=m.p2s_cm, normal=m.normal, fscore_1cm=m.fscore.get(1.0),
                   faces=int(len(result.mesh.faces)))
    body = result.record.get("body") or {}
    if body.get("fallback"):  # body-guided fell back to the unguided method (a fit it did not trust)
        row["fallback"] = body["fallback"]
    return row


def _subjects(cfg: BenchStressConfig) -> list[Path]:
    folders = sorted(d for d in Path(cfg.scans).iterdir() if (d / "scan.ply").is_file() and (d / "meta.json").is_file())
    n = cfg.item_subjects()
    if len(folders) < n:
        raise InputError(f"scans {cfg.scans}: expected {n} scan folders (scan.ply and meta.json), found {len(folders)}")
    return folders[:n]


def image_curves(cfg: BenchStressConfig, progress: bool = True) -> list[dict]:
    """Every single-image curve of every method (points resumed from their files)."""
    from recon.methods import load_method
    from recon.train import resolve_device

    methods = [m for m in cfg.methods if m != "none"]
    if not methods or not cfg.curves:
        return []
    subjects = _subjects(cfg)
    settings = cfg.settings()
    checkpoints = dict(c.split("=", 1) for c in cfg.checkpoints)
    out = []
    for method in methods:
        rec = None
        cache: dict[str, list[dict]] = {}
        for curve in cfg.curves:
            points = []
            for level in cfg.levels(curve):
                point = None if cfg.force else read_point(cfg.output_dir, curve, method, level, settings)
                if point is None:
                    v = variant_of(curve, level)
                    key = variant_key(v)
                    if key not in cache:
                        if rec is None:
                            ckpt = checkpoints.get(method)
                            rec = load_method(method, "image").load(Path(ckpt) if ckpt else None,
                                                                    resolve_device(cfg.device))
                        items = [prepare_view(cfg, s, i, yaw, v) for i, s in enumerate(subjects)
                                 for yaw in cfg.item_yaws()]
                        cache[key] = [digitize_item(rec, it, cfg.item_resolution()) for it in items]
                    point = point_summary(curve, method, level, _label(curve, level), cache[key])
                    write_point(cfg.output_dir, point, settings)
                    if progress:
                        c = point.get("chamfer_cm")
                        print(f"  {method} {curve} {point['label']}: Chamfer "
                              f"{'-' if c is None else f'{c:.2f} cm'}, failed {sum(point['failures'].values())} "
                              f"of {point['items']}", flush=True)
                points.append(point)
            out.append(curve_summary(curve, method, IMAGE_CURVES[curve][0], points))
    return out


def _label(curve: str, level) -> str:
    unit = {"mask-grow": " px", "mask-shrink": " px", "mask-noise": " px", "occlusion": " %", "resolution": " px",
            "off-centre": " %", "cut-off": " %", "pitch-up": "°", "pitch-down": "°", "perspective": " m"}.get(curve, "")
    return f"{level}" if level == "ortho" or isinstance(level, str) else f"{level:g}{unit}"


def run_bench_stress(cmd: BenchStressConfig) -> int:
    from recon.io import check_output_files, prepare_output_folder, write_json

    cmd.validate()
    json_path, png_path, md_path = check_output_files(
        cmd.output_dir, ["bench_stress.json", "bench_stress.png", "bench_stress.md"], force=cmd.force)
    prepare_output_folder(cmd.output_dir)
    t0 = time.perf_counter()
    curves = image_curves(cmd)
    if cmd.video is not None:
        from .stress_video import VideoStressConfig, run_video_stress

        vcfg = VideoStressConfig(clip=cmd.video, steps=cmd.video_steps, quick=cmd.quick, seed=cmd.seed,
                                 threads=cmd.video_threads,
                                 **({"curves": tuple(cmd.video_curves)} if cmd.video_curves else {}))
        curves += run_video_stress(vcfg, Path(cmd.output_dir), progress=True)
    rows = [{"curve": c["curve"], "method": c["method"], "level": pt["label"], "items": pt["items"],
             "failed": sum(pt["failures"].values()), "chamfer_cm": pt.get("chamfer_cm"), "p2s_cm": pt.get("p2s_cm"),
             "normal": pt.get("normal"), "fscore_1cm": pt.get("fscore_1cm"), "psnr_db": pt.get("psnr_db"),
             "seconds_median": pt.get("seconds_median"), "breaks_here": pt["level"] == c["breaks_at"]}
            for c in curves for pt in c["points"]]
    record = {"benchmark": "recon bench stress", "format": FORMAT, "settings": {**cmd.settings(), "methods": list(cmd.methods), "curves": list(cmd.curves),
                                             "video": None if cmd.video is None else str(cmd.video)},
              "quick": cmd.quick, "seconds": time.perf_counter() - t0, "curves": curves, "rows": rows}
    write_json(record, json_path, force=True)
    chart_curves(curves, png_path, "recon bench stress: Chamfer against each degradation (dashed: 2x the reference)")
    md_path.write_text(curves_markdown(curves))
    for c in curves:
        print(f"{c['method']:>12} {c['curve']:<22} reference {_cm(c['reference_chamfer_cm'])}  breaks at "
              f"{c['breaks_at'] if c['breaks_at'] is not None else '-'}  fails at "
              f"{c['fails_at'] if c['fails_at'] is not None else '-'}")
    print(f"wrote {json_path}, {png_path} and {md_path}")
    return 0


def _cm(v) -> str:
    return "-" if v is None else f"{v:.2f} cm"
