"""``recon synth video``: a synthetic multi-view video in the ZJU-MoCap layout.

One clothed subject (a random scan spec) walks for ``frames`` frames (the walk cycle
of :mod:`recon.body`, turning by ``turn_deg`` and advancing ``advance_m`` over the
clip), seen by a ring of static pinhole cameras. Layout (as ZJU-MoCap's, so the
same reader loads a real download)::

    DIR/annots.npy                 {"cams": {K, D, R, T (millimetres)}, "ims": [{"ims": [...]}]}
    DIR/Camera_B<c>/<frame>.jpg    RGB, one folder per camera (c from 1)
    DIR/mask/Camera_B<c>/<frame>.png   255 = subject
    DIR/vertices/<frame>.npy       posed body vertices (V, 3), world metres
    DIR/params/<frame>.npy         {"Rh": (1, 3) axis-angle, "Th": (1, 3) m, "anny_poses": (1, 3J), "anny_phenotype": (1, P)}
    DIR/scans/<frame>.ply          the clothed GT scan of the frame (world metres)
    DIR/flags/<frame>.json         cameras that miss part of the subject (also warned)
    DIR/splits.json                training and held-out camera indices, body model, conventions, flags

``vertices = canonical @ R(Rh)^T + Th`` as in Neural Body, where ``canonical`` is the
body posed at the origin. The body model is anny (not SMPL): ``anny_poses`` holds
anny's bone rotations (axis-angle, in :data:`recon.body` order) and ``anny_phenotype``
its phenotype, under names no SMPL reader takes for its own ``poses`` / ``shapes``.
A frame is complete once its ``params`` file exists (written last), so a resumed run
redoes only unfinished frames; ``annots.npy`` is written when all frames are done.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recon.camera import PinholeCamera, ring_rig
from recon.errors import InputError, Interrupted
from recon.parallel import ExecutorConfig, run_jobs

__all__ = ["VideoConfig", "write_video_set", "camera_folder"]


@dataclass
class VideoConfig:
    """A synthetic multi-view video (ZJU-MoCap layout)."""

    frames: int = field(default=30, metadata={"help": "number of frames (one walk cycle)"})
    views: int = field(default=8, metadata={"help": "cameras on the ring"})
    train_views: int = field(default=4, metadata={"help": "evenly spaced training cameras; the rest are held out"})
    resolution: int = field(default=1024, metadata={"help": "image width = height (ZJU-MoCap: 1024)"})
    radius: float = field(default=3.0, metadata={"help": "camera ring radius in metres"})
    camera_height: float = field(default=1.2, metadata={"help": "camera height in metres"})
    turn_deg: float = field(default=90.0, metadata={"help": "the subject turns by this much over the clip"})
    advance_m: float = field(default=0.4, metadata={"help": "the subject advances this far over the clip"})
    seed: int = field(default=0, metadata={"help": "seed of the subject, lighting and backgrounds"})
    tiny: bool = field(default=False, metadata={"help": "coarse garments (fast; for tests and demos)"})
    workers: int = field(default=2, metadata={"help": "worker processes"})

    def validate(self) -> None:
        if self.frames < 1:
            raise InputError(f"frames: expected at least 1, got {self.frames}")
        if self.views < 1 or not 1 <= self.train_views <= self.views:
            raise InputError(f"train_views: expected 1 <= train_views <= views, got {self.train_views} of {self.views}")
        if self.resolution < 16:
            raise InputError(f"resolution: expected at least 16 pixels, got {self.resolution}")
        if self.radius <= 1.0:
            raise InputError(f"radius: expected more than 1 m so the cameras stay outside the subject, got {self.radius}")
        if self.workers < 1:
            raise InputError(f"workers: expected at least 1, got {self.workers}")

    def cameras(self) -> list[PinholeCamera]:
        return ring_rig(
            self.views, radius=self.radius, height=self.camera_height, target=(0.0, 0.9, 0.0),
            width=self.resolution, image_height=self.resolution,
        )  # fmt: skip

    def splits(self) -> tuple[list[int], list[int]]:
        # evenly spaced, rounding halves up (Python's round() would send 4.5 to 4)
        train = sorted({int(k * self.views / self.train_views + 0.5) % self.views for k in range(self.train_views)})
        return train, [c for c in range(self.views) if c not in train]


def camera_folder(c: int) -> str:
    return f"Camera_B{c + 1}"


def _rotation_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _atomic_save(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    write(tmp)
    os.replace(tmp, path)


def _render_frame(out_dir: str, cfg: VideoConfig, frame: int) -> int:
    import cv2
    import trimesh

    from eval.datasets import _background, coverage_flags, subject_coverage
    from eval.scans import PoseSpec, generate_scan, random_scan_spec
    from recon.body import ANNY_BONE_NAMES
    from recon.render import Lighting, Renderer

    out = Path(out_dir)
    spec = random_scan_spec(cfg.seed, tiny=cfg.tiny)
    spec = dataclasses.replace(spec, pose=PoseSpec("walk", frame=frame, frames=cfg.frames, stride=1.0))
    scan = generate_scan(spec)
    t = frame / cfg.frames
    R = _rotation_y(cfg.turn_deg * t)
    Th = np.array([0.0, 0.0, cfg.advance_m * (t - 0.5)])
    # ground-plane turn about the subject's own vertical axis (x = z = 0 at the pelvis)
    mesh = trimesh.Trimesh(scan.mesh.vertices @ R.T + Th, scan.mesh.faces, process=False)
    mesh.visual.vertex_colors = scan.mesh.visual.vertex_colors
    verts = (np.asarray(scan.body.vertices, np.float64) @ R.T + Th).astype(np.float32)

    rng = np.random.default_rng([cfg.seed, 7])  # one light and backdrop for the whole clip
    light = Lighting.random(rng)
    renderer = Renderer(mesh)
    flags = []
    for c, cam in enumerate(cfg.cameras()):
        for flag in coverage_flags(subject_coverage(cam, mesh.vertices), f"frame {frame}, camera {c}"):
            flags.append({"frame": frame, "camera": c, "flag": flag})
        bg = _background(np.random.default_rng([cfg.seed, 11, c]), cfg.resolution, textured=True)
        img = renderer.render(cam, ("mask", "rgb"), lighting=light, background=bg)
        rgb = (np.clip(img["rgb"], 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1]
        name = f"{frame:06d}"
        _atomic_save(out / camera_folder(c) / f"{name}.jpg", lambda p: cv2.imwrite(str(p), rgb, [cv2.IMWRITE_JPEG_QUALITY, 95]))
        mask = img["mask"].astype(np.uint8) * 255
        _atomic_save(out / "mask" / camera_folder(c) / f"{name}.png", lambda p: cv2.imwrite(str(p), mask))
    _atomic_save(out / "scans" / f"{frame}.ply", lambda p: mesh.export(p))
    _atomic_save(out / "vertices" / f"{frame}.npy", lambda p: np.save(p, verts))
    from scipy.spatial.transform import Rotation

    pose = spec.pose.resolve(None, spec.phenotype) if spec.pose.kind != "random" else None
    rot = pose.rotations if pose is not None else {}
    poses = np.concatenate([np.asarray(rot.get(b, np.zeros(3)), np.float64).ravel() for b in ANNY_BONE_NAMES])
    params = {
        "Rh": Rotation.from_matrix(R).as_rotvec()[None],
        "Th": Th[None],
        "anny_poses": poses[None],
        "anny_phenotype": np.array([list(spec.phenotype.to_dict().values())]),
    }
    _atomic_save(out / "flags" / f"{frame}.json", lambda p: p.write_text(json.dumps(flags)))
    _atomic_save(out / "params" / f"{frame}.npy", lambda p: np.save(p, np.array(params, dtype=object), allow_pickle=True))
    return frame


#: The settings a video was rendered with (:func:`video_record`).
SET_RECORD = "synth.json"


def video_record(cfg: VideoConfig) -> dict:
    """What decides the video's content: every :class:`VideoConfig` setting but ``workers``
    (``cfg`` may be a command that extends the config)."""
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(VideoConfig) if f.name != "workers"}


def write_video_set(out_dir: Path, cfg: VideoConfig, *, progress: bool = True, force: bool = False,
                    executor: ExecutorConfig | None = None) -> dict:
    """Write the clip into ``out_dir`` (created if its parent exists); resumable."""
    from recon.camera_io import write_zju_annots
    from recon.io import prepare_output_folder, write_json

    cfg.validate()
    from recon.io import check_set_record

    record = video_record(cfg)
    check_set_record(out_dir, SET_RECORD, record, "video folder", "write to another folder, or remove this one to "
                     "start over")
    out_dir = prepare_output_folder(out_dir)
    if (out_dir / "annots.npy").exists() and not force:
        raise InputError(f"{out_dir} already holds a finished video (annots.npy); pass --force to redo missing frames")
    write_json(record, out_dir / SET_RECORD, force=True)
    for sub in [camera_folder(c) for c in range(cfg.views)] + [f"mask/{camera_folder(c)}" for c in range(cfg.views)]:
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    for sub in ("scans", "vertices", "params", "flags"):
        (out_dir / sub).mkdir(exist_ok=True)
    todo = [f for f in range(cfg.frames) if not (out_dir / "params" / f"{f}.npy").is_file()]
    from tqdm import tqdm

    bar = tqdm(total=cfg.frames, initial=cfg.frames - len(todo), desc="video frames", unit="frame", disable=not progress)
    finished: list[int] = []
    try:
        run_jobs(_render_frame, [(str(out_dir), cfg, f) for f in todo], workers=cfg.workers, executor=executor,
                 memory_gb=1.0,
                 on_result=lambda f: (finished.append(f), bar.update(1)))
    except KeyboardInterrupt:
        done = sum((out_dir / "params" / f"{f}.npy").is_file() for f in range(cfg.frames))  # counted on disk
        raise Interrupted(f"{done} of {cfg.frames} frames are complete in "
                          f"{out_dir}; the same command resumes the rest") from None
    finally:
        bar.close()
    cams = cfg.cameras()
    ims = [[f"{camera_folder(c)}/{f:06d}.jpg" for c in range(cfg.views)] for f in range(cfg.frames)]
    train, test = cfg.splits()
    flagged = [f for frame in range(cfg.frames) for f in json.loads((out_dir / "flags" / f"{frame}.json").read_text())]
    write_json(
        {
            "train_views": train,
            "test_views": test,
            "frames": cfg.frames,
            "body_model": "anny",
            "config": dataclasses.asdict(cfg),
            "conventions": "world Y up, metres; vertices = canonical @ R(Rh)^T + Th; annots.npy T in millimetres",
            "params": "Rh, Th as ZJU-MoCap; anny_poses (anny bone rotations, axis-angle, recon.body order) and "
                      "anny_phenotype instead of SMPL's poses and shapes",
            "flagged": flagged,
        },
        out_dir / "splits.json",
        force=True,
    )
    write_zju_annots(out_dir / "annots.npy", cams, ims, force=True)
    return {
        "frames": cfg.frames, "rendered": len(todo), "views": cfg.views,
        "train_views": train, "test_views": test, "flagged": flagged,
    }  # fmt: skip
