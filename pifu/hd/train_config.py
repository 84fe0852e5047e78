"""``recon train pifuhd``'s settings (light: no torch import, so the CLI can build its flags)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from recon.errors import InputError
from recon.train.config import TrainerConfig

from ..data import AugmentConfig, SamplingConfig

__all__ = ["HDTrainConfig"]


@dataclass
class HDTrainConfig:
    """Train PIFuHD's fine level over a trained coarse level (one process; under torchrun: DDP)."""

    data: Path = field(metadata={"help": "single-image set with views at least the fine size (recon synth "
                                         "single-image --resolutions 512)", "positional": True, "metavar": "DATA"})
    trainer: TrainerConfig = field(metadata={"group": "run"})
    coarse: Path = field(metadata={"help": "the coarse level: a model.safetensors of `recon train pifu` (with normal "
                                           "maps for a config whose levels see them)"})
    config: Literal["small", "small-no-normals", "small-fine-alone", "paper"] = field(
        default="small", metadata={"help": "named config of the fine level and the link (pifu.hd.config); the "
                                           "coarse level is --coarse's"})
    model_config: Optional[Path] = field(
        default=None, metadata={"help": "a PIFuHD config JSON file (pifu.hd.config.hd_config_to_dict) instead of "
                                        "--config; its coarse level and normal net are --coarse's and --normal-net's"})
    crop_size: int = field(
        default=256,
        metadata={"help": "side (fine pixels) of the random window the fine encoder trains on (PIFuHD: 512 of 1024); "
                          "0: the whole image"},
    )
    end_to_end: bool = field(
        default=False, metadata={"help": "train the coarse level too, through Ω and its own losses (PIFuHD's "
                                         "optional second stage; default: coarse frozen, Ω detached)"})
    coarse_loss_weight: float = field(default=1.0, metadata={"help": "weight of the coarse level's losses, end to end"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    lr_decay_at: tuple[float, ...] = field(default=(0.7, 0.9), metadata={"help": "fractions of the run where the rate drops x0.1"})
    loss: Literal["bce-balanced", "mse"] = field(default="bce-balanced", metadata={"help": "PIFuHD's balanced BCE or PIFu's MSE"})
    depth_loss_weight: float = field(default=0.2, metadata={"help": "weight of the coarse depth-map loss, end to end"})
    normal_source: Literal["predicted", "gt"] = field(
        default="predicted",
        metadata={"help": "the normal maps the levels see: the normal net's (as when digitizing) or the scan's true "
                          "normals (the upper bound)"},
    )
    normal_net: Optional[Path] = field(
        default=None, metadata={"help": "the normal net to predict with and bundle (default: the shipped one)"})
    val_scans: int = field(default=2, metadata={"help": "scans of DATA held out for validation"})
    val_scan_names: tuple[str, ...] = field(
        default=(), metadata={"help": "hold out these scans of DATA by name instead of the last --val-scans"})
    init_weights: Optional[Path] = field(
        default=None, metadata={"help": "start from a PIFuHD model.safetensors of the same config (fine-tuning)"})
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def validate(self) -> None:
        self.trainer.validate()
        if not self.lr > 0:
            raise InputError(f"lr: expected a positive learning rate, got {self.lr}")
        if any(not 0 < f < 1 for f in self.lr_decay_at):
            raise InputError(f"lr_decay_at: expected fractions in (0, 1), got {list(self.lr_decay_at)}")
        if self.crop_size < 0:
            raise InputError(f"crop_size: expected a side >= 0 fine pixels (0: the whole image), got {self.crop_size}")
        for name in ("coarse_loss_weight", "depth_loss_weight"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name}: expected a weight >= 0, got {getattr(self, name)}")
        if self.val_scans < 0:
            raise InputError(f"val_scans: expected a count >= 0, got {self.val_scans}")
        if not Path(self.coarse).is_file():
            raise InputError(f"coarse {self.coarse}: no such model file (expected a model.safetensors of "
                             f"`recon train pifu`)")
        self.sampling.validate()

    def main(self) -> int:
        from .training import train

        train(self)
        return 0
