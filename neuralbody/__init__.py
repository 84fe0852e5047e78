"""Neural Body-style sparse multi-view video reconstruction (in progress).

What exists: :mod:`neuralbody.sparse` (sparse voxel volumes, a pure-PyTorch sparse 3D
convolution and trilinear lookup, checked against dense ``conv3d`` and
``grid_sample``), :mod:`neuralbody.render` (ray-box intersection, stratified samples,
alpha compositing), :mod:`neuralbody.model` with :mod:`neuralbody.config` (structured
latent codes on the body's vertices, the sparse CNN, density and colour decoders;
configs ``paper`` and ``cpu``). The video reader is :mod:`recon.video_set`. Training
on :mod:`recon.train`, the per-frame density field for the shared pipeline and the
``recon video`` commands come next; until then the method is not in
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
