"""PIFu-style single-image digitization: pixel-aligned implicit functions.

The public surface, the same as every method package's (:mod:`recon.methods`):

* :class:`PifuConfig` (``Config``) and :func:`named_config` (``"paper"``, ``"small"``);
  :class:`InferenceConfig`, how a model's occupancy becomes a surface;
* :func:`build_model`: a :class:`~pifu.model.PixelAlignedIF` (stacked-hourglass
  encoder, pixel-aligned query, occupancy MLP, depth maps);
* :func:`train` with :class:`TrainConfig` (one process, or DDP under ``torchrun``;
  the loop is :mod:`recon.train`'s);
* :func:`load` → :class:`~pifu.digitize.Reconstructor`, whose ``field(image, ...)`` is a
  :class:`recon.pipeline.MethodField` and ``digitize(image, ...)`` a mesh.

PIFuHD's parts grow beside it: :mod:`pifu.normals` (front/back normal nets) with
:mod:`pifu.normals_training` (``recon train normals``).

Heavy modules (torch) load on first use, so importing configs stays cheap.
"""

from __future__ import annotations

from pathlib import Path

from .config import EncoderConfig, HeadConfig, InferenceConfig, PifuConfig, named_config
from .data import AugmentConfig, SamplingConfig
from .train_config import TrainConfig

Config = PifuConfig

__all__ = [
    "Config",
    "PifuConfig",
    "EncoderConfig",
    "HeadConfig",
    "InferenceConfig",
    "named_config",
    "SamplingConfig",
    "AugmentConfig",
    "TrainConfig",
    "build_model",
    "train",
    "load",
    "SHIPPED_CHECKPOINT",
]

#: The small model trained by this code on synthetic scans (docs/PIFU.md, model card).
SHIPPED_CHECKPOINT = Path(__file__).parent / "weights" / "pifu_small.safetensors"


def build_model(cfg: PifuConfig):
    from .model import build_model as _build

    return _build(cfg)


def train(cfg: TrainConfig) -> dict:
    """Run (or resume) a training run; returns its last validation scores."""
    from .training import train as _train

    return _train(cfg)


def load(checkpoint=None, device="cpu"):
    """A :class:`~pifu.digitize.Reconstructor` of ``checkpoint`` (a model.safetensors),
    or of the shipped small model when None; a PIFuHD model file loads as
    :func:`pifu.hd.load` loads it (the same interface), so calibration and benches take either."""
    from recon.errors import InputError

    from .digitize import load as _load
    from .hd.checkpoint import is_hd_model_file

    path = Path(checkpoint) if checkpoint is not None else SHIPPED_CHECKPOINT
    if checkpoint is None and not path.is_file():
        raise InputError(f"the shipped checkpoint {path} is missing; pass --checkpoint (a model.safetensors)")
    if is_hd_model_file(path):
        from .hd import load as load_hd

        return load_hd(path, device)
    return _load(path, device)
