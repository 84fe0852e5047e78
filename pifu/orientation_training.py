"""Training the facing-yaw classifier (:mod:`pifu.orientation`) on a single-image set.

``recon train orientation DATA -o RUN``: DATA is a single-image set of scans made by
``recon synth scans`` (each scan's ``meta.json`` holds its anny body,
:func:`pifu.body_data.scan_body`), so every view's label is exact: the yaw the scan's
body faces in the view's camera (:func:`recon.bodyfit.facing_yaw_deg`). Each item is
augmented: the crop's margin, a mirror (which negates the yaw), exposure, white balance,
gamma and sensor noise. The loss is cross-entropy against a wrapped-Gaussian soft target.
Validation (the last ``--val-scans`` scans): the mean angular error of the predicted yaw
and the share of views more than 90 degrees off (turned around). The loop, run folder,
resume, logs and DDP are :mod:`recon.train`'s; the model file is ``RUN/model.safetensors``.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from recon.errors import InputError
from recon.train.config import TrainerConfig

__all__ = ["OrientationTrainConfig", "OrientationTask", "train", "main", "view_yaws"]


@dataclass
class OrientationTrainConfig:
    """Train the facing-yaw classifier on a single-image set of anny scans."""

    data: Path = field(metadata={"help": "single-image set of `recon synth scans` scans (their meta.json holds "
                                         "the body)", "positional": True, "metavar": "DATA"})
    trainer: TrainerConfig = field(metadata={"group": "run", "defaults": {"batch_size": 32}})
    image_size: int = field(default=256, metadata={"help": "which rendered size to read (rgb_<R>.png)"})
    input_side: int = field(default=128, metadata={"help": "the crop's side the network sees"})
    base_channels: int = field(default=16, metadata={"help": "channels of the first stage"})
    bins: int = field(default=24, metadata={"help": "yaw bins over the full turn"})
    lr: float = field(default=2e-3, metadata={"help": "Adam learning rate"})
    lr_decay_at: tuple[float, ...] = field(default=(0.7, 0.9), metadata={"help": "fractions of the run where the "
                                                                                 "rate drops x0.1"})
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

    def net_config(self):
        from .orientation import OrientationConfig

        cfg = OrientationConfig(input_side=self.input_side, base_channels=self.base_channels, bins=self.bins)
        cfg.validate()
        return cfg

    def main(self) -> int:
        train(self)
        return 0


def view_yaws(views) -> np.ndarray:
    """The facing yaw (degrees) of each view's scan body in the view's camera."""
    from recon.bodyfit import facing_yaw_deg
    from recon.camera import load_camera

    from .body_data import scan_body

    bodies: dict = {}
    out = []
    for v in views:
        if v.scan_dir not in bodies:
            try:
                bodies[v.scan_dir] = scan_body(v.scan_dir)
            except InputError as exc:
                raise InputError(f"data {v.scan_dir}: orientation labels need the scan's anny body ({exc})") from None
        out.append(facing_yaw_deg(bodies[v.scan_dir], load_camera(v.camera)))
    return np.asarray(out, np.float64)


class _Views:
    """Training items: (augmented) crops and their yaws."""

    def __init__(self, views, yaws, cfg: OrientationTrainConfig, side: int, augment: bool, seed: int) -> None:
        self.views, self.yaws, self.cfg, self.side, self.augment, self.seed = views, yaws, cfg, side, augment, seed

    def __len__(self) -> int:
        return len(self.views)

    def item(self, index: int, epoch: int = 0) -> dict:
        from recon.image import read_image, read_mask

        from .orientation import orientation_input

        v = self.views[index]
        rgb = read_image(v.image)[0].astype(np.float32)
        mask = read_mask(v.mask, rgb.shape[:2])
        yaw = float(self.yaws[index])
        margin = 0.1
        if self.augment:
            c = self.cfg
            rng = np.random.default_rng([self.seed, index, epoch])
            margin = rng.uniform(*c.margin)
            if rng.random() < 0.5:  # a mirror image faces the mirrored yaw
                rgb, mask, yaw = rgb[:, ::-1], mask[:, ::-1], -yaw
            rgb = rgb * (1 + rng.uniform(-c.exposure, c.exposure)) * (1 + rng.uniform(-c.white_balance,
                                                                                      c.white_balance, 3))
            rgb = np.clip(rgb, 0, 1) ** rng.uniform(0.8, 1.25)
            rgb = np.clip(rgb + rng.normal(0, rng.uniform(0, c.noise_sigma), rgb.shape), 0, 1)
        x = orientation_input(np.ascontiguousarray(rgb), np.ascontiguousarray(mask), self.side, margin)
        return {"image": x, "yaw": torch.tensor(yaw, dtype=torch.float32)}


def _angle_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.remainder(np.asarray(a) - np.asarray(b) + 180.0, 360.0) - 180.0)


class OrientationTask:
    """The classifier's part of a training run (:class:`recon.train.TrainTask`)."""

    resume_exempt = frozenset({"data"})

    def __init__(self, cfg: OrientationTrainConfig) -> None:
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
        return _Views(self.train_views, view_yaws(self.train_views), self.cfg, self.net_cfg.input_side, True,
                      self.cfg.trainer.seed)

    def config_record(self) -> dict:
        rec = {k: v for k, v in asdict(self.cfg).items() if k != "trainer"}
        return {**rec, "model": asdict(self.net_cfg), "train_scans": self.train_scans, "val_scans": self.val_scans}

    def build_model(self):
        from .orientation import OrientationNet

        return OrientationNet(self.net_cfg)

    def init_weights(self, model) -> None:
        return None

    def build_optimizer(self, model):
        return torch.optim.Adam(model.parameters(), lr=self.cfg.lr)

    def learning_rate(self, step: int) -> float:
        return self.cfg.lr * 0.1 ** sum(step >= f * self.cfg.trainer.steps for f in self.cfg.lr_decay_at)

    def dataset(self):
        return self.ds

    def collate(self, items: list[dict]) -> dict:
        return {k: torch.stack([it[k] for it in items]) for k in ("image", "yaw")}

    def loss(self, model, batch: dict, device):
        from .orientation import yaw_bin_targets

        logits = model(batch["image"].to(device))
        target = yaw_bin_targets(batch["yaw"].to(device), self.net_cfg)
        return -(target * torch.log_softmax(logits, 1)).sum(1).mean(), {}

    @torch.no_grad()
    def validate(self, model, device) -> dict[str, float]:
        from .orientation import yaw_distribution

        plain = _Views(self.val_views, view_yaws(self.val_views), self.cfg, self.net_cfg.input_side, False, 0)
        pred = []
        for i in range(0, len(plain), 32):
            x = torch.stack([plain.item(j)["image"] for j in range(i, min(i + 32, len(plain)))]).to(device)
            pred.append(yaw_distribution(model(x), self.net_cfg)[0])
        err = _angle_error_deg(np.concatenate(pred), plain.yaws)
        return {"yaw_error_deg": float(err.mean()), "yaw_error_median_deg": float(np.median(err)),
                "turned_around": float((err > 90).mean())}

    def save_model(self, path: Path, model, info: dict) -> None:
        from .orientation import save_orientation

        save_orientation(path, model, info)

    def start_info(self) -> dict:
        return {"train_views": len(self.train_views), "val_views": len(self.val_views)}


def train(cfg: OrientationTrainConfig) -> dict:
    """Run (or resume) training; returns the last validation scores."""
    from recon.train import train as run

    return run(OrientationTask(cfg), cfg.trainer)


def main(argv: list[str] | None = None) -> int:
    """``python -m pifu.orientation_training`` (what ``torchrun`` launches)."""
    from recon.train.launch import main_of

    return main_of(OrientationTrainConfig, train, "pifu.orientation_training", argv)


if __name__ == "__main__":
    sys.exit(main())
