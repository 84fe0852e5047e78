"""The video half of ``recon bench stress``: Neural Body trained on perturbed copies of
a synthetic multi-view clip (``recon synth video``), one curve per kind of degradation.

Each point of a curve is one training run: the clip is copied with one perturbation
(unchanged files hard-linked, or symlinked across file systems; what changes written
atomically), the model trains ``steps`` steps on it, its density level is calibrated
as ``recon video calibrate`` does (silhouette IoU in the training views, on the first
scored frame), the scored frames are meshed through the shared pipeline and scored
against the **clean** clip's GT scans (:func:`eval.metrics.evaluate_meshes`), and one
held-out camera is rendered per scored frame against the clean clip's image (PSNR over
the image). The method only ever sees the perturbed copy: it meshes and renders a
frame with the copy's body and cameras, as a user with estimated poses would.

What the trainer reads (:class:`neuralbody.data.VideoRays`, through
:mod:`recon.video_set`) and so what each perturbation reaches:

* ``video-views`` (training cameras 4, 3, 2, 1): evenly spaced subsets of the clip's
  training cameras (``splits.json``), written into the copy's ``splits.json`` and
  passed as ``TrainConfig.views``; the held-out camera stays the same.
* ``video-pose-global`` (σ = 0, 1, 2, 5, 10; label ``σ°/σcm``): per frame, the global
  rotation ``Rh`` is composed with a random rotation whose rotation vector has σ
  degrees per axis, and ``Th`` moves by σ cm per axis. ``params/<n>.npy`` (``Rh``,
  ``Th``: the world ↔ body-frame map of every ray sample) and ``vertices/<n>.npy``
  (the latent codes' sites, the band region and the body box) move together, so the
  body-frame shape is unchanged and only its placement is wrong.
* ``video-pose-body`` (σ = 0, 2, 5, 10, 20 degrees): **re-posed with the body model**
  (anny), as an estimated pose would be: per frame each of the 18 skeletal joints of
  :data:`recon.body.JOINT_LIMITS` (spine, neck, head, shoulders, elbows, wrists, hips,
  knees, ankles; not the root, which the global curve covers) gets N(0, σ²) on each of
  its three anatomical angles (:func:`recon.body.joint_angles`); the body is posed
  again with the clip's phenotype, its root joint kept where the clean body's is, and
  placed with the frame's unchanged ``Rh``/``Th``. ``vertices/<n>.npy`` and the
  ``anny_poses`` of ``params/<n>.npy`` change. Needs the clip's ``anny_poses`` and
  ``anny_phenotype`` (a real ZJU-MoCap download has SMPL's and is refused).
* ``video-mask-noise`` (0, 2, 4, 8, 16 px): every training camera's mask boundary moves
  along its normal by a smooth random displacement (white noise blurred by a Gaussian
  of ``max(8, 5 % of the image side)`` px, scaled so that its RMS over the mask's
  boundary pixels is the level): ``mask = sd + d > 0``, ``sd`` the mask's signed pixel
  distance. The trainer blacks out the image outside the mask (the colour target),
  fits the opacity to it (mask loss), draws its rays from it and carves the hull with
  it, so a grown mask brings background into the subject.
* ``video-camera-noise`` (σ = 0, 0.5, 1, 2, 4; label ``σ°/σcm``): every training
  camera turns about its centre by a random rotation of σ degrees per axis and its
  centre moves σ cm per axis (``annots.npy``; the held-out camera is exact): the rays
  of every training pixel.
* ``video-dropped-frames`` (0, 25, 50, 75 %): that share of the (frame, training
  camera) images is dropped, each frame keeping at least one camera: the dropped
  pair's mask is written empty, which the trainer reads as "the subject is not in this
  view" and leaves out (``VideoRays.skipped``; the hull leaves it out too). One seeded
  order of the pairs serves every level, so each level drops the previous one's pairs
  and more.
* ``video-fewer-frames`` (30, 15, 5, 1 training frames, evenly spaced; no file
  changes): ``TrainConfig.frames``. The scored frames stay the clip's; a frame the
  model has not seen has no appearance latent, so it is meshed and rendered with its
  own body and the latent of the nearest trained frame (Neural Body's novel-pose
  protocol uses a training frame's latent too): the unseen frames show the loss.

The levels are ordered by severity, the first being the clean clip. Every curve's first
level trains the same model (the clean clip, its training cameras, every frame), so it
is trained once (``points/video-clean/``) and shared. With the same seed every level of
a curve draws the same unit noise, scaled by the level, so a curve's points differ in
size only. Points are resumable (:mod:`eval.stress`): a finished point with the same
settings is read back, an interrupted training resumes from its checkpoint, and the
work folders (``work/<curve>/<level>/``: the copy and the run) are removed once the
point is written (``keep_work`` keeps them).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from recon.errors import FieldError, InputError

from .stress import FORMAT, check_mesh, curve_summary, noisy_mask, point_summary, read_point, write_point

__all__ = ["VideoStressConfig", "VIDEO_CURVES", "run_video_stress", "perturb_views", "perturb_pose_global",
           "perturb_pose_body", "perturb_mask_noise", "perturb_camera_noise", "perturb_dropped_frames",
           "perturb_fewer_frames", "PERTURBATION_RECORD"]

METHOD = "neuralbody"
#: The record each perturbed copy carries, written last (its presence means the copy is complete).
PERTURBATION_RECORD = "stress_perturbation.json"
_PARTIAL = ".stress_partial"  # present while a copy is being written
#: The version of this module's protocol, part of every point's settings.
PROTOCOL = 1


@dataclass(frozen=True)
class _Curve:
    levels: tuple
    unit: str
    label: Callable[[Any], str]
    integer: bool = False  # levels are counts
    descending: bool = False  # severity grows as the level falls (cameras, frames)


VIDEO_CURVES: dict[str, _Curve] = {
    "video-views": _Curve((4, 3, 2, 1), "training cameras", lambda v: f"{v} camera" + "s" * (v != 1), integer=True,
                          descending=True),
    "video-pose-global": _Curve((0, 1, 2, 5, 10), "σ of Rh (° per axis) / Th (cm per axis)",
                                lambda v: f"{v:g}°/{v:g}cm"),
    "video-pose-body": _Curve((0, 2, 5, 10, 20), "σ per joint angle (°), re-posed", lambda v: f"{v:g}°"),
    "video-mask-noise": _Curve((0, 2, 4, 8, 16), "RMS boundary displacement (px)", lambda v: f"{v:g} px"),
    "video-camera-noise": _Curve((0, 0.5, 1, 2, 4), "σ of rotation (° per axis) / centre (cm per axis)",
                                 lambda v: f"{v:g}°/{v:g}cm"),
    "video-dropped-frames": _Curve((0, 25, 50, 75), "% of (frame, camera) training images dropped",
                                   lambda v: f"{v:g} %"),
    "video-fewer-frames": _Curve((30, 15, 5, 1), "training frames", lambda v: f"{v} frame" + "s" * (v != 1),
                                 integer=True, descending=True),
}

#: ``quick``'s settings in place of the defaults (and each curve's first and last level
#: only, one scored frame, no Normal score).
QUICK = {"steps": 12, "rays_per_step": 128, "samples_per_ray": 16, "lr": 1e-2, "edge_px": 1, "resolution": 32,
         "calibration_resolution": 24, "samples": 8}


@dataclass
class VideoStressConfig:
    """Degradation curves of Neural Body trained on perturbed copies of a synthetic clip."""

    clip: Path = field(metadata={"help": "the clean clip (recon synth video: ZJU-MoCap layout with scans/)",
                                 "positional": True})
    curves: tuple[str, ...] = field(default=tuple(VIDEO_CURVES),
                                    metadata={"help": f"curves to run, of {', '.join(VIDEO_CURVES)}"})
    levels: tuple[str, ...] = field(
        default=(), metadata={"help": "levels of a curve instead of its defaults, as CURVE=L1,L2,... (the first "
                                      "the clean reference, then by severity)", "metavar": "CURVE=LEVELS"})
    steps: int = field(default=1500, metadata={"help": "training steps of every point"})
    config: str = field(default="cpu", metadata={"help": "named Neural Body model config (cpu or paper)"})
    rays_per_step: int = field(default=1024, metadata={"help": "training rays per step"})
    samples_per_ray: int = field(default=64, metadata={"help": "training samples per ray"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    edge_px: int = field(default=5, metadata={"help": "training rays leave out pixels this close to a mask's edge"})
    threads: int = field(default=2, metadata={"help": "torch CPU threads of training (0: torch's default)"})
    frames: tuple[int, ...] = field(
        default=(), metadata={"help": "frames scored (default: the first, middle and last of the clip)"})
    resolution: int = field(default=128, metadata={"help": "extraction resolution of the scored meshes"})
    calibration_resolution: int = field(default=64, metadata={"help": "extraction resolution while calibrating "
                                                                      "the density level"})
    view: Optional[int] = field(default=None, metadata={"help": "held-out camera rendered for PSNR (default: the "
                                                                "clip's first held-out camera; none if it has none)"})
    samples: int = field(default=64, metadata={"help": "samples per ray when rendering the held-out camera"})
    seed: int = field(default=0, metadata={"help": "seed of the perturbations and of training"})
    quick: bool = field(default=False, metadata={"help": "a check of about a minute on a tiny clip: each curve's "
                                                         "first and last level, 12 steps, one scored frame, 32^3"})
    keep_work: bool = field(default=False, metadata={"help": "keep each point's perturbed clip and training run"})

    def resolved(self) -> "VideoStressConfig":
        """The settings run: with ``quick``, :data:`QUICK`'s in place of those left at
        their defaults (a setting given explicitly wins)."""
        if not self.quick:
            return self
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        return dataclasses.replace(self, **{k: v for k, v in QUICK.items() if getattr(self, k) == defaults[k]})


# --------------------------------------------------------------------------------------
# The clip
# --------------------------------------------------------------------------------------


@dataclass
class _Clip:
    root: Path
    video: Any  # recon.video_set.VideoSet: every frame and camera
    train_views: list[int]
    test_views: list[int]

    @property
    def frames(self) -> int:
        return len(self.video.ims)


def _open_clip(src: Path) -> _Clip:
    from recon.video_set import read_video_set

    src = Path(os.path.abspath(src))  # absolute, symlinks kept: a copy's linked files stay under it
    if not src.is_dir():
        raise InputError(f"clip {src}: no such folder (expected a clip of recon synth video: annots.npy, images, "
                         f"masks, vertices/, params/ and scans/)")
    if not (src / "annots.npy").is_file():
        raise InputError(f"clip {src}: no annots.npy (expected the ZJU-MoCap layout that recon synth video writes)")
    video = read_video_set(src)
    cams = list(range(len(video.cameras)))
    train, test = cams, []
    splits = src / "splits.json"
    if splits.is_file():
        try:
            rec = json.loads(splits.read_text(encoding="utf-8"))
            train = [int(v) for v in rec["train_views"]]
            test = [int(v) for v in rec.get("test_views", [c for c in cams if c not in train])]
        except (ValueError, KeyError, TypeError) as e:
            raise InputError(f"{splits}: expected a JSON record with train_views ({e})") from None
    bad = [v for v in train + test if v not in cams]
    if bad or not train:
        raise InputError(f"{splits}: train_views and test_views must be cameras in 0..{len(cams) - 1}, got "
                         f"{train} and {test}")
    return _Clip(src, video, train, test)


def _start_copy(src: Path, dst: Path, changed: set[Path]) -> None:
    """``dst`` as a copy of ``src`` in progress: every file linked but ``changed`` (paths
    under ``src``), which the writer writes. A previous copy (complete or not) is removed;
    any other existing folder is refused."""
    src, dst = Path(os.path.abspath(src)), Path(dst)
    if dst.resolve() == src.resolve() or src.resolve() in dst.resolve().parents:
        raise InputError(f"dst {dst}: inside the clip {src}; expected a folder outside it")
    if dst.exists():
        if not ((dst / PERTURBATION_RECORD).is_file() or (dst / _PARTIAL).is_file()):
            raise InputError(f"dst {dst}: exists and is not a perturbed clip (no {PERTURBATION_RECORD}); expected a "
                             f"new folder")
        shutil.rmtree(dst)
    if not dst.parent.is_dir():
        raise InputError(f"dst {dst}: its parent {dst.parent} does not exist")
    dst.mkdir()
    (dst / _PARTIAL).write_text("")
    skip = {Path(os.path.abspath(p)) for p in changed}
    for dirpath, _dirs, filenames in os.walk(src):
        here = Path(dirpath)
        out = dst / here.relative_to(src)
        out.mkdir(exist_ok=True)
        for name in filenames:
            path = here / name
            if path in skip or (here == src and name in (PERTURBATION_RECORD, _PARTIAL)):
                continue
            _link(path, out / name)


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system (or no hard links there): a symlink
        os.symlink(os.path.abspath(src), dst)


def _finish_copy(dst: Path, record: dict) -> dict:
    from recon.io import write_json

    write_json(record, Path(dst) / PERTURBATION_RECORD, force=True)
    (Path(dst) / _PARTIAL).unlink()
    return record


def _save_npy(path: Path, value) -> None:
    from recon.io import atomic_write

    atomic_write(path, lambda fh: np.save(fh, value, allow_pickle=value.dtype == object), force=True,
                 suffixes=(".npy",))


def _save_mask(path: Path, mask: np.ndarray) -> None:
    import cv2

    from recon.io import atomic_write

    ok, buf = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    if not ok:
        raise InputError(f"mask {path}: OpenCV could not encode it as PNG")
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: fh.write(buf.tobytes()), force=True, suffixes=(".png",))


def _params(clip: _Clip, f: int) -> tuple[Path, dict]:
    from recon.camera_io import safe_load_npy

    path = clip.root / "params" / f"{clip.video.number(f)}.npy"
    data = safe_load_npy(path)
    if not isinstance(data, dict):
        raise InputError(f"params {path}: expected a dict with Rh and Th, got {type(data).__name__}")
    return path, dict(data)


def _rel(clip: _Clip, path: Path) -> Path:
    return Path(os.path.abspath(path)).relative_to(clip.root)


def _level(curve: str, level) -> float:
    try:
        value = float(level)
    except (TypeError, ValueError):
        raise InputError(f"level of {curve}: expected a number, got {level!r}") from None
    if not math.isfinite(value) or value < 0:
        raise InputError(f"level of {curve}: expected a finite number >= 0, got {level!r}")
    return value


def _count(curve: str, level, most: int, what: str) -> int:
    value = _level(curve, level)
    if value != int(value) or not 1 <= value <= most:
        raise InputError(f"level of {curve}: expected a whole number of {what} in 1..{most}, got {level!r}")
    return int(value)


def _rng(seed: int, curve: str, *keys: int) -> np.random.Generator:
    import zlib

    return np.random.default_rng([int(seed), zlib.crc32(curve.encode()), *map(int, keys)])


def _spread(n: int, k: int) -> list[int]:
    """``k`` of ``range(n)`` evenly spaced, the first included (halves round up)."""
    return sorted({int(i * n / k + 0.5) % n for i in range(k)})


def _rms(values) -> float:
    a = np.asarray(values, np.float64).ravel()
    return float(np.sqrt(np.mean(a**2))) if a.size else 0.0


# --------------------------------------------------------------------------------------
# Perturbations: perturb_<kind>(src, dst, level, seed) -> record
# --------------------------------------------------------------------------------------


def perturb_views(src: Path, dst: Path, level, seed: int = 0) -> dict:
    """A copy training on ``level`` of the clip's training cameras, evenly spaced (the
    first kept): its ``splits.json`` lists them; no image changes."""
    from recon.io import write_json

    clip = _open_clip(src)
    k = _count("video-views", level, len(clip.train_views), "training cameras of the clip")
    views = [clip.train_views[i] for i in _spread(len(clip.train_views), k)]
    splits = clip.root / "splits.json"
    _start_copy(clip.root, dst, {splits})
    rec = json.loads(splits.read_text(encoding="utf-8")) if splits.is_file() else {}
    write_json({**rec, "train_views": views, "test_views": clip.test_views}, Path(dst) / "splits.json", force=True)
    return _finish_copy(dst, {"curve": "video-views", "level": k, "seed": seed, "train_views": views,
                              "train_frames": None, "clip_train_views": clip.train_views})


def perturb_fewer_frames(src: Path, dst: Path, level, seed: int = 0) -> dict:
    """A copy training on ``level`` of the clip's frames, evenly spaced (the first
    kept); no file changes (the trainer's ``frames``)."""
    clip = _open_clip(src)
    k = _count("video-fewer-frames", level, clip.frames, "frames of the clip")
    _start_copy(clip.root, dst, set())
    return _finish_copy(dst, {"curve": "video-fewer-frames", "level": k, "seed": seed,
                              "train_views": clip.train_views, "train_frames": _spread(clip.frames, k)})


def perturb_pose_global(src: Path, dst: Path, level, seed: int = 0) -> dict:
    """Every frame's ``Rh`` turned by a random rotation of ``level`` degrees per axis and
    ``Th`` moved by ``level`` cm per axis; its vertices moved with them."""
    from scipy.spatial.transform import Rotation

    curve = "video-pose-global"
    sigma = _level(curve, level)
    clip = _open_clip(src)
    params = [_params(clip, f) for f in range(clip.frames)]
    verts = [clip.root / "vertices" / f"{clip.video.number(f)}.npy" for f in range(clip.frames)]
    _start_copy(clip.root, dst, ({p for p, _ in params} | set(verts)) if sigma else set())  # level 0: all links
    rows = []
    for f, ((ppath, data), vpath) in enumerate(zip(params, verts)):
        rng = _rng(seed, curve, f)
        drot, dtrans = rng.standard_normal(3) * sigma, rng.standard_normal(3) * sigma  # degrees, cm
        Rh, Th = clip.video.pose(f)
        R = Rotation.from_rotvec(Rh).as_matrix()
        R2 = Rotation.from_rotvec(np.radians(drot)).as_matrix() @ R
        Th2 = Th + dtrans / 100.0
        v = clip.video.vertices(f).astype(np.float64)
        v2 = ((v - Th) @ R) @ R2.T + Th2  # the body-frame shape is unchanged
        if sigma:
            data = {**data, "Rh": Rotation.from_matrix(R2).as_rotvec()[None], "Th": Th2[None]}
            _save_npy(Path(dst) / _rel(clip, ppath), np.array(data, dtype=object))
            _save_npy(Path(dst) / _rel(clip, vpath), v2.astype(np.float32))
        rows.append({"frame": f, "rotation_deg": drot.tolist(), "translation_cm": dtrans.tolist()})
    return _finish_copy(dst, {
        "curve": curve, "level": level, "seed": seed, "train_views": clip.train_views, "train_frames": None,
        "rotation_rms_deg": _rms([r["rotation_deg"] for r in rows]),
        "translation_rms_cm": _rms([r["translation_cm"] for r in rows]), "frames": rows})


def _skeletal_joints() -> list[str]:
    from recon.body import ANNY_BONE_NAMES, JOINT_LIMITS

    return [b for base in JOINT_LIMITS for b in ((f"{base}.L", f"{base}.R") if f"{base}.L" in ANNY_BONE_NAMES
                                                  else (base,))]


def perturb_pose_body(src: Path, dst: Path, level, seed: int = 0) -> dict:
    """Every frame's body re-posed with N(0, ``level``²) degrees on each anatomical angle
    of the skeletal joints (module doc); ``Rh``, ``Th`` and the root joint unchanged."""
    from recon.body import ANNY_BONE_NAMES, PHENOTYPE_NAMES, AnnyBody, Phenotype, Pose, joint_angles, joint_rotation
    from scipy.spatial.transform import Rotation

    curve = "video-pose-body"
    sigma = _level(curve, level)
    clip = _open_clip(src)
    params = [_params(clip, f) for f in range(clip.frames)]
    for path, data in params:
        if "anny_poses" not in data or "anny_phenotype" not in data:
            raise InputError(f"params {path}: no anny_poses and anny_phenotype; {curve} re-poses the body model "
                             f"and needs a clip of recon synth video")
    verts = [clip.root / "vertices" / f"{clip.video.number(f)}.npy" for f in range(clip.frames)]
    joints = _skeletal_joints()
    body = AnnyBody()
    _start_copy(clip.root, dst, ({p for p, _ in params} | set(verts)) if sigma else set())  # level 0: all links
    rows = []
    for f, ((ppath, data), vpath) in enumerate(zip(params, verts)):
        if not sigma:
            rows.append({"frame": f, "angle_rms_deg": 0.0, "vertex_shift_cm": 0.0})
            continue
        poses = np.asarray(data["anny_poses"], np.float64).reshape(-1, 3)
        if len(poses) != len(ANNY_BONE_NAMES):
            raise InputError(f"params {ppath}: anny_poses holds {len(poses)} rotations, expected "
                             f"{len(ANNY_BONE_NAMES)} (recon.body's bones)")
        phenotype = Phenotype.from_dict(dict(zip(PHENOTYPE_NAMES, np.asarray(data["anny_phenotype"]).ravel())))
        clean = Pose({b: poses[i] for i, b in enumerate(ANNY_BONE_NAMES)})
        noise = _rng(seed, curve, f).standard_normal((len(joints), 3)) * sigma
        noisy = clean.updated({b: joint_rotation(b, joint_angles(clean, b) + d) for b, d in zip(joints, noise)})
        a, b = body.pose(phenotype, clean), body.pose(phenotype, noisy)
        canonical = b.vertices.astype(np.float64) + (a.joint("root") - b.joint("root"))
        Rh, Th = clip.video.pose(f)
        v2 = canonical @ Rotation.from_rotvec(Rh).as_matrix().T + Th
        v = clip.video.vertices(f).astype(np.float64)
        new_poses = np.concatenate([noisy.rotations.get(n, np.zeros(3)) for n in ANNY_BONE_NAMES])
        _save_npy(Path(dst) / _rel(clip, ppath), np.array({**data, "anny_poses": new_poses[None]}, dtype=object))
        _save_npy(Path(dst) / _rel(clip, vpath), v2.astype(np.float32))
        rows.append({"frame": f, "angle_rms_deg": _rms(noise),
                     "vertex_shift_cm": float(np.linalg.norm(v2 - v, axis=1).mean() * 100)})
    return _finish_copy(dst, {
        "curve": curve, "level": level, "seed": seed, "train_views": clip.train_views, "train_frames": None,
        "joints": joints, "angle_rms_deg": _rms([r["angle_rms_deg"] for r in rows]),
        "vertex_shift_cm": float(np.mean([r["vertex_shift_cm"] for r in rows])), "frames": rows})


def perturb_mask_noise(src: Path, dst: Path, level, seed: int = 0) -> dict:
    """Every training camera's mask boundary moved by a smooth random displacement whose
    RMS over the boundary is ``level`` px (module doc); other cameras' masks unchanged."""
    curve = "video-mask-noise"
    amplitude = _level(curve, level)
    clip = _open_clip(src)
    pairs = [(f, v) for f in range(clip.frames) for v in clip.train_views]
    paths = {pair: clip.video.mask_path(*pair) for pair in pairs}
    _start_copy(clip.root, dst, set(paths.values()) if amplitude else set())  # level 0: all links
    rows = []
    for (f, v), path in paths.items():
        mask = clip.video.mask(f, v, undistort=False)
        new, shown = noisy_mask(mask, amplitude, _rng(seed, curve, f, v))
        if amplitude:
            _save_mask(Path(dst) / _rel(clip, path), new)
        rows.append({"frame": f, "camera": v, "boundary_rms_px": shown, "pixels": int(mask.sum()),
                     "pixels_after": int(new.sum())})
    return _finish_copy(dst, {"curve": curve, "level": level, "seed": seed, "train_views": clip.train_views,
                              "train_frames": None, "masks": rows})


def perturb_camera_noise(src: Path, dst: Path, level, seed: int = 0) -> dict:
    """Every training camera turned about its centre by a random rotation of ``level``
    degrees per axis and its centre moved ``level`` cm per axis (``annots.npy``)."""
    from recon.camera_io import read_zju_annots, write_zju_annots
    from scipy.spatial.transform import Rotation

    curve = "video-camera-noise"
    sigma = _level(curve, level)
    clip = _open_clip(src)
    _, ims, _ = read_zju_annots(clip.root / "annots.npy")
    _start_copy(clip.root, dst, {clip.root / "annots.npy"} if sigma else set())  # level 0: all links
    cams, rows = list(clip.video.cameras), []
    for v in clip.train_views:
        rng = _rng(seed, curve, v)
        drot, dcentre = rng.standard_normal(3) * sigma, rng.standard_normal(3) * sigma  # degrees, cm
        cam = cams[v]
        R2 = Rotation.from_rotvec(np.radians(drot)).as_matrix() @ np.asarray(cam.R, np.float64)
        centre = np.asarray(cam.center, np.float64) + dcentre / 100.0
        cams[v] = dataclasses.replace(cam, R=R2, t=-R2 @ centre)
        rows.append({"camera": v, "rotation_deg": drot.tolist(), "centre_cm": dcentre.tolist()})
    if sigma:
        write_zju_annots(Path(dst) / "annots.npy", cams, ims, force=True)
    return _finish_copy(dst, {
        "curve": curve, "level": level, "seed": seed, "train_views": clip.train_views, "train_frames": None,
        "rotation_rms_deg": _rms([r["rotation_deg"] for r in rows]),
        "centre_rms_cm": _rms([r["centre_cm"] for r in rows]), "cameras": rows})


def perturb_dropped_frames(src: Path, dst: Path, level, seed: int = 0) -> dict:
    """``level`` % of the (frame, training camera) images dropped (their masks written
    empty), every frame keeping at least one camera."""
    curve = "video-dropped-frames"
    share = _level(curve, level)
    clip = _open_clip(src)
    most = 100.0 * (len(clip.train_views) - 1) / len(clip.train_views)
    if share > most + 1e-9:
        raise InputError(f"level of {curve}: expected a share in 0..{most:g} % (every frame keeps one of the clip's "
                         f"{len(clip.train_views)} training cameras), got {level!r}")
    pairs = [(f, v) for f in range(clip.frames) for v in clip.train_views]
    order = [pairs[i] for i in _rng(seed, curve).permutation(len(pairs))]
    want = min(int(round(share / 100.0 * len(pairs))), clip.frames * (len(clip.train_views) - 1))
    left = {f: len(clip.train_views) for f in range(clip.frames)}
    dropped = []
    for f, v in order:
        if len(dropped) == want:
            break
        if left[f] > 1:
            dropped.append((f, v))
            left[f] -= 1
    paths = {pair: clip.video.mask_path(*pair) for pair in dropped}
    _start_copy(clip.root, dst, set(paths.values()))
    for (f, v), path in paths.items():
        cam = clip.video.cameras[v]
        _save_mask(Path(dst) / _rel(clip, path), np.zeros((cam.height, cam.width), bool))
    return _finish_copy(dst, {"curve": curve, "level": level, "seed": seed, "train_views": clip.train_views,
                              "train_frames": None, "images": len(pairs), "dropped": sorted(map(list, dropped)),
                              "dropped_share": len(dropped) / len(pairs)})


PERTURB = {"video-views": perturb_views, "video-pose-global": perturb_pose_global,
           "video-pose-body": perturb_pose_body, "video-mask-noise": perturb_mask_noise,
           "video-camera-noise": perturb_camera_noise, "video-dropped-frames": perturb_dropped_frames,
           "video-fewer-frames": perturb_fewer_frames}


# --------------------------------------------------------------------------------------
# Settings and checks
# --------------------------------------------------------------------------------------


def _number(text: str):
    """A level given as text: a whole number as an int (``2.0`` names the same point as ``2``)."""
    value = float(text)
    return int(value) if value.is_integer() else value


def _curve_levels(cfg: VideoStressConfig, clip: _Clip) -> dict[str, list]:
    """Each chosen curve's levels, checked: the overrides of ``cfg.levels`` or the
    defaults (counts above the clip's capped at it), ``quick``: the first and last."""
    unknown = [c for c in cfg.curves if c not in VIDEO_CURVES]
    if unknown or not cfg.curves:
        raise InputError(f"curves: expected some of {', '.join(VIDEO_CURVES)}, got {unknown or 'none'}")
    given: dict[str, list] = {}
    for item in cfg.levels:
        name, sep, values = str(item).partition("=")
        if not sep or name not in VIDEO_CURVES:
            raise InputError(f"levels {item!r}: expected CURVE=L1,L2,... with CURVE one of {', '.join(VIDEO_CURVES)}")
        if name not in cfg.curves:
            raise InputError(f"levels {item!r}: curve {name} is not among the curves run ({', '.join(cfg.curves)})")
        try:
            given[name] = [_number(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise InputError(f"levels {item!r}: expected comma-separated numbers after {name}=") from None
    limits = {"video-views": len(clip.train_views), "video-fewer-frames": clip.frames}
    out = {}
    for name in cfg.curves:
        spec = VIDEO_CURVES[name]
        if name in given:
            levels = given[name]
        elif name in limits:  # the defaults, within the clip
            levels = sorted({min(v, limits[name]) for v in spec.levels}, reverse=True)
        else:
            levels = list(spec.levels)
        _check_levels(name, levels, clip, limits.get(name))
        out[name] = [levels[0], levels[-1]] if cfg.quick and len(levels) > 1 else levels
    return out


def _check_levels(name: str, levels: list, clip: _Clip, limit: Optional[int]) -> None:
    spec = VIDEO_CURVES[name]
    if len(levels) < 1:
        raise InputError(f"levels of {name}: expected at least one level, got none")
    for v in levels:
        if spec.integer:
            _count(name, v, limit, "training cameras of the clip" if name == "video-views" else "frames of the clip")
        else:
            _level(name, v)
    steps = np.diff(np.asarray(levels, np.float64))
    if (steps >= 0).any() if spec.descending else (steps <= 0).any():
        order = "falling (the clean reference first)" if spec.descending else "rising from 0 (the clean reference)"
        raise InputError(f"levels of {name}: expected strictly {order}, got {levels}")
    if spec.descending and levels[0] != limit:
        raise InputError(f"levels of {name}: expected the first to be the clean reference, the clip's {limit}, "
                         f"got {levels[0]}")
    if not spec.descending and levels[0] != 0:
        raise InputError(f"levels of {name}: expected the first to be 0 (the clean reference), got {levels[0]}")
    if name == "video-dropped-frames":
        most = 100.0 * (len(clip.train_views) - 1) / len(clip.train_views)
        if levels[-1] > most + 1e-9:
            raise InputError(f"levels of {name}: expected shares up to {most:g} % (every frame keeps one of the "
                             f"clip's {len(clip.train_views)} training cameras), got {levels[-1]}")


def _check(cfg: VideoStressConfig, clip: _Clip) -> tuple[list[int], Optional[int]]:
    """The scored frames and the held-out camera, after checking every setting."""
    _method().named_config(cfg.config)  # an unknown name is refused by name
    for name in ("steps", "rays_per_step", "samples_per_ray", "resolution", "calibration_resolution", "samples"):
        value = getattr(cfg, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < (2 if name != "steps" else 1):
            raise InputError(f"{name}: expected a positive integer, got {value!r}")
    for name in ("threads", "seed", "edge_px"):
        value = getattr(cfg, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InputError(f"{name}: expected an integer >= 0, got {value!r}")
    if not (isinstance(cfg.lr, (int, float)) and math.isfinite(cfg.lr) and cfg.lr > 0):
        raise InputError(f"lr: expected a positive learning rate, got {cfg.lr!r}")
    n = clip.frames
    frames = [int(f) for f in cfg.frames] or sorted({0, n // 2, n - 1})
    if cfg.quick and not cfg.frames:
        frames = frames[:1]
    bad = [f for f in frames if not 0 <= f < n]
    if bad or len(set(frames)) != len(frames):
        raise InputError(f"frames: expected distinct frames of the clip in 0..{n - 1}, got {list(cfg.frames)}")
    for f in frames:
        gt = clip.root / "scans" / f"{clip.video.number(f)}.ply"
        if not gt.is_file():
            raise InputError(f"scan {gt}: no GT scan for frame {f} (expected a clip from recon synth video)")
    view = cfg.view
    if view is None:
        view = clip.test_views[0] if clip.test_views else None
    elif not 0 <= view < len(clip.video.cameras) or view in clip.train_views:
        raise InputError(f"view: expected a held-out camera of the clip (0..{len(clip.video.cameras) - 1}, not a "
                         f"training camera {clip.train_views}), got {view}")
    return frames, view


def _eval_config(cfg: VideoStressConfig):
    from .metrics import EvalConfig

    # the volumetric IoU is no score of a stress point; quick skips the Normal (4 renders at 512^2)
    return EvalConfig(samples=10_000, iou=False, normal=False) if cfg.quick else EvalConfig(iou=False)


def _settings(cfg: VideoStressConfig, clip: _Clip, frames: list[int], view: Optional[int]) -> dict:
    """What decides a point's figures, but its curve and level."""
    from .metrics import DEFINITION_VERSION

    synth = clip.root / "synth.json"
    record = json.loads(synth.read_text(encoding="utf-8")) if synth.is_file() else None
    settings = {
        # a synthetic clip is its synthesis record (deterministic: the same clip in any
        # checkout); any other clip is its folder
        "format": FORMAT, "protocol": PROTOCOL, "method": METHOD,
        "clip": None if record is not None else str(clip.root.resolve()), "clip_record": record,
        "seed": cfg.seed,
        "train": {"steps": cfg.steps, "config": cfg.config, "rays_per_step": cfg.rays_per_step,
                  "samples_per_ray": cfg.samples_per_ray, "lr": cfg.lr, "edge_px": cfg.edge_px},
        "score": {"frames": frames, "resolution": cfg.resolution, "calibration_resolution": cfg.calibration_resolution,
                  "view": view, "samples": cfg.samples, "metrics_definition": DEFINITION_VERSION,
                  "eval": _eval_config(cfg).to_dict()},
    }
    return json.loads(json.dumps(settings))  # as a point file holds them (lists, not tuples)


def _method():
    from recon.methods import load_method

    return load_method(METHOD, "video")


def _train_config_class():
    from recon.methods import METHODS

    module, _, name = METHODS[METHOD].train_command.partition(":")
    return getattr(importlib.import_module(module), name)


# --------------------------------------------------------------------------------------
# One point
# --------------------------------------------------------------------------------------


def _train(train_cfg) -> dict:
    """Train (the one place a point trains; tests count its calls)."""
    return _method().train(train_cfg)


def _train_run(cfg: VideoStressConfig, data: Path, run: Path, views: list[int], frames: Optional[list[int]],
               progress: bool) -> float:
    """Train (or resume) the run of one point; its training seconds."""
    from recon.train import TrainerConfig

    TrainConfig = _train_config_class()

    def config(resume: bool, force: bool):
        trainer = TrainerConfig(output=run, steps=cfg.steps, batch_size=1, seed=cfg.seed, threads=cfg.threads,
                                log_every=min(10, cfg.steps), val_every=cfg.steps,
                                checkpoint_every=min(250, cfg.steps), progress=progress, resume=resume, force=force)
        tc = TrainConfig(data=data, trainer=trainer, config=cfg.config, frames=tuple(frames or ()),
                         views=tuple(views), samples_per_ray=cfg.samples_per_ray, lr=cfg.lr)
        tc.rays.rays_per_step, tc.rays.edge_px = cfg.rays_per_step, cfg.edge_px
        return tc

    run.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if (run / "checkpoint.pt").is_file():
        try:
            _train(config(resume=True, force=False))  # an interrupted point goes on where it stopped
            return time.perf_counter() - t0
        except InputError:  # a run of other settings: start over
            pass
    _train(config(resume=False, force=run.is_dir() and any(run.iterdir())))
    return time.perf_counter() - t0


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _failure(e: Exception) -> str:
    """``"refused"`` for the method rejecting its (perturbed) input by name, else ``"crash"``."""
    return "refused" if isinstance(e, InputError) else "crash"


def _error(stage: str, e: Exception) -> str:
    text = str(e).strip().splitlines()
    return f"{stage}: {type(e).__name__}: {text[0] if text else ''}"[:300]


def _score(cfg: VideoStressConfig, clip: _Clip, run: Path, frames: list[int], view: Optional[int],
           metrics) -> tuple[list[dict], dict]:
    """Calibrate the run's model, mesh and score ``frames``: (item rows, point extras)."""
    from recon.extract import ExtractConfig
    from recon.io import read_mesh
    from recon.pipeline import field_to_mesh
    from recon.post import PostConfig
    from recon.video_set import read_trained_video, read_video_set

    from .image_scores import image_scores
    from .metrics import evaluate_meshes

    method = _method()
    rec = method.load(run / "model.safetensors")
    trained = list(rec.info["video_frames"])
    train_video = read_trained_video(rec.info)
    # every frame of the copy (unseen ones too) through the trained cameras, and through every camera
    seen = read_video_set(train_video.root, None, train_video.views)
    every = read_video_set(train_video.root)
    nearest = {f: min(trained, key=lambda g: (abs(g - f), g)) for f in frames}
    t0 = time.perf_counter()
    cal = rec.calibrate_level(train_video, [nearest[frames[0]]], resolution=cfg.calibration_resolution)
    rec.save(run / "calibrated.safetensors")
    extras = {"density_level": cal["best"]["level"], "silhouette_iou": cal["best"]["silhouette_iou"],
              "calibrate_seconds": time.perf_counter() - t0, "trained_frames": trained,
              "trained_views": list(train_video.views)}
    post = PostConfig(keep_largest=True)
    rows = []
    for f in frames:
        g = nearest[f]
        row: dict[str, Any] = {"frame": f, "seen": f in trained, "latent_frame": g, "failure": None}
        latent = None if f in trained else g  # an unseen frame: its own body, the nearest trained frame's latent
        try:
            t1 = time.perf_counter()
            try:
                mesh = field_to_mesh(rec.field(seen, f, latent_frame=latent),
                                     ExtractConfig(resolution=cfg.resolution, progress=False), post, colors=False).mesh
            except FieldError as e:  # the field has no surface at its level
                mesh, row["error"] = None, _error("mesh", e)
            row["seconds"] = time.perf_counter() - t1
            row["failure"] = check_mesh(mesh)
            if row["failure"] is None:
                m = evaluate_meshes(mesh, read_mesh(clip.root / "scans" / f"{clip.video.number(f)}.ply"), metrics)
                row.update(chamfer_cm=m.chamfer_cm, p2s_cm=m.p2s_cm, normal=m.normal,
                           fscore_1cm=m.fscore.get(1.0), faces=len(mesh.faces))
                if view is not None:
                    r = rec.render(every, f, view, samples=cfg.samples, latent_frame=latent)
                    truth = clip.video.image(f, view) * clip.video.mask(f, view)[..., None]
                    row["psnr_db"] = image_scores(r["rgb"], truth, r["box"])["psnr_image"]
        except Exception as e:  # noqa: BLE001 - a crash is the point's finding, recorded with its message
            row.update(failure=_failure(e), error=_error("score", e))
        rows.append({k: _finite(v) for k, v in row.items()})
    return rows, extras


def _compute_point(cfg: VideoStressConfig, clip: _Clip, curve: Optional[str], level, work: Path,
                   frames: list[int], view: Optional[int], metrics, progress: bool) -> tuple[list[dict], dict]:
    """Perturb (``curve`` None: the clean clip), train, calibrate, score."""
    extras: dict[str, Any] = {}
    failed = lambda stage, e: [{"frame": f, "failure": _failure(e), "error": _error(stage, e)} for f in frames]
    work.mkdir(parents=True, exist_ok=True)
    if curve is None:
        data, views, train_frames = clip.root, clip.train_views, None
        extras["perturbation"] = {"curve": None, "clean": True}
    else:
        try:
            record = PERTURB[curve](clip.root, work / "clip", level, cfg.seed)
        except Exception as e:  # noqa: BLE001 - a copy that could not be made crashes every item of the point
            return [{"frame": f, "failure": "crash", "error": _error("perturb", e)} for f in frames], extras
        data, views, train_frames = work / "clip", record["train_views"], record["train_frames"]
        extras["perturbation"] = {k: v for k, v in record.items() if k not in ("frames", "masks", "cameras")}
    try:
        extras["train_seconds"] = _train_run(cfg, data, work / "run", views, train_frames, progress)
    except Exception as e:  # noqa: BLE001 - a training that crashed (or refused its input) fails every item
        return failed("train", e), extras
    try:
        rows, more = _score(cfg, clip, work / "run", frames, view, metrics)
    except Exception as e:  # noqa: BLE001 - the calibration failed: no frame can be meshed
        return failed("calibrate", e), extras
    return rows, {**extras, **more}


def _remove_work(work: Path, top: Path) -> None:
    """Remove a point's work folder, then its parents up to ``top`` while they are empty."""
    shutil.rmtree(work, ignore_errors=True)
    for folder in [work.parent, *work.parent.parents]:
        if folder != top and top not in folder.parents:
            break
        try:
            folder.rmdir()
        except OSError:  # not empty
            break


def _is_clean(curve: str, level, clip: _Clip) -> bool:
    if curve == "video-views":
        return int(level) == len(clip.train_views)
    if curve == "video-fewer-frames":
        return int(level) == clip.frames
    return float(level) == 0


def _report(point: dict, seconds: float) -> None:
    fmt = lambda v, d=2: "–" if v is None else f"{v:.{d}f}"
    failed = sum(point["failures"].values())
    print(f"{point['curve']} {point['label']}: Chamfer {fmt(point.get('chamfer_cm'))} cm, P2S "
          f"{fmt(point.get('p2s_cm'))} cm, PSNR {fmt(point.get('psnr_db'))} dB, {failed} of {point['items']} "
          f"failed ({seconds:.0f} s)", flush=True)


def run_video_stress(cfg: VideoStressConfig, root: Path, *, progress: bool = True) -> list[dict]:
    """Every chosen curve of ``cfg`` (resolved with ``quick``), each point read back from
    ``root/points`` when a finished one has the same settings, else computed (see the
    module doc) and written there; work folders under ``root/work``. Returns one
    :func:`eval.stress.curve_summary` record a curve (method ``neuralbody``)."""
    cfg = cfg.resolved()
    clip = _open_clip(cfg.clip)
    levels = _curve_levels(cfg, clip)
    frames, view = _check(cfg, clip)
    metrics = _eval_config(cfg)
    common = _settings(cfg, clip, frames, view)
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    clean: Optional[dict] = None

    def clean_point() -> dict:
        nonlocal clean
        settings = {**common, "curve": "video-clean", "level": "reference"}
        if clean is None:
            clean = read_point(root, "video-clean", METHOD, "reference", settings)
        if clean is None:
            t0 = time.perf_counter()
            work = root / "work" / "video-clean"
            rows, extras = _compute_point(cfg, clip, None, None, work, frames, view, metrics, progress)
            clean = {**point_summary("video-clean", METHOD, "reference", "clean", rows), **extras,
                     "seconds": time.perf_counter() - t0}
            write_point(root, clean, settings)
            if not cfg.keep_work:
                _remove_work(work, root / "work")
        return clean

    curves = []
    for curve, curve_levels in levels.items():
        spec = VIDEO_CURVES[curve]
        points = []
        for level in curve_levels:
            settings = {**common, "curve": curve, "level": level}
            point = read_point(root, curve, METHOD, level, settings)
            if point is not None:
                point.pop("settings", None)
            else:
                t0 = time.perf_counter()
                if _is_clean(curve, level, clip):
                    point = {**clean_point(), "curve": curve, "level": level, "label": spec.label(level),
                             "shared_reference": True}
                else:
                    work = root / "work" / curve / str(level)
                    rows, extras = _compute_point(cfg, clip, curve, level, work, frames, view, metrics, progress)
                    point = {**point_summary(curve, METHOD, level, spec.label(level), rows), **extras,
                             "seconds": time.perf_counter() - t0}
                    if not cfg.keep_work:
                        _remove_work(work, root / "work")
                point.pop("settings", None)
                write_point(root, point, settings)
                if progress:
                    _report(point, time.perf_counter() - t0)
            points.append(point)
        curves.append(curve_summary(curve, METHOD, spec.unit, points))
    return curves
