"""Training the front/back normal net (:mod:`pifu.normals`) on a single-image set.

``recon train normals DATA -o RUN``: each step takes ``--batch-size`` views of the
set, cropped and augmented as PIFu's training crops them (:class:`pifu.data.
SingleImageDataset`, without occupancy points), and fits the exact front and back
normals of the scan along each pixel's ray (L1 + angular loss over the pixels whose
ray meets the scan). Validation: the mean angular error (degrees) of the front and
back maps on the held-out scans' unaugmented views. The loop, run folder, resume,
logs and DDP are :mod:`recon.train`'s; the model file is ``RUN/model.safetensors``
(:func:`save_normal_net`: weights in safetensors, the config as JSON metadata).
"""

from __future__ import annotations

import functools
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import torch

from recon.errors import InputError
from recon.train.config import TrainerConfig

from .data import AugmentConfig

__all__ = ["NormalTrainConfig", "NormalTask", "train", "save_normal_net", "load_normal_net", "NORMAL_MODEL_FORMAT",
           "SHIPPED_NORMAL_NET", "main"]

NORMAL_MODEL_FORMAT = "recon-pifu-normals/1"
#: The shipped small normal net (``recon recipe normals-small``: 1,500 steps at 256²).
SHIPPED_NORMAL_NET = Path(__file__).parent / "weights" / "normals_small.safetensors"


@dataclass
class NormalTrainConfig:
    """Train a front/back normal net (PIFuHD's) on a single-image set."""

    data: Path = field(metadata={"help": "single-image set (recon synth single-image)", "positional": True,
                                 "metavar": "DATA"})
    trainer: TrainerConfig = field(metadata={"group": "run", "defaults": {"batch_size": 4}})
    config: Literal["small", "paper"] = field(default="small", metadata={"help": "named normal-net config"})
    image_size: int = field(default=256, metadata={"help": "network input side in pixels (the PIFu level it feeds)"})
    margin: float = field(default=1.1, metadata={"help": "crop = margin x the subject's larger mask side (as PIFu)"})
    lr: float = field(default=2e-4, metadata={"help": "Adam learning rate (pix2pixHD: 2e-4)"})
    lr_decay_at: tuple[float, ...] = field(default=(0.7, 0.9), metadata={"help": "fractions of the run where the rate "
                                                                                 "drops x0.1"})
    val_scans: int = field(default=2, metadata={"help": "scans of DATA held out for validation (the last by name)"})
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def validate(self) -> None:
        self.trainer.validate()
        if not self.lr > 0 or any(not 0 < f < 1 for f in self.lr_decay_at):
            raise InputError(f"lr > 0 and lr_decay_at fractions in (0, 1): got {self.lr} and {list(self.lr_decay_at)}")
        if self.val_scans < 0 or not self.margin >= 1:
            raise InputError(f"val_scans >= 0 and margin >= 1: got {self.val_scans} and {self.margin}")

    def main(self) -> int:
        train(self)
        return 0


def _collate(items: list[dict]) -> dict:
    out = {k: torch.stack([it[k] for it in items]) for k in ("image", "normals", "mask")}
    # a pixel whose ray meets the scan has a unit target, front and back
    out["valid"] = out["normals"].unflatten(1, (2, 3)).abs().sum(2) > 0
    return out


class _Items:
    """The dataset's items without their view frames."""

    def __init__(self, ds) -> None:
        self.ds = ds

    def __len__(self) -> int:
        return len(self.ds)

    def item(self, index: int, epoch: int) -> dict:
        it = self.ds.item(index, epoch)
        it.pop("frame")
        return it


class NormalTask:
    """The normal net's part of a training run (:class:`recon.train.TrainTask`)."""

    resume_exempt = frozenset({"data"})

    def __init__(self, cfg: NormalTrainConfig) -> None:
        from .normals import named_normal_config
        from .training import _split

        cfg.validate()
        self.cfg = cfg
        self.net_cfg = named_normal_config(cfg.config)
        step = 2 ** self.net_cfg.downsamplings
        if cfg.image_size < step or cfg.image_size % step:
            raise InputError(f"image_size: expected a multiple of {step} (2 ** downsamplings of the "
                             f"{self.net_cfg.name!r} net), got {cfg.image_size}")
        self.train_scans, self.val_scans = _split(cfg.data, cfg.image_size, cfg.val_scans)

    def _dataset(self, scans, augment, seed):
        from .data import SingleImageDataset

        return SingleImageDataset(self.cfg.data, self.cfg.image_size, self.cfg.margin, None, augment, scans=scans,
                                  seed=seed, normal_map_size=self.cfg.image_size)

    @functools.cached_property
    def ds(self):
        return self._dataset(self.train_scans, self.cfg.augment, self.cfg.trainer.seed)

    @functools.cached_property
    def val_batch(self) -> dict:
        val = self._dataset(self.val_scans, None, self.cfg.trainer.seed + 1)
        return _collate([val.item(i, 0) for i in range(len(val))])

    def config_record(self) -> dict:
        rec = {k: v for k, v in asdict(self.cfg).items() if k != "trainer"}
        return {**rec, "model": asdict(self.net_cfg), "train_scans": self.train_scans, "val_scans": self.val_scans}

    def build_model(self):
        from .normals import NormalNet

        return NormalNet(self.net_cfg)

    def build_optimizer(self, model):
        return torch.optim.Adam(model.parameters(), lr=self.cfg.lr, betas=(0.5, 0.999))  # pix2pixHD's betas

    def learning_rate(self, step: int) -> float:
        return self.cfg.lr * 0.1 ** sum(step >= f * self.cfg.trainer.steps for f in self.cfg.lr_decay_at)

    def dataset(self):
        return _Items(self.ds)

    def collate(self, items: list[dict]) -> dict:
        return _collate(items)

    def loss(self, model, batch: dict, device):
        from .normals import normal_loss

        pred = model(batch["image"].to(device))
        return normal_loss(pred, batch["normals"].to(device), batch["valid"].to(device))

    @torch.no_grad()
    def validate(self, model, device) -> dict[str, float]:
        from .normals import angular_error_deg

        b = self.val_batch
        preds = torch.cat([model(b["image"][s:s + 4].to(device)).cpu() for s in range(0, len(b["image"]), 4)])
        err = angular_error_deg(preds, b["normals"], b["valid"]).mean(0)
        return {"front_angle_deg": float(err[0]), "back_angle_deg": float(err[1])}

    def save_model(self, path: Path, model, info: dict) -> None:
        save_normal_net(path, model, {**info, "image_size": self.cfg.image_size, "margin": self.cfg.margin})

    def start_info(self) -> dict:
        return {"train_scans": len(self.train_scans), "val_scans": self.val_scans, "val_views": len(self.val_batch["image"])}


def save_normal_net(path: Path, model, info: dict | None = None) -> Path:
    """Write a normal net atomically (:mod:`recon.modelfile`): weights, its config and ``info``."""
    from recon.modelfile import write_model_file

    return write_model_file(path, model, NORMAL_MODEL_FORMAT, {"config": asdict(model.cfg), "info": info or {}})


def load_normal_net(path: Path | None = None, device: str | torch.device = "cpu"):
    """``(NormalNet in eval mode, info)`` from a file :func:`save_normal_net` wrote (None:
    the shipped one); refuses other formats and weights that do not fit their config."""
    from recon.modelfile import load_weights, read_model_file

    from .normals import NormalNet, NormalNetConfig

    file = read_model_file(SHIPPED_NORMAL_NET if path is None else path, NORMAL_MODEL_FORMAT, ("config",), what="normal net",
                           expected="model.safetensors as `recon train normals` writes it")
    cfg = file.config(NormalNetConfig)
    return load_weights(lambda: NormalNet(cfg), file, device), dict(file.records.get("info", {}))


def train(cfg: NormalTrainConfig) -> dict:
    """Run (or resume) training; returns the last validation scores."""
    from recon.train import train as run

    return run(NormalTask(cfg), cfg.trainer)


def main(argv: list[str] | None = None) -> int:
    """``python -m pifu.normals_training`` (what ``torchrun`` launches)."""
    from recon.train.launch import main_of

    return main_of(NormalTrainConfig, train, "pifu.normals_training", argv)


if __name__ == "__main__":
    sys.exit(main())
