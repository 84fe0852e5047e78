"""Training the body regressor (:mod:`pifu.body_regressor`) on a single-image set.

``recon train body-regressor DATA -o RUN``: DATA is a single-image set of scans made by
``recon synth scans`` (each scan's ``meta.json`` holds its anny body,
:func:`pifu.body_data.scan_body`), so every view's targets are exact: the scan's joint
angles, its root in the view camera's facing basis, its phenotype. Each item is
augmented: the crop's margin, a mirror (left and right bones swapped, the root
mirrored), exposure, white balance, gamma and sensor noise. The loss: smooth L1 on the
angles (in 30-degree units) and on the root's 6-D representation, L1 on the phenotype.
Validation (the last ``--val-scans`` scans): the mean angle error, the root's angle
error, the facing-yaw error and the share of views turned around (> 90 degrees off).
The model file also carries the :class:`recon.bodyfit.PosePrior` of the training
scans' poses. The loop, run folder, resume, logs and DDP are :mod:`recon.train`'s.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from recon.errors import InputError
from recon.train.config import TrainerConfig

__all__ = ["BodyRegressorTrainConfig", "BodyRegressorTask", "train", "main", "view_labels"]


@dataclass
class BodyRegressorTrainConfig:
    """Train the body regressor (pose and phenotype from the person's crop) on a single-image set of anny scans."""

    data: Path = field(metadata={"help": "single-image set of `recon synth scans` scans (their meta.json holds "
                                         "the body)", "positional": True, "metavar": "DATA"})
    trainer: TrainerConfig = field(metadata={"group": "run", "defaults": {"batch_size": 32}})
    image_size: int = field(default=256, metadata={"help": "which rendered size to read (rgb_<R>.png)"})
    input_side: int = field(default=128, metadata={"help": "the crop's side the network sees"})
    base_channels: int = field(default=16, metadata={"help": "channels of the first stage"})
    lr: float = field(default=2e-3, metadata={"help": "Adam learning rate"})
    lr_decay_at: tuple[float, ...] = field(default=(0.7, 0.9), metadata={"help": "fractions of the run where the "
                                                                                 "rate drops x0.1"})
    root_weight: float = field(default=1.0, metadata={"help": "weight of the root rotation's loss"})
    phenotype_weight: float = field(default=1.0, metadata={"help": "weight of the phenotype's loss"})
    prior_floor_deg: float = field(default=10.0, metadata={"help": "the pose prior's floor (degrees) on each "
                                                                   "angle's spread (recon.bodyfit.PosePrior)"})
    val_scans: int = field(default=2, metadata={"help": "scans of DATA held out for validation (the last by name)"})
    margin: tuple[float, float] = field(default=(0.05, 0.25), metadata={"help": "range of the crop's margin "
                                                                                "(a fraction of the mask box)"})
    exposure: float = field(default=0.3, metadata={"help": "brightness is scaled by 1 ± this"})
    white_balance: float = field(default=0.1, metadata={"help": "each channel is scaled by 1 ± this"})
    noise_sigma: float = field(default=0.03, metadata={"help": "largest sensor noise (RGB in [0, 1])"})

    def validate(self) -> None:
        self.trainer.validate()
        if not self.lr > 0 or any(not 0 < f < 1 for f in self.lr_decay_at):
            raise InputError(f"lr > 0 and lr_decay_at fractions in (0, 1): got {self.lr} and {list(self.lr_decay_at)}")
        if self.val_scans < 0:
            raise InputError(f"val_scans: expected >= 0, got {self.val_scans}")
        if not 0 <= self.margin[0] <= self.margin[1]:
            raise InputError(f"margin: expected 0 <= low <= high, got {list(self.margin)}")
        for name in ("root_weight", "phenotype_weight"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name}: expected a weight >= 0, got {getattr(self, name)}")
        if not self.prior_floor_deg > 0:
            raise InputError(f"prior_floor_deg: expected > 0, got {self.prior_floor_deg}")

    def net_config(self):
        from .body_regressor import BodyRegressorConfig

        cfg = BodyRegressorConfig(input_side=self.input_side, base_channels=self.base_channels)
        cfg.validate()
        return cfg

    def main(self) -> int:
        train(self)
        return 0


def _scan_pose(scan_dir: Path):
    from recon.body import Pose

    from .body_data import _scan_record

    try:
        phenotype, rotations = _scan_record(scan_dir)
    except InputError as exc:
        raise InputError(f"data {scan_dir}: the regressor's targets need the scan's anny body ({exc})") from None
    return phenotype, Pose.from_dict(rotations)


def view_labels(views) -> list[dict]:
    """Each view's targets (:func:`pifu.body_regressor.pose_labels`) and those of its
    mirror image (``mirrored``)."""
    from recon.camera import load_camera

    from .body_regressor import mirror_labels, pose_labels, rotation_6d

    scans: dict = {}
    out = []
    for v in views:
        if v.scan_dir not in scans:
            phenotype, pose = _scan_pose(v.scan_dir)
            scans[v.scan_dir] = (phenotype, pose, mirror_labels(pose))
        phenotype, pose, (mirrored, M) = scans[v.scan_dir]
        camera = load_camera(v.camera)
        plain = pose_labels(pose, phenotype, camera)
        mir = pose_labels(mirrored, phenotype, camera)
        root = np.column_stack([plain["root6"][:3], plain["root6"][3:], np.cross(plain["root6"][:3],
                                                                                plain["root6"][3:])])
        mir["root6"] = rotation_6d(M @ root @ M)
        out.append({"plain": plain, "mirrored": mir})
    return out


class _Views:
    """Training items: (augmented) crops and their targets."""

    def __init__(self, views, labels, cfg: BodyRegressorTrainConfig, side: int, augment: bool, seed: int) -> None:
        self.views, self.labels, self.cfg, self.side, self.augment, self.seed = views, labels, cfg, side, augment, seed

    def __len__(self) -> int:
        return len(self.views)

    def item(self, index: int, epoch: int = 0) -> dict:
        from recon.image import read_image, read_mask

        from .body_regressor import person_crop

        v = self.views[index]
        rgb = read_image(v.image)[0].astype(np.float32)
        mask = read_mask(v.mask, rgb.shape[:2])
        label = self.labels[index]["plain"]
        margin = 0.1
        if self.augment:
            c = self.cfg
            rng = np.random.default_rng([self.seed, index, epoch])
            margin = rng.uniform(*c.margin)
            if rng.random() < 0.5:
                rgb, mask, label = rgb[:, ::-1], mask[:, ::-1], self.labels[index]["mirrored"]
            rgb = rgb * (1 + rng.uniform(-c.exposure, c.exposure)) * (1 + rng.uniform(-c.white_balance,
                                                                                      c.white_balance, 3))
            rgb = np.clip(rgb, 0, 1) ** rng.uniform(0.8, 1.25)
            rgb = np.clip(rgb + rng.normal(0, rng.uniform(0, c.noise_sigma), rgb.shape), 0, 1)
        x = person_crop(np.ascontiguousarray(rgb), np.ascontiguousarray(mask), self.side, margin)
        return {"image": x, **{k: torch.as_tensor(label[k], dtype=torch.float32) for k in label}}


def _yaw_deg(root: np.ndarray) -> np.ndarray:
    """Facing yaw (degrees) of root rotations (B, 3, 3) in a facing basis: where the
    body's forward (+z) points, about +y."""
    z = root[:, :, 2]
    return np.degrees(np.arctan2(z[:, 0], z[:, 2]))


class BodyRegressorTask:
    """The regressor's part of a training run (:class:`recon.train.TrainTask`)."""

    resume_exempt = frozenset({"data"})

    def __init__(self, cfg: BodyRegressorTrainConfig) -> None:
        from recon.single_image_set import list_views

        from .training import _split

        cfg.validate()
        self.cfg = cfg
        self.net_cfg = cfg.net_config()
        self.train_scans, self.val_scans = _split(cfg.data, cfg.image_size, cfg.val_scans)
        self.train_views = list_views(cfg.data, cfg.image_size, self.train_scans)
        self.val_views = list_views(cfg.data, cfg.image_size, self.val_scans)

    @functools.cached_property
    def ds(self) -> _Views:
        return _Views(self.train_views, view_labels(self.train_views), self.cfg, self.net_cfg.input_side, True,
                      self.cfg.trainer.seed)

    @functools.cached_property
    def prior(self):
        from recon.bodyfit import PosePrior

        poses = [_scan_pose(Path(self.cfg.data) / name)[1] for name in self.train_scans]
        return PosePrior.from_poses(poses, floor_deg=self.cfg.prior_floor_deg)

    def config_record(self) -> dict:
        rec = {k: v for k, v in asdict(self.cfg).items() if k != "trainer"}
        return {**rec, "model": asdict(self.net_cfg), "train_scans": self.train_scans, "val_scans": self.val_scans}

    def build_model(self):
        from .body_regressor import BodyRegressor

        return BodyRegressor(self.net_cfg)

    def init_weights(self, model) -> None:
        return None

    def build_optimizer(self, model):
        return torch.optim.Adam(model.parameters(), lr=self.cfg.lr)

    def learning_rate(self, step: int) -> float:
        return self.cfg.lr * 0.1 ** sum(step >= f * self.cfg.trainer.steps for f in self.cfg.lr_decay_at)

    def dataset(self):
        return self.ds

    def collate(self, items: list[dict]) -> dict:
        return {k: torch.stack([it[k] for it in items]) for k in ("image", "angles", "root6", "phenotype")}

    def loss(self, model, batch: dict, device):
        from .body_regressor import ANGLE_UNIT_DEG

        F = torch.nn.functional
        out = model(batch["image"].to(device))
        angles = F.smooth_l1_loss(out["angles"], batch["angles"].to(device) / ANGLE_UNIT_DEG)
        root = F.smooth_l1_loss(out["root6"], batch["root6"].to(device))
        phen = F.l1_loss(out["phenotype"], batch["phenotype"].to(device))
        total = angles + self.cfg.root_weight * root + self.cfg.phenotype_weight * phen
        return total, {"angle_loss": float(angles.detach()), "root_loss": float(root.detach()),
                       "phenotype_loss": float(phen.detach())}

    @torch.no_grad()
    def validate(self, model, device) -> dict[str, float]:
        from .body_regressor import ANGLE_UNIT_DEG, rotation_from_6d

        labels = view_labels(self.val_views)
        plain = _Views(self.val_views, labels, self.cfg, self.net_cfg.input_side, False, 0)
        outs = []
        for i in range(0, len(plain), 32):
            x = torch.stack([plain.item(j)["image"] for j in range(i, min(i + 32, len(plain)))]).to(device)
            outs.append({k: v.double().cpu() for k, v in model(x).items()})
        angles = torch.cat([o["angles"] for o in outs]).numpy() * ANGLE_UNIT_DEG
        root = rotation_from_6d(torch.cat([o["root6"] for o in outs])).numpy()
        phen = torch.cat([o["phenotype"] for o in outs]).numpy()
        gt_angles = np.stack([lab["plain"]["angles"] for lab in labels])
        gt_root = rotation_from_6d(torch.as_tensor(np.stack([lab["plain"]["root6"] for lab in labels]))).numpy()
        gt_phen = np.stack([lab["plain"]["phenotype"] for lab in labels])
        rel = np.einsum("bji,bjk->bik", root, gt_root)
        root_err = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        yaw_err = np.abs(np.remainder(_yaw_deg(root) - _yaw_deg(gt_root) + 180.0, 360.0) - 180.0)
        return {"angle_error_deg": float(np.abs(angles - gt_angles).mean()),
                "root_error_deg": float(root_err.mean()), "yaw_error_deg": float(yaw_err.mean()),
                "turned_around": float((yaw_err > 90).mean()), "phenotype_error": float(np.abs(phen - gt_phen).mean())}

    def save_model(self, path: Path, model, info: dict) -> None:
        from .body_regressor import save_regressor

        save_regressor(path, model, self.prior, info)

    def start_info(self) -> dict:
        return {"train_views": len(self.train_views), "val_views": len(self.val_views)}


def train(cfg: BodyRegressorTrainConfig) -> dict:
    """Run (or resume) training; returns the last validation scores."""
    from recon.train import train as run

    return run(BodyRegressorTask(cfg), cfg.trainer)


def main(argv: list[str] | None = None) -> int:
    """``python -m pifu.body_regressor_training`` (what ``torchrun`` launches)."""
    from recon.train.launch import main_of

    return main_of(BodyRegressorTrainConfig, train, "pifu.body_regressor_training", argv)


if __name__ == "__main__":
    sys.exit(main())
