"""The bodies a body-guided model trains with: each synthetic scan's own anny body
(its ``meta.json`` holds the phenotype and the pose it was made with), and copies of it
perturbed the way a body fitted to one image is wrong (joint angles off, the whole body
shifted, most of all in depth), so that the field learns to trust the body only as far
as a fit deserves.

:func:`scan_bodies` builds them once per scan and setting and caches them
(``<scan>/cache/body_<key>.npz``, written atomically); :class:`BodyNoiseConfig` is the
setting, and :meth:`BodyNoiseConfig.pick` draws one body and a rigid shift per item.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from recon.errors import InputError

from .body_features import main_component_indices

__all__ = ["BodyNoiseConfig", "scan_body", "scan_bodies", "fitted_body_path", "fitted_body"]


@dataclass
class BodyNoiseConfig:
    """How the training bodies are perturbed (a body-guided model, ``--config small-body``)."""

    body_variants: int = field(default=4, metadata={"help": "perturbed copies of each scan's body, besides the exact one"})
    body_pose_noise_deg: float = field(
        default=6.0, metadata={"help": "std. dev. (degrees) of each anatomical joint angle of a perturbed body"})
    body_shift_m: float = field(
        default=0.015, metadata={"help": "std. dev. (m) of each item's rigid body shift across the image"})
    body_depth_shift_m: float = field(
        default=0.03, metadata={"help": "std. dev. (m) of each item's rigid body shift along the camera's axis (the "
                                        "depth one image leaves open)"})
    body_exact_fraction: float = field(
        default=0.2, metadata={"help": "share of items given the exact body, unshifted (the upper bound's input)"})
    body_seed: int = field(default=0, metadata={"help": "seed of the perturbed bodies"})
    fitted_bodies: Optional[Path] = field(
        default=None, metadata={"help": "a folder of bodies fitted to the training views themselves, <scan>/<view>.json "
                                        "(recon bench fit-body --save-fits): a view that has one is given it, as it "
                                        "is, with --fitted-fraction (fine-tuning on the estimator's own errors)"})
    fitted_fraction: float = field(
        default=0.5, metadata={"help": "share of the items of views with a fitted body that get it"})

    def validate(self) -> None:
        if self.body_variants < 0:
            raise InputError(f"body_variants: expected a count >= 0, got {self.body_variants}")
        for name in ("body_pose_noise_deg", "body_shift_m", "body_depth_shift_m"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name}: expected a std. dev. >= 0, got {getattr(self, name)}")
        if not 0 <= self.body_exact_fraction <= 1:
            raise InputError(f"body_exact_fraction: expected a share in [0, 1], got {self.body_exact_fraction}")
        if not 0 <= self.fitted_fraction <= 1:
            raise InputError(f"fitted_fraction: expected a share in [0, 1], got {self.fitted_fraction}")
        if self.fitted_bodies is not None and not Path(self.fitted_bodies).is_dir():
            raise InputError(f"fitted_bodies {self.fitted_bodies}: no such folder (expected <scan>/<view>.json body "
                             f"fits, as recon bench fit-body --save-fits writes them)")

    def cache_key(self) -> str:
        d = {"variants": self.body_variants, "deg": self.body_pose_noise_deg, "seed": self.body_seed, "v": 1}
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]

    def pick(self, n_bodies: int, R: np.ndarray, rng: np.random.Generator) -> tuple[int, np.ndarray]:
        """``(body index, world shift (3,))`` for one item seen by a camera of rotation
        ``R`` (world → camera): the exact body unshifted with ``body_exact_fraction``,
        else a random one shifted by Gaussian noise in the camera's axes."""
        if n_bodies == 1 or rng.random() < self.body_exact_fraction:
            return 0, np.zeros(3)
        shift_cam = rng.normal(0.0, 1.0, 3) * np.array([self.body_shift_m, self.body_shift_m, self.body_depth_shift_m])
        return int(rng.integers(0, n_bodies)), np.asarray(R, np.float64).T @ shift_cam


def _scan_record(scan_dir: Path) -> tuple[dict, dict]:
    path = Path(scan_dir) / "meta.json"
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
        return meta["phenotype"], meta["pose"]["rotations"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise InputError(f"{path}: expected a synthetic scan's meta.json with its phenotype and pose rotations "
                         f"(recon synth scans), got {type(e).__name__}: {e}") from None


def scan_body(scan_dir: Path):
    """The :class:`recon.body.PosedBody` a synthetic scan was made on (its world frame)."""
    from recon.body import AnnyBody, Pose

    phenotype, rotations = _scan_record(scan_dir)
    return AnnyBody().pose(phenotype, Pose.from_dict(rotations))


def _perturbed(pose, rng: np.random.Generator, deg: float):
    from recon.body import _limit_bones, joint_rotation

    rot = {}
    for bone in _limit_bones():
        rot[bone] = pose.matrix(bone) @ joint_rotation(bone, rng.normal(0.0, deg, 3))
    return pose.updated(rot, name=f"{pose.name} perturbed")


def scan_bodies(scan_dir: Path, cfg: BodyNoiseConfig) -> dict[str, np.ndarray]:
    """``vertices`` (1 + K, V, 3) float32 (the exact body first, then the K perturbed
    ones, world metres) and ``faces`` (F, 3) int64 of a scan's body, its largest
    component only (:func:`pifu.body_features.main_component_indices`). Cached."""
    from recon.body import AnnyBody

    from .data import _read_cache, _write_cache

    cfg.validate()
    scan_dir = Path(scan_dir)
    path = scan_dir / "cache" / f"body_{cfg.cache_key()}.npz"
    cached = _read_cache(path)
    if cached is not None:
        return cached
    body = scan_body(scan_dir)
    rng = np.random.default_rng([cfg.body_seed, int(hashlib.sha1(scan_dir.name.encode()).hexdigest()[:8], 16)])
    verts = [body.vertices]
    for _ in range(cfg.body_variants):
        p = _perturbed(body.pose, rng, cfg.body_pose_noise_deg)
        verts.append(AnnyBody().pose(body.phenotype, p).vertices)
    # the components of one topology are the same for every pose: find them once
    used, faces = main_component_indices(body.faces, len(body.vertices))
    out = {"vertices": np.stack([v[used] for v in verts]).astype(np.float32), "faces": faces}
    _write_cache(path, out)
    return out


def fitted_body_path(cfg: BodyNoiseConfig, scan: str, view: str) -> Path | None:
    """The fit of one training view in ``cfg.fitted_bodies``, or None."""
    if cfg.fitted_bodies is None:
        return None
    path = Path(cfg.fitted_bodies) / scan / f"{view}.json"
    return path if path.is_file() else None


def fitted_body(path: Path) -> dict[str, np.ndarray]:
    """``vertices`` (1, V, 3) float32 and ``faces`` of a body fit file
    (:func:`recon.bodyfit.load_params`), its largest component only, as
    :func:`scan_bodies` gives them."""
    from recon.bodyfit import load_params

    posed = load_params(path).posed
    used, faces = main_component_indices(posed.faces, len(posed.vertices))
    return {"vertices": posed.vertices[used][None].astype(np.float32), "faces": faces}
