"""Neural Body-style sparse multi-view video reconstruction.

:mod:`neuralbody.sparse` (sparse voxel volumes, a pure-PyTorch sparse 3D convolution
and trilinear lookup, checked against dense ``conv3d`` and ``grid_sample``),
:mod:`neuralbody.render` (ray-box intersection, stratified samples, compositing),
:mod:`neuralbody.model` with :mod:`neuralbody.config` (structured latent codes on the
body's vertices, the sparse CNN, density and colour decoders; configs ``paper`` and
``cpu``), :mod:`neuralbody.data` (training rays from a video read by
:mod:`recon.video_set`), :mod:`neuralbody.region` (where samples are evaluated: near
the body or inside the training views' visual hull), :mod:`neuralbody.training`
(``recon video train VIDEO -o RUN``, on :mod:`recon.train`), :mod:`neuralbody.field`
(the per-frame density field), :mod:`neuralbody.reconstruct` (:func:`load` → meshes
through the shared pipeline, the level calibrated by silhouette IoU, renders of any
camera: ``recon video calibrate|mesh|render``), :mod:`neuralbody.bench_step` (the cost
of a training step by config and region: ``recon bench video-step``).
"""

from __future__ import annotations

from .config import NeuralBodyConfig, named_config

Config = NeuralBodyConfig

__all__ = ["Config", "NeuralBodyConfig", "named_config", "build_model", "train", "load", "SHIPPED_CHECKPOINT"]

#: No model ships: a Neural Body model belongs to one subject's video.
SHIPPED_CHECKPOINT = None


def build_model(cfg: NeuralBodyConfig, vertices: int, frames: int):
    """The network of one subject: ``vertices`` latent codes and ``frames`` appearance latents."""
    from .model import NeuralBody

    return NeuralBody(cfg, vertices, frames)


def train(cfg):
    """Run (or resume) a training run (:class:`neuralbody.training.TrainConfig`)."""
    from .training import train as _train

    return _train(cfg)


def load(checkpoint, device="cpu"):
    """A :class:`~neuralbody.reconstruct.VideoReconstructor` of a model file."""
    from recon.errors import InputError

    from .reconstruct import load as _load

    if checkpoint is None:
        raise InputError("checkpoint: Neural Body ships no model (each belongs to one video); pass the model.safetensors "
                         "of recon video train")
    return _load(checkpoint, device)
