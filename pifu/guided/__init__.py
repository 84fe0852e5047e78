"""Body-guided digitization (ICON-style): an anny body fitted to the image gives the
pixel-aligned implicit function local features of the body at every query point
(signed distance, normal, gaps to the body's front and back: :mod:`pifu.body_features`),
which say how far a limb reaches towards or away from the camera where the image
alone cannot.

The public surface, the same as every method package's (:mod:`recon.methods`):

* ``Config`` (:class:`pifu.config.PifuConfig`, ``body_features`` on) and
  :func:`named_config` (``"small-body"``);
* :func:`build_model`: a :class:`~pifu.model.PixelAlignedIF` reading body features;
* :func:`train` with :class:`GuidedTrainConfig` (``recon train body-guided``: PIFu's
  trainer on the scans' own bodies, perturbed as a fit is wrong);
* :func:`load` → :class:`~pifu.guided.digitize.GuidedReconstructor`: fits the body
  (:mod:`recon.bodyfit`) and digitizes with it, or falls back to the unguided PIFu
  model when the fit cannot explain the image.
"""

from __future__ import annotations

from pathlib import Path

from ..config import PifuConfig
from .train_config import GuidedTrainConfig

Config = PifuConfig

__all__ = ["Config", "named_config", "GuidedTrainConfig", "build_model", "train", "load", "SHIPPED_CHECKPOINT"]

#: The small body-guided model trained by this code (docs/PIFU.md, "Body-guided").
SHIPPED_CHECKPOINT = Path(__file__).parent.parent / "weights" / "body_guided_small.safetensors"


def named_config(name: str = "small-body") -> PifuConfig:
    """A named PIFu config that reads body features: ``"small-body"``, or any of
    :func:`pifu.config.named_config`'s names with body features added (``"small"`` gives
    ``"small-body"``'s shape)."""
    import dataclasses

    from ..config import named_config as _named

    cfg = _named(name)
    if not cfg.body_features:
        cfg = dataclasses.replace(cfg, name=f"{name}-body", body_features=True)
        cfg.validate()
    return cfg


def build_model(cfg: PifuConfig):
    from ..model import build_model as _build

    return _build(cfg)


def train(cfg: GuidedTrainConfig) -> dict:
    """Run (or resume) a training run; returns its last validation scores."""
    from ..training import train as _train

    return _train(cfg)


def load(checkpoint=None, device="cpu"):
    """A :class:`~pifu.guided.digitize.GuidedReconstructor` of ``checkpoint`` (a
    model.safetensors with body features), or of the shipped one when None; it falls
    back to the shipped unguided PIFu model."""
    from recon.errors import InputError

    from .digitize import load as _load

    path = Path(checkpoint) if checkpoint is not None else SHIPPED_CHECKPOINT
    if checkpoint is None and not path.is_file():
        raise InputError(f"the shipped body-guided model {path} is missing; pass --checkpoint (a model.safetensors "
                         f"of `recon train body-guided`)")
    return _load(path, device)
