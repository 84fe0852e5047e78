"""The training command's settings (light: no torch import, so the CLI can build its flags)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from recon.errors import InputError

from .data import AugmentConfig, SamplingConfig

__all__ = ["TrainConfig"]


@dataclass
class TrainConfig:
    """Train a PIFu model on a synthetic single-image set."""

    data: Path = field(default=Path("out/single_image"), metadata={"help": "single-image set (recon synth single-image)", "positional": True, "metavar": "DATA"})
    output: Path = field(default=Path("out/pifu_run"), metadata={"help": "run folder (created; refused if it holds a run, unless --resume or --force)", "aliases": ("-o",)})
    config: Literal["small", "small-pifu", "paper"] = field(
        default="small", metadata={"help": "named model config (small-pifu: small without depth maps, as PIFu)"}
    )
    model_config: Optional[Path] = field(
        default=None, metadata={"help": "a model config JSON file (as pifu.config_to_dict writes it) instead of --config"}
    )
    widen: int = field(
        default=1,
        metadata={"help": "multiply the model config's encoder channels, stem channels and GroupNorm groups by this "
                          "integer (2: small's 64 channels become 128); with --init-weights of the narrower model, "
                          "the wide one starts as the same function"},
    )
    depth_quantiles: tuple[float, ...] = field(
        default=(),
        metadata={"help": "give the model config's depth maps these quantiles (e.g. 0.1 0.5 0.9; PifuConfig."
                          "depth_quantiles); with --init-weights of the model with one map per side, every quantile "
                          "starts as that map, the same function"},
    )
    steps: int = field(default=2000, metadata={"help": "optimizer steps"})
    batch_size: int = field(default=4, metadata={"help": "images per step (per process under DDP)"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    lr_decay_at: tuple[float, ...] = field(default=(0.7, 0.9), metadata={"help": "fractions of the run where the rate drops x0.1"})
    loss: Literal["bce-balanced", "mse"] = field(default="bce-balanced", metadata={"help": "PIFuHD's balanced BCE or PIFu's MSE"})
    depth_loss_weight: float = field(
        default=0.1,
        metadata={"help": "weight of the depth-map loss (L1 in depth-gap units) beside the occupancy loss, for models "
                          "with depth maps"},
    )
    facing_loss_weight: float = field(
        default=0.1,
        metadata={"help": "weight of the facing loss (squared error of the unit facing vector) beside the occupancy "
                          "loss, for models with facing"},
    )
    val_scans: int = field(default=2, metadata={"help": "scans of DATA held out for validation (0: validate on the training scans)"})
    val_scan_names: tuple[str, ...] = field(
        default=(),
        metadata={"help": "hold out these scans of DATA by folder name instead of the last --val-scans (which it "
                          "overrides): the validation scans stay the same when scans are added to a set"},
    )
    val_every: int = field(default=250, metadata={"help": "validate every N steps"})
    checkpoint_every: int = field(default=250, metadata={"help": "write checkpoint.pt every N steps"})
    log_every: int = field(default=10, metadata={"help": "log the loss every N steps"})
    seed: int = field(default=0, metadata={"help": "seed of initialisation and data order"})
    workers: int = field(default=0, metadata={"help": "data-loading worker processes (0: in the training process)"})
    device: Literal["auto", "cpu", "cuda"] = field(default="auto", metadata={"help": "where to train"})
    amp: bool = field(default=True, metadata={"help": "mixed precision (CUDA only)", "flag": "--amp"})
    channels_last: Literal["auto", "on", "off"] = field(
        default="auto",
        metadata={"help": "channels-last convolutions (auto: on CPU for encoders of >= 64 channels, where oneDNN "
                          "measured 1.5x faster; tiny encoders run faster without)"},
    )
    threads: int = field(default=0, metadata={"help": "torch CPU threads (0: torch's default)"})
    init_weights: Optional[Path] = field(
        default=None,
        metadata={"help": "start from these weights (a model.safetensors of the same config): fine-tuning, with a fresh optimizer; "
                          "weights with fewer optional parts (depth maps, facing), a narrower encoder (the "
                          "config widened by an integer factor) or one depth map per side where the model has "
                          "quantiles grow into the model, which starts as theirs"},
    )
    grown_lr_scale: float = field(
        default=1.0,
        metadata={"help": "learning-rate factor for the parts --init-weights grows (a new depth-map or facing head "
                          "learns from scratch while the rest fine-tunes)"},
    )
    facing_warmup_views: int = field(
        default=0,
        metadata={"help": "when --init-weights grows a facing head: first fit it alone on the frozen encoder's "
                          "features of this many augmented training views (0: no warm-up)"},
    )
    facing_warmup_steps: int = field(default=1500, metadata={"help": "steps (of 16 views) of that warm-up"})
    stop_after: Optional[int] = field(
        default=None,
        metadata={"help": "end this invocation after N steps (checkpointed; continue with --resume), e.g. for job time limits"},
    )
    resume: bool = field(default=False, metadata={"help": "continue the run in --output from its checkpoint.pt"})
    force: bool = field(default=False, metadata={"help": "start over in an existing run folder"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def validate(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise InputError(f"steps and batch_size: expected positive integers, got {self.steps}, {self.batch_size}")
        if self.widen < 1:
            raise InputError(f"widen: expected an integer factor >= 1, got {self.widen}")
        if not self.lr > 0:
            raise InputError(f"lr: expected a positive learning rate, got {self.lr}")
        if any(not 0 < f < 1 for f in self.lr_decay_at):
            raise InputError(f"lr_decay_at: expected fractions in (0, 1), got {list(self.lr_decay_at)}")
        if not self.depth_loss_weight >= 0:
            raise InputError(f"depth_loss_weight: expected a weight >= 0, got {self.depth_loss_weight}")
        if self.facing_warmup_views < 0 or self.facing_warmup_steps < 0:
            raise InputError(f"facing warm-up: expected counts >= 0, got {self.facing_warmup_views} views, "
                             f"{self.facing_warmup_steps} steps")
        if not self.grown_lr_scale > 0:
            raise InputError(f"grown_lr_scale: expected a positive factor, got {self.grown_lr_scale}")
        if not self.facing_loss_weight >= 0:
            raise InputError(f"facing_loss_weight: expected a weight >= 0, got {self.facing_loss_weight}")
        if self.val_scans < 0:
            raise InputError(f"val_scans: expected a count >= 0, got {self.val_scans}")
        for name in ("val_every", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise InputError(f"{name}: expected a positive step count, got {getattr(self, name)}")
        self.sampling.validate()

    def main(self) -> int:
        from .train import train

        train(self)
        return 0
