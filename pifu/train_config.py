"""The training command's settings (light: no torch import, so the CLI can build its flags)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from recon.errors import InputError
from recon.train.config import TrainerConfig

from .body_data import BodyNoiseConfig
from .data import AugmentConfig, SamplingConfig

__all__ = ["TrainConfig"]


@dataclass
class TrainConfig:
    """Train a PIFu model on a single-image set (one process; under torchrun: DDP)."""

    data: Path = field(metadata={"help": "single-image set (recon synth single-image)", "positional": True,
                                 "metavar": "DATA"})
    trainer: TrainerConfig = field(metadata={"group": "run"})
    config: Literal["small", "paper", "small-normals", "paper-normals", "small-body"] = field(
        default="small", metadata={"help": "named model config (-normals: the encoder also sees normal maps; "
                                           "small-body: the head also reads a body's features, the body-guided "
                                           "method)"})
    model_config: Optional[Path] = field(
        default=None, metadata={"help": "a model config JSON file (as pifu.config.config_to_dict writes it) instead of --config"}
    )
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    lr_decay_at: tuple[float, ...] = field(default=(0.7, 0.9), metadata={"help": "fractions of the run where the rate drops x0.1"})
    loss: Literal["bce-balanced", "mse"] = field(default="bce-balanced", metadata={"help": "PIFuHD's balanced BCE or PIFu's MSE"})
    depth_loss_weight: float = field(
        default=0.1,
        metadata={"help": "weight of the depth-map loss (L1 in depth-gap units) beside the occupancy loss, for models "
                          "with depth maps"},
    )
    val_scans: int = field(default=2, metadata={"help": "scans of DATA held out for validation (0: validate on the training scans)"})
    val_scan_names: tuple[str, ...] = field(
        default=(),
        metadata={"help": "hold out these scans of DATA by folder name instead of the last --val-scans (which it "
                          "overrides): the validation scans stay the same when scans are added to a set"},
    )
    channels_last: Literal["auto", "on", "off"] = field(
        default="auto",
        metadata={"help": "channels-last convolutions (auto: on CPU for encoders of >= 64 channels, where oneDNN "
                          "runs them faster)"},
    )
    init_weights: Optional[Path] = field(
        default=None,
        metadata={"help": "start from these weights (a model.safetensors of the same model config, or of the same "
                          "config without normal maps: their weights start at zero): fine-tuning, with a fresh "
                          "optimizer"},
    )
    normal_source: Literal["predicted", "gt"] = field(
        default="predicted",
        metadata={"help": "for a model with normal maps: the normal net's maps (what it is given when digitizing) or "
                          "the scan's true normals (PIFuHD's first stage, and the upper bound)"},
    )
    normal_net: Optional[Path] = field(
        default=None,
        metadata={"help": "the normal net for --normal-source predicted (default: the shipped one, "
                          "pifu/weights/normals_small.safetensors)"},
    )
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    body: BodyNoiseConfig = field(default_factory=BodyNoiseConfig)

    def validate(self) -> None:
        self.trainer.validate()
        if not self.lr > 0:
            raise InputError(f"lr: expected a positive learning rate, got {self.lr}")
        if any(not 0 < f < 1 for f in self.lr_decay_at):
            raise InputError(f"lr_decay_at: expected fractions in (0, 1), got {list(self.lr_decay_at)}")
        if not self.depth_loss_weight >= 0:
            raise InputError(f"depth_loss_weight: expected a weight >= 0, got {self.depth_loss_weight}")
        if self.val_scans < 0:
            raise InputError(f"val_scans: expected a count >= 0, got {self.val_scans}")
        self.sampling.validate()
        self.body.validate()

    def main(self) -> int:
        from .training import train

        train(self)
        return 0
