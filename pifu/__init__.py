"""PIFu-style single-image digitization: pixel-aligned implicit functions.

The public surface (the same shape as every method package):

* :class:`PifuConfig` and :func:`named_config` (``"paper"``, ``"small"`` with depth
  maps, ``"small-pifu"`` without);
* :func:`build_model` (a :class:`PixelAlignedIF`: stacked-hourglass encoder,
  pixel-aligned query, occupancy MLP);
* :func:`train` with :class:`TrainConfig` (one process, or DDP under ``torchrun``);
* :func:`load` / :func:`load_reconstructor` → :class:`Reconstructor`, whose
  ``field(prepared)`` is a :class:`recon.field.Field` and ``digitize(image, ...)`` a mesh;
* :func:`segment_person`: the mask of a person in an image that comes without one
  (GrabCut seeded by a model of the background; what ``digitize`` falls back to).

Heavy modules (torch) load on first use, so importing configs stays cheap.
"""

from __future__ import annotations

from pathlib import Path

from .config import EncoderConfig, HeadConfig, PifuConfig, named_config
from .data import AugmentConfig, SamplingConfig
from .segment import segment_person
from .train_config import TrainConfig

__all__ = [
    "PifuConfig",
    "EncoderConfig",
    "HeadConfig",
    "named_config",
    "SamplingConfig",
    "AugmentConfig",
    "TrainConfig",
    "build_model",
    "train",
    "load",
    "load_reconstructor",
    "segment_person",
    "SHIPPED_CHECKPOINT",
]

#: The small model trained by this code on synthetic scans (see docs/PIFU.md).
SHIPPED_CHECKPOINT = Path(__file__).parent / "weights" / "pifu_small.safetensors"


def build_model(cfg: PifuConfig):
    from .model import build_model as _build

    return _build(cfg)


def train(cfg: TrainConfig) -> dict:
    from .train import train as _train

    return _train(cfg)


def load(checkpoint, device="cpu"):
    from .digitize import load as _load

    return _load(checkpoint, device)


def load_reconstructor(checkpoint=None, device="cpu"):
    """:func:`load` of ``checkpoint``, or of the shipped small model when None."""
    from recon.errors import InputError

    path = Path(checkpoint) if checkpoint is not None else SHIPPED_CHECKPOINT
    if checkpoint is None and not path.is_file():
        raise InputError(f"the shipped checkpoint {path} is missing; pass --checkpoint (a model.safetensors)")
    return load(path, device)
