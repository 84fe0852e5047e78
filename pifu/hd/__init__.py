"""PIFuHD-style multi-level digitization: a coarse pixel-aligned level over the whole
subject, a fine level at twice its resolution for detail, linked by the coarse MLP's
features Ω, both reading front/back normal maps predicted from the image.

The public surface, the same as every method package's (:mod:`recon.methods`):

* :class:`PifuHDConfig` (``Config``) and :func:`named_config` (``"paper"``, ``"small"``,
  ``"small-no-normals"``, ``"small-fine-alone"``);
* :func:`build_model`: a :class:`~pifu.hd.model.MultiLevelIF`;
* :func:`train` with :class:`HDTrainConfig` (``recon train pifuhd``; the coarse level
  is trained first by ``recon train pifu --config small-normals``);
* :func:`load` → :class:`~pifu.hd.digitize.HDReconstructor`, whose ``field(image, ...)``
  is a :class:`recon.pipeline.MethodField` and ``digitize(image, ...)`` a mesh.
"""

from __future__ import annotations

from pathlib import Path

from .config import FineConfig, PifuHDConfig, named_hd_config
from .train_config import HDTrainConfig

Config = PifuHDConfig
named_config = named_hd_config

__all__ = ["Config", "PifuHDConfig", "FineConfig", "named_config", "HDTrainConfig", "build_model", "train", "load",
           "SHIPPED_CHECKPOINT"]

#: The small PIFuHD trained by this code (pifu/recipes/pifuhd-small.toml; docs/PIFU.md).
SHIPPED_CHECKPOINT = Path(__file__).parent.parent / "weights" / "pifuhd_small.safetensors"


def build_model(cfg: PifuHDConfig):
    from .model import MultiLevelIF

    return MultiLevelIF(cfg)


def train(cfg: HDTrainConfig) -> dict:
    """Run (or resume) a training run of the fine level; returns its last validation scores."""
    from .training import train as _train

    return _train(cfg)


def load(checkpoint=None, device="cpu"):
    """An :class:`~pifu.hd.digitize.HDReconstructor` of ``checkpoint`` (a PIFuHD
    model.safetensors), or of the shipped small model when None."""
    from recon.errors import InputError

    from .digitize import load as _load

    path = Path(checkpoint) if checkpoint is not None else SHIPPED_CHECKPOINT
    if checkpoint is None and not path.is_file():
        raise InputError(f"the shipped PIFuHD model {path} is missing; pass --checkpoint (a model.safetensors of "
                         f"`recon train pifuhd`)")
    return _load(path, device)
