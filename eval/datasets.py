"""Dataset writers: the renders that single-image (PIFu-style) methods train and are
judged on, written resumably.

Single-image set layout (one folder per scan; one folder per view)::

    DIR/<scan_id>/scan.ply, meta.json          the GT scan (copied)
    DIR/<scan_id>/views/y<yaw>_p<pitch>/
        rgb_<R>.png            shaded RGB (random lights, random plain/textured background)
        mask_<R>.png           8-bit, 255 = subject
        normal_front_<R>.png   camera-frame normals of the visible surface, (n+1)/2 · 255
        normal_back_<R>.png    normals of the far (back) surface along the same pixels,
                               in the same camera frame (PIFuHD's back normal map)
        depth_<R>.png          16-bit camera z in units of 0.1 mm, 0 = background
        camera_<R>.json        the orthographic camera (recon.camera JSON form)
        view.json              yaw, pitch, lighting, background; written last

for every resolution ``R`` (512 and 1024 by default). With ``photo`` (``--photo``), the
views are photo-like, for held-out evaluation: a pinhole camera 2-4 m away, the subject
off-centre and sometimes cut at the frame's edge, a cluttered background, exposure,
white balance, sensor noise and JPEG compression (:func:`photo_camera`,
:func:`cluttered_background`, :func:`photo_finish`); ``view.json`` records what was
drawn, with the subject's camera depth for weak-perspective digitization. The turntable cameras look at the
subject's centre (:func:`subject_centre`): horizontally the median of its surface,
vertically the middle of its box; an orthographic view has no absolute depth, so that
point is the depth convention a single-image method learns and is evaluated in
(``pifu.frame``). A view folder is assembled
under a temporary name and renamed when complete, so a half-written view never looks
finished; finished views are skipped when a run is resumed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from recon.camera import OrthographicCamera, PinholeCamera, look_at
from recon.errors import InputError, Interrupted
from recon.parallel import ExecutorConfig, run_jobs
from recon.render import Lighting, Renderer, normal_to_image
from recon.single_image_set import file_name

#: The settings a single-image set was rendered with (:meth:`SingleImageSetConfig.record`).
SET_RECORD = "synth.json"

__all__ = [
    "subject_centre",
    "turntable_size",
    "SingleImageSetConfig",
    "render_views",
    "write_single_image_set",
    "view_name",
    "back_normal_map",
    "subject_coverage",
    "coverage_flags",
]


@dataclass
class SingleImageSetConfig:
    """What to render for a single-image (PIFu-style) training/evaluation set."""

    yaw_step_deg: float = field(default=10.0, metadata={"help": "one view every this many degrees of yaw"})
    pitches_deg: tuple[float, ...] = field(default=(0.0,), metadata={"help": "camera pitch angles (degrees)"})
    resolutions: tuple[int, ...] = field(default=(512, 1024), metadata={"help": "image sizes to render"})
    margin: float = field(
        default=1.1, metadata={"help": "view size = margin x the subject's extent about the look-at point"}
    )
    textured_background_fraction: float = field(
        default=0.5, metadata={"help": "fraction of views with a procedural textured background"}
    )
    seed: int = field(default=0, metadata={"help": "seed of lighting and backgrounds"})
    workers: int = field(default=2, metadata={"help": "worker processes"})
    photo: bool = field(
        default=False,
        metadata={"help": "photo-like views (held-out evaluation): a perspective camera 2-4 m away, the subject "
                          "off-centre and in a quarter of the views cut at the frame's edge, cluttered backgrounds, "
                          "exposure and white balance, sensor noise and JPEG compression"})

    def validate(self) -> None:
        if not 0 < self.yaw_step_deg <= 360:
            raise InputError(f"yaw_step_deg: expected a step in (0, 360], got {self.yaw_step_deg}")
        if not self.resolutions or any(int(r) != r or r < 16 for r in self.resolutions):
            raise InputError(f"resolutions: expected integers >= 16, got {list(self.resolutions)}")
        if any(not -60 <= p <= 60 for p in self.pitches_deg):
            raise InputError(f"pitches_deg: expected pitches within [-60, 60], got {list(self.pitches_deg)}")
        if not self.margin > 0:
            raise InputError(f"margin: expected a positive factor (1.1 leaves 5% around the subject), got {self.margin}")
        if self.workers < 1:
            raise InputError(f"workers: expected at least 1, got {self.workers}")

    def record(self) -> dict:
        """What decides the views' content (``workers`` only decides how fast)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "workers"}

    def views(self) -> list[tuple[float, float]]:
        yaws = np.arange(0.0, 360.0 - 1e-9, self.yaw_step_deg)
        return [(float(y), float(p)) for p in self.pitches_deg for y in yaws]


def subject_centre(mesh, samples: int = 20_000) -> np.ndarray:
    """The point (3,) world metres the turntable cameras look at: per horizontal axis
    (x, z) the median of ``samples`` area-uniform surface points (seeded, so the same
    for every run), and the middle of the bounding box in y (up).

    Why not the box centre: a stride, an arm reaching forward or a skirt moves a
    person's box centre away from the torso, in the depth a single front image cannot
    see. Over the 96 held-out benchmark views, the surface's median depth lay 5.4 cm
    (std) and up to 21 cm from the box centre's. The surface median
    stays with the torso, which the image does show. (PIFu centres its scans on their
    vertex median.)"""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
    lo, hi = mesh.bounds
    return np.array([np.median(pts[:, 0]), (lo[1] + hi[1]) / 2, np.median(pts[:, 2])])


def turntable_size(mesh, centre: np.ndarray, margin: float) -> float:
    """The orthographic image side (m) that frames the subject from every yaw about
    ``centre``: ``margin`` x the larger of its height and twice its farthest
    horizontal box extent from the centre (for the box centre: its largest side)."""
    lo, hi = mesh.bounds
    c = np.asarray(centre, np.float64)
    half = np.maximum(hi - c, c - lo)
    return margin * float(max(hi[1] - lo[1], 2 * half[0], 2 * half[2]))


def view_name(yaw: float, pitch: float) -> str:
    return f"y{yaw:05.1f}_p{pitch:+05.1f}"


def back_normal_map(renderer: Renderer, front: OrthographicCamera, center, size, yaw, pitch) -> tuple[np.ndarray, np.ndarray]:
    """Normals (H, W, 3) of the surface seen from *behind* along the front camera's pixel
    rays, expressed in the front camera's frame, and its mask.

    The back camera is the front one turned by 180° about its y axis (its x axis is
    mirrored), so its image is flipped left-right to line up with the front view."""
    back = OrthographicCamera.turntable(center, size, yaw + 180.0, front.width, pitch_deg=-pitch)
    out = renderer.render(back, ("mask", "normal"))
    world = out["normal"] @ back.R.astype(np.float32)  # camera → world (rows are R's columns)
    n = world @ front.R.T.astype(np.float32)
    mask = out["mask"][:, ::-1]
    n = n[:, ::-1].copy()
    n[~mask] = 0
    return n, mask.copy()


def subject_coverage(camera, points: np.ndarray) -> float:
    """Fraction of the subject's points (M, 3) in front of ``camera`` and inside its image."""
    return float(camera.visible(np.asarray(points, np.float64)).mean()) if len(points) else 0.0


def coverage_flags(coverage: float, what: str) -> list[str]:
    """Flags (and a warning) for an item whose camera misses part or all of the subject."""
    import warnings

    if coverage >= 1.0:
        return []
    flag = "camera does not see the subject" if coverage == 0 else f"subject {100 * (1 - coverage):.1f}% outside the image"
    warnings.warn(f"{what}: {flag}; the item is flagged", stacklevel=2)
    return [flag]


def _background(rng: np.random.Generator, res: int, textured: bool) -> np.ndarray:
    base = rng.uniform(0.05, 0.95, 3)
    if not textured:
        return np.broadcast_to(base, (res, res, 3)).astype(np.float32)
    yy, xx = np.mgrid[0:res, 0:res] / res
    other = rng.uniform(0.05, 0.95, 3)
    kind = rng.integers(3)
    if kind == 0:  # stripes
        f, a = rng.uniform(4, 20), rng.uniform(0, np.pi)
        w = (np.sin(2 * np.pi * f * (np.cos(a) * xx + np.sin(a) * yy)) > 0).astype(np.float32)
    elif kind == 1:  # checks
        f = rng.integers(3, 12)
        w = ((np.floor(xx * f) + np.floor(yy * f)) % 2).astype(np.float32)
    else:  # smooth blobs
        w = np.zeros_like(xx)
        for _ in range(6):
            c, s = rng.uniform(0, 1, 2), rng.uniform(0.05, 0.3)
            w += np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (2 * s * s))
        w = np.clip(w / max(w.max(), 1e-6), 0, 1)
    return (base * (1 - w[..., None]) + other * w[..., None]).astype(np.float32)


#: Photo-like views: camera distance (m), subject height as a share of the image, the
#: share of views whose subject is cut at the frame's bottom or top edge, and how much.
PHOTO_DISTANCE_M = (2.0, 4.0)
PHOTO_SUBJECT_HEIGHT = (0.55, 0.9)
PHOTO_CUT_FRACTION = 0.25
PHOTO_CUT = (0.05, 0.15)


def photo_camera(rng: np.random.Generator, mesh, center: np.ndarray, yaw: float, pitch: float,
                 res: int) -> tuple[PinholeCamera, dict]:
    """A perspective camera as a person holding a phone would place it: 2-4 m from the
    subject's centre at ``yaw``/``pitch`` (0: from +Z), a focal length that makes the
    subject 55-90 % of the image tall, the subject off-centre by up to a fifth of the
    frame and, in a quarter of the views, cut by 5-15 % of its height at the bottom or
    top edge. Returns the camera and what was drawn."""
    lo, hi = mesh.bounds
    height = float(hi[1] - lo[1])
    d = rng.uniform(*PHOTO_DISTANCE_M)
    share = rng.uniform(*PHOTO_SUBJECT_HEIGHT)
    f = share * res * d / height
    a, b = np.radians(yaw), np.radians(pitch)
    direction = np.array([np.cos(b) * np.sin(a), np.sin(b), np.cos(b) * np.cos(a)])
    half_view = height / (2 * share)  # the frame's half height (m) at the subject's distance
    right = np.array([np.cos(a), 0.0, -np.sin(a)])
    shift = rng.uniform(-0.2, 0.2, 2) * half_view  # off-centre: the camera looks beside the subject
    cut = 0.0
    if rng.random() < PHOTO_CUT_FRACTION:
        cut = float(rng.uniform(*PHOTO_CUT)) * (1 if rng.random() < 0.5 else -1)  # > 0: feet cut, < 0: head
        shift[1] = np.sign(cut) * (half_view - height / 2 + abs(cut) * height)
    target = np.asarray(center, np.float64) + shift[0] * right + np.array([0.0, shift[1], 0.0])
    eye = target + d * direction
    R, t = look_at(eye, target)
    K = np.array([[f, 0, res / 2], [0, f, res / 2], [0, 0, 1]])
    cam = PinholeCamera(K, R, t, res, res)
    depth = float((cam.world_to_camera(np.asarray(center, np.float64)[None]))[0, 2])
    return cam, {"distance_m": d, "focal_px": f, "subject_height_share": share, "cut_fraction": cut,
                 "subject_depth_m": depth}


def cluttered_background(rng: np.random.Generator, res: int) -> np.ndarray:
    """(res, res, 3) float32: a wall-to-floor gradient with 20-60 random rectangles and
    ellipses, some striped or checked, softly blurred (a background out of focus)."""
    import cv2

    yy = np.linspace(0, 1, res, dtype=np.float32)[:, None, None]
    top, bottom = rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3)
    img = np.broadcast_to(top * (1 - yy) + bottom * yy, (res, res, 3)).astype(np.float32).copy()
    for _ in range(int(rng.integers(20, 61))):
        colour = rng.uniform(0.0, 1.0, 3)
        x0, y0 = rng.integers(0, res, 2)
        w, h = rng.integers(res // 30 + 1, res // 3 + 2, 2)
        shape = np.zeros((res, res), np.uint8)
        if rng.random() < 0.5:
            cv2.rectangle(shape, (int(x0), int(y0)), (int(x0 + w), int(y0 + h)), 1, -1)
        else:
            cv2.ellipse(shape, (int(x0), int(y0)), (int(w) // 2, int(h) // 2), float(rng.uniform(0, 180)), 0, 360, 1, -1)
        region = shape.astype(bool)
        if rng.random() < 0.3:  # a patterned object
            other = rng.uniform(0.0, 1.0, 3)
            f = rng.uniform(4, 40) / res
            yy2, xx2 = np.nonzero(region)
            pattern = (np.sin(2 * np.pi * f * (xx2 + yy2 * rng.uniform(-1, 1))) > 0)[:, None]
            img[region] = np.where(pattern, colour, other)
        else:
            img[region] = colour
    sigma = rng.uniform(0.5, 2.5) * res / 512
    return cv2.GaussianBlur(img, (0, 0), sigma)


def photo_finish(rgb: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """What a camera does to a picture: exposure and white balance, sensor noise, JPEG.
    ``rgb`` (H, W, 3) float in [0, 1] → uint8 (H, W, 3), and what was drawn."""
    import cv2

    gain = rng.uniform(0.75, 1.25) * rng.uniform(0.88, 1.12, 3)
    noise = rng.uniform(0.003, 0.02)
    quality = int(rng.integers(70, 96))
    img = np.clip(rgb * gain + rng.normal(0, noise, rgb.shape), 0, 1)
    img8 = (img * 255 + 0.5).astype(np.uint8)
    ok, data = cv2.imencode(".jpg", img8[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    out = cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return out, {"gain": gain.tolist(), "noise_sigma": noise, "jpeg_quality": quality}


def render_views(mesh, views: Sequence[tuple[int, float, float]], cfg: SingleImageSetConfig, rng_seed: Sequence[int]):
    """Yield ``(yaw, pitch, files)`` for each ``(index, yaw, pitch)`` view, ``files``
    mapping file names to arrays or JSON-able dicts. Deterministic in ``rng_seed`` and
    the view's index (so a resumed run renders a view exactly as a full run would)."""
    renderer = Renderer(mesh)
    center = subject_centre(mesh)  # the look-at point, the depth convention of the set
    size = turntable_size(mesh, center, cfg.margin)
    for k, yaw, pitch in views:
        rng = np.random.default_rng([*rng_seed, k])
        light = Lighting.random(rng, use_sh=bool(rng.random() < 0.5))
        textured = bool(rng.random() < cfg.textured_background_fraction)
        bg_seed = int(rng.integers(2**31))
        photo_seed = int(rng.integers(2**31))  # drawn in every mode, so the clean views stay as they were
        files: dict[str, object] = {}
        photo: dict = {}
        for res in cfg.resolutions:
            if cfg.photo:
                prng = np.random.default_rng(photo_seed)  # the same picture at every resolution
                cam, photo = photo_camera(prng, mesh, center, yaw, pitch, res)
                bg = cluttered_background(prng, res)
            else:
                cam = OrthographicCamera.turntable(center, size, yaw, res, pitch_deg=pitch)
                bg = _background(np.random.default_rng(bg_seed), res, textured)
            out = renderer.render(cam, ("mask", "depth", "normal", "rgb"), lighting=light, background=bg)
            coverage = subject_coverage(cam, mesh.vertices)
            if cfg.photo:
                back_n, back_mask = renderer.back_normals(cam)
                rgb8, finish = photo_finish(np.clip(out["rgb"], 0, 1), prng)
                photo = {**photo, **finish}
            else:
                back_n, back_mask = back_normal_map(renderer, cam, center, size, yaw, pitch)
                rgb8 = (np.clip(out["rgb"], 0, 1) * 255 + 0.5).astype(np.uint8)
            files[file_name("rgb", res)] = rgb8
            files[file_name("mask", res)] = out["mask"].astype(np.uint8) * 255
            files[file_name("normal_front", res)] = (normal_to_image(out["normal"], out["mask"], 0.0) * 255 + 0.5).astype(np.uint8)
            files[file_name("normal_back", res)] = (normal_to_image(back_n, back_mask, 0.0) * 255 + 0.5).astype(np.uint8)
            files[file_name("depth", res)] = np.clip(np.round(out["depth"] * 1e4), 0, 65535).astype(np.uint16)
            files[file_name("camera", res)] = cam.to_dict()
        files["view.json"] = {
            "yaw_deg": yaw,
            "pitch_deg": pitch,
            "look_at_m": center.tolist(),
            "lighting": {
                "ambient": light.ambient.tolist(),
                "directions": light.directions.tolist(),
                "colors": light.colors.tolist(),
                "sh": None if light.sh is None else light.sh.tolist(),
            },
            "background": "cluttered" if cfg.photo else "textured" if textured else "plain",
            "camera_model": "pinhole" if cfg.photo else "orthographic",
            "photo": photo or None,
            "depth_units_m": 1e-4,
            "normal_encoding": "camera frame (x right, y down, z forward), (n + 1) / 2 * 255, 0 = background",
            "subject_in_view": coverage,
            "flags": coverage_flags(coverage, f"view yaw {yaw:g} pitch {pitch:g}"),
        }
        yield yaw, pitch, files


def _write_files(folder: Path, files: dict) -> None:
    import cv2

    for name, value in files.items():
        path = folder / name
        if name.endswith(".json"):
            path.write_text(json.dumps(value, indent=2))
        elif value.dtype == np.uint16 or value.ndim == 2:
            cv2.imwrite(str(path), value)
        else:
            cv2.imwrite(str(path), value[..., ::-1])  # OpenCV writes BGR


def _render_scan(scan_dir: str, out_dir: str, views: list, cfg: SingleImageSetConfig, index: int) -> int:
    from recon.io import current_umask, read_mesh

    scan_dir, out_dir = Path(scan_dir), Path(out_dir)
    todo = [(k, *v) for k, v in enumerate(views) if not (out_dir / "views" / view_name(*v)).is_dir()]
    if not todo:
        return 0
    mesh = read_mesh(scan_dir / "scan.ply")
    (out_dir / "views").mkdir(parents=True, exist_ok=True)
    for stale in (out_dir / "views").glob(".*"):  # a view folder being written when a run was killed
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
    for name in ("scan.ply", "meta.json"):
        if (scan_dir / name).is_file() and not (out_dir / name).is_file():
            tmp = out_dir / f".{name}.tmp"
            shutil.copyfile(scan_dir / name, tmp)
            os.replace(tmp, out_dir / name)
    done = 0
    for yaw, pitch, files in render_views(mesh, todo, cfg, (cfg.seed, index)):
        final = out_dir / "views" / view_name(yaw, pitch)
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}."))
        os.chmod(tmp, 0o777 & ~current_umask())  # mkdtemp makes 0700; a finished view is an ordinary folder
        try:
            _write_files(tmp, files)
            os.replace(tmp, final)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        done += 1
    return done


def write_single_image_set(scan_dirs: Sequence[Path], out_dir: Path, cfg: SingleImageSetConfig, *, progress: bool = True,
                           executor: ExecutorConfig | None = None) -> dict:
    """Render every scan folder (``scan.ply`` inside) into ``out_dir`` (see module doc).

    Resumable: finished views are skipped; a folder rendered with other settings
    (``SET_RECORD``) is refused. Returns counts."""
    cfg.validate()
    from recon.io import check_set_record, prepare_output_folder, write_json

    check_set_record(out_dir, SET_RECORD, cfg.record(), "single-image set",
                     "write to another folder, or remove this one to start over")
    views = cfg.views()
    scan_dirs = [Path(d) for d in scan_dirs]
    for d in scan_dirs:
        if not (d / "scan.ply").is_file() or not (d / "meta.json").is_file():
            raise InputError(
                f"scan folder {d}: expected a complete scan (scan.ply and meta.json, as `recon synth scans` "
                "writes them)"
            )
    out_dir = prepare_output_folder(out_dir)
    write_json(cfg.record(), out_dir / SET_RECORD, force=True)
    total = len(views) * len(scan_dirs)
    from tqdm import tqdm

    bar = tqdm(total=total, desc="rendering views", unit="view", disable=not progress)
    jobs = [(str(d), str(out_dir / d.name), views, cfg, i) for i, d in enumerate(scan_dirs)]
    finished: list[int] = []
    try:
        run_jobs(_render_scan, jobs, workers=cfg.workers, executor=executor,
                 on_result=lambda n: (finished.append(n), bar.update(len(views))))
    except KeyboardInterrupt:
        raise Interrupted(f"the views finished so far are kept in {out_dir}; the same command renders the rest") from None
    finally:
        bar.close()
    written = sum(finished)
    return {"scans": len(scan_dirs), "views_per_scan": len(views), "views_written": written, "views_skipped": total - written}
