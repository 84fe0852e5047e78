"""Training the person segmenter (:mod:`pifu.segmenter`) on a single-image set.

``recon train segmenter DATA -o RUN``: DATA is a photo-like set (``recon synth
single-image --photo``), whose masks are exact. Each step takes ``--batch-size`` views,
augmented so the network meets more than the renderer made: a random similarity
(scale, rotation, shift; the border reflected in image and mask alike), a mirror,
exposure, contrast, white balance and gamma, a blur (down and up again) and sensor
noise. The loss is binary cross-entropy plus soft Dice. Validation: the mean mask IoU
of the held-out scans' views, segmented as a photo is (:func:`pifu.segmenter.segment_with`:
largest component, holes filled). The loop, run folder, resume, logs and DDP are
:mod:`recon.train`'s; the model file is ``RUN/model.safetensors``.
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

__all__ = ["SegmenterTrainConfig", "SegmenterTask", "SegmenterAugment", "augment_view", "train", "main"]


@dataclass
class SegmenterAugment:
    """Augmentations of the training views (each drawn per item and epoch)."""

    scale: tuple[float, float] = field(default=(0.7, 1.3), metadata={"help": "zoom range"})
    rotation_deg: float = field(default=10.0, metadata={"help": "largest in-plane rotation (degrees)"})
    shift: float = field(default=0.15, metadata={"help": "largest shift, as a fraction of the side"})
    exposure: float = field(default=0.3, metadata={"help": "brightness is scaled by 1 ± this"})
    white_balance: float = field(default=0.1, metadata={"help": "each channel is scaled by 1 ± this"})
    blur_chance: float = field(default=0.3, metadata={"help": "share of views blurred (resized down and up)"})
    noise_sigma: float = field(default=0.03, metadata={"help": "largest sensor noise (RGB in [0, 1])"})


@dataclass
class SegmenterTrainConfig:
    """Train the person segmenter on a photo-like single-image set."""

    data: Path = field(metadata={"help": "photo-like single-image set (recon synth single-image --photo)",
                                 "positional": True, "metavar": "DATA"})
    trainer: TrainerConfig = field(metadata={"group": "run", "defaults": {"batch_size": 8}})
    image_size: int = field(default=256, metadata={"help": "which rendered size to train on (rgb_<R>.png); also "
                                                           "the network's input side"})
    base_channels: int = field(default=16, metadata={"help": "channels at the network's stem"})
    levels: int = field(default=4, metadata={"help": "stride-2 encoder stages"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    lr_decay_at: tuple[float, ...] = field(default=(0.7, 0.9), metadata={"help": "fractions of the run where the rate "
                                                                                 "drops x0.1"})
    val_scans: int = field(default=2, metadata={"help": "scans of DATA held out for validation (the last by name)"})
    init_weights: Optional[Path] = field(
        default=None, metadata={"help": "start from this segmenter's weights (a model.safetensors of the same "
                                        "network) instead of random ones: training continued with a new schedule"})
    augment: SegmenterAugment = field(default_factory=SegmenterAugment)

    def validate(self) -> None:
        self.trainer.validate()
        if not self.lr > 0 or any(not 0 < f < 1 for f in self.lr_decay_at):
            raise InputError(f"lr > 0 and lr_decay_at fractions in (0, 1): got {self.lr} and {list(self.lr_decay_at)}")
        if self.val_scans < 0:
            raise InputError(f"val_scans: expected >= 0, got {self.val_scans}")

    def net_config(self):
        from .segmenter import SegmenterConfig

        cfg = SegmenterConfig(base_channels=self.base_channels, levels=self.levels, input_side=self.image_size)
        cfg.validate()
        return cfg

    def main(self) -> int:
        train(self)
        return 0


def augment_view(rgb: np.ndarray, mask: np.ndarray, aug: SegmenterAugment, rng: np.random.Generator):
    """One augmented copy of a view: ``rgb`` (S, S, 3) float32 in [0, 1] and ``mask``
    (S, S) bool, moved by the same similarity, then photometric changes on the image
    only. Returns ``(rgb, mask)`` of the same shapes."""
    import cv2

    s = rgb.shape[0]
    zoom = rng.uniform(*aug.scale)
    angle = rng.uniform(-aug.rotation_deg, aug.rotation_deg)
    m = cv2.getRotationMatrix2D((s / 2, s / 2), angle, zoom)
    m[:, 2] += rng.uniform(-aug.shift, aug.shift, 2) * s
    border = cv2.BORDER_REFLECT_101
    rgb = cv2.warpAffine(rgb, m, (s, s), flags=cv2.INTER_LINEAR, borderMode=border)
    mask = cv2.warpAffine(mask.astype(np.float32), m, (s, s), flags=cv2.INTER_LINEAR, borderMode=border) > 0.5
    if rng.random() < 0.5:
        rgb, mask = rgb[:, ::-1], mask[:, ::-1]
    rgb = rgb * (1 + rng.uniform(-aug.exposure, aug.exposure))
    rgb = rgb * (1 + rng.uniform(-aug.white_balance, aug.white_balance, 3))
    mean = rgb.mean()
    rgb = (rgb - mean) * rng.uniform(0.75, 1.25) + mean  # contrast
    rgb = np.clip(rgb, 0, 1) ** rng.uniform(0.8, 1.25)  # gamma
    if rng.random() < aug.blur_chance:
        small = max(8, int(s * rng.uniform(0.35, 0.8)))
        rgb = cv2.resize(cv2.resize(rgb, (small, small), interpolation=cv2.INTER_AREA), (s, s),
                         interpolation=cv2.INTER_LINEAR)
    rgb = rgb + rng.normal(0, rng.uniform(0, aug.noise_sigma), rgb.shape)
    return np.clip(rgb, 0, 1).astype(np.float32), np.ascontiguousarray(mask)


class _Views:
    """Training items: augmented views as network tensors."""

    def __init__(self, views, aug: SegmenterAugment | None, seed: int) -> None:
        self.views, self.aug, self.seed = views, aug, seed

    def __len__(self) -> int:
        return len(self.views)

    def load(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        from recon.image import read_image, read_mask

        v = self.views[index]
        rgb = read_image(v.image)[0]
        return rgb, read_mask(v.mask, rgb.shape[:2])

    def item(self, index: int, epoch: int) -> dict:
        rgb, mask = self.load(index)
        if self.aug is not None:
            rng = np.random.default_rng([self.seed, index, epoch])
            rgb, mask = augment_view(rgb, mask, self.aug, rng)
        image = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))) * 2 - 1
        return {"image": image, "mask": torch.from_numpy(mask)}


class SegmenterTask:
    """The segmenter's part of a training run (:class:`recon.train.TrainTask`)."""

    resume_exempt = frozenset({"data"})

    def __init__(self, cfg: SegmenterTrainConfig) -> None:
        from recon.single_image_set import list_views

        from .training import _split

        cfg.validate()
        self.cfg = cfg
        self.net_cfg = cfg.net_config()
        stride = 2 ** (self.net_cfg.levels + 1)
        if cfg.image_size % stride:
            raise InputError(f"image_size: expected a multiple of {stride} (2 ** (levels + 1)), got {cfg.image_size}")
        self.train_scans, self.val_scans = _split(cfg.data, cfg.image_size, cfg.val_scans)
        self.train_views = list_views(cfg.data, cfg.image_size, self.train_scans)
        self.val_views = list_views(cfg.data, cfg.image_size, self.val_scans)

    @functools.cached_property
    def ds(self) -> _Views:
        return _Views(self.train_views, self.cfg.augment, self.cfg.trainer.seed)

    def config_record(self) -> dict:
        rec = {k: v for k, v in asdict(self.cfg).items() if k != "trainer"}
        return {**rec, "model": asdict(self.net_cfg), "train_scans": self.train_scans, "val_scans": self.val_scans}

    def build_model(self):
        from .segmenter import PersonSegmenter

        return PersonSegmenter(self.net_cfg)

    def init_weights(self, model) -> None:
        from .segmenter import load_segmenter

        if self.cfg.init_weights is None:
            return
        init, _ = load_segmenter(self.cfg.init_weights)
        if asdict(init.cfg) != asdict(self.net_cfg):
            raise InputError(f"init_weights {self.cfg.init_weights}: a segmenter of another shape ({asdict(init.cfg)}; "
                             f"this run builds {asdict(self.net_cfg)})")
        model.load_state_dict(init.state_dict())

    def build_optimizer(self, model):
        return torch.optim.Adam(model.parameters(), lr=self.cfg.lr)

    def learning_rate(self, step: int) -> float:
        return self.cfg.lr * 0.1 ** sum(step >= f * self.cfg.trainer.steps for f in self.cfg.lr_decay_at)

    def dataset(self):
        return self.ds

    def collate(self, items: list[dict]) -> dict:
        return {k: torch.stack([it[k] for it in items]) for k in ("image", "mask")}

    def loss(self, model, batch: dict, device):
        from .segmenter import segmentation_loss

        return segmentation_loss(model(batch["image"].to(device)), batch["mask"].to(device))

    @torch.no_grad()
    def validate(self, model, device) -> dict[str, float]:
        from .segmenter import mask_iou, segment_with

        plain = _Views(self.val_views, None, 0)
        ious = []
        for i in range(len(plain)):
            rgb, gt = plain.load(i)
            ious.append(mask_iou(segment_with(model, rgb).mask, gt))
        return {"mask_iou": float(np.mean(ious)), "mask_iou_min": float(np.min(ious))}

    def save_model(self, path: Path, model, info: dict) -> None:
        from .segmenter import save_segmenter

        save_segmenter(path, model, info)

    def start_info(self) -> dict:
        return {"train_views": len(self.train_views), "val_views": len(self.val_views)}


def train(cfg: SegmenterTrainConfig) -> dict:
    """Run (or resume) training; returns the last validation scores."""
    from recon.train import train as run

    return run(SegmenterTask(cfg), cfg.trainer)


def main(argv: list[str] | None = None) -> int:
    """``python -m pifu.segmenter_training`` (what ``torchrun`` launches)."""
    from recon.train.launch import main_of

    return main_of(SegmenterTrainConfig, train, "pifu.segmenter_training", argv)


if __name__ == "__main__":
    sys.exit(main())
