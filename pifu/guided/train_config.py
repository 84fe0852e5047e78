"""``recon train body-guided``'s settings (light: no torch import, so the CLI can build its flags)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from recon.errors import InputError

from ..train_config import TrainConfig

__all__ = ["GuidedTrainConfig"]


@dataclass
class GuidedTrainConfig(TrainConfig):
    """Train a body-guided PIFu model on a single-image set and its scans' bodies (one process; under torchrun: DDP)."""

    config: Literal["small-body"] = field(
        default="small-body", metadata={"help": "named model config: the small PIFu whose head also reads the body's "
                                                "features (pifu.body_features)"})

    def validate(self) -> None:
        super().validate()
        from ..training import model_config_of

        if not model_config_of(self).body_features:
            raise InputError(f"model_config {self.model_config}: `recon train body-guided` trains a model with body "
                             f"features (\"body_features\": true)")
