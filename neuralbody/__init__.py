"""Neural Body-style sparse multi-view video reconstruction (in progress).

What exists: :mod:`neuralbody.sparse` (sparse voxel volumes, a pure-PyTorch sparse 3D
convolution and trilinear lookup, checked against dense ``conv3d`` and
``grid_sample``), :mod:`neuralbody.render` (ray-box intersection, stratified samples,
alpha compositing), :mod:`neuralbody.model` with :mod:`neuralbody.config` (structured
latent codes on the body's vertices, the sparse CNN, density and colour decoders;
configs ``paper`` and ``cpu``), :mod:`neuralbody.data` (training rays from a video
read by :mod:`recon.video_set`), :mod:`neuralbody.training` (the task on
:mod:`recon.train`: ``python -m neuralbody.training VIDEO -o RUN``; under
``torchrun``, DDP), :mod:`neuralbody.field` (the band around the body where samples
are evaluated; the per-frame density field), :mod:`neuralbody.checkpoint`. Level
calibration, meshing through the shared pipeline, novel views, the ``recon video``
commands and the benchmark come next; until then the method is not in
:mod:`recon.methods`' registry.
"""

from __future__ import annotations

from .config import NeuralBodyConfig, named_config

Config = NeuralBodyConfig

__all__ = ["Config", "NeuralBodyConfig", "named_config", "build_model"]


def build_model(cfg: NeuralBodyConfig, vertices: int, frames: int):
    """The network of one subject: ``vertices`` latent codes and ``frames`` appearance latents."""
    from .model import NeuralBody

    return NeuralBody(cfg, vertices, frames)
