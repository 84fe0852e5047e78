"""Volume rendering along camera rays: where a ray meets the body's box, where it is
sampled, and how densities and colours along it make one pixel (Neural Body's
``1 - exp(-σ Δ)`` opacity, as in NeRF).

Shapes: ``R`` rays, ``S`` samples per ray; origins and directions (R, 3) in metres,
depths ``t`` along unit directions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

__all__ = ["ray_box", "sample_depths", "Composite", "composite"]


def ray_box(origins: torch.Tensor, directions: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(near, far, hit)``, each (R,): where each ray enters and leaves the axis-aligned
    box ``[lo, hi]`` (3,) (slab method; ``near`` is 0 for a ray that starts inside), and
    whether it meets the box in front of its origin at all."""
    if origins.shape != directions.shape or origins.ndim != 2 or origins.shape[1] != 3:
        raise ValueError(f"origins and directions: expected two (R, 3) arrays, got {tuple(origins.shape)} and "
                         f"{tuple(directions.shape)}")
    with torch.no_grad():
        safe = torch.where(directions.abs() < 1e-12, torch.full_like(directions, 1e-12), directions)
    inv = 1.0 / safe
    t0, t1 = (lo - origins) * inv, (hi - origins) * inv
    near = torch.minimum(t0, t1).amax(1).clamp(min=0.0)
    far = torch.maximum(t0, t1).amin(1)
    return near, far, far > near


def sample_depths(near: torch.Tensor, far: torch.Tensor, count: int, *, generator: Optional[torch.Generator] = None,
                  stratified: bool = True) -> torch.Tensor:
    """(R, count) depths splitting each ray's ``[near, far]`` into ``count`` equal bins:
    one uniform draw in each bin (stratified; training) or each bin's start (evaluation,
    deterministic). Sample ``i`` stands for its bin up to the next sample (the last one
    up to ``far``), which is what :func:`composite` integrates."""
    if count < 1:
        raise ValueError(f"count: expected at least 1 sample per ray, got {count}")
    u = torch.arange(count, dtype=near.dtype, device=near.device)[None].expand(len(near), count)
    if stratified:
        u = u + torch.rand(u.shape, generator=generator, dtype=near.dtype).to(near.device)
    return near[:, None] + (far - near)[:, None] * (u / count)


@dataclass
class Composite:
    """What a ray renders: ``rgb`` (R, 3), ``opacity`` (R,) (the weights' sum, 1 - the
    transmittance through the box), ``depth`` (R,) (weight-averaged sample depth,
    undefined where opacity is 0) and the per-sample ``weights`` (R, S)."""

    rgb: torch.Tensor
    opacity: torch.Tensor
    depth: torch.Tensor
    weights: torch.Tensor


def composite(density: torch.Tensor, rgb: torch.Tensor, t: torch.Tensor, far: torch.Tensor,
              background: Optional[torch.Tensor] = None) -> Composite:
    """Alpha-composite samples front to back. ``density`` (R, S) ≥ 0 per metre, ``rgb``
    (R, S, 3), ``t`` (R, S) increasing depths, ``far`` (R,) where the last sample's
    interval ends; ``background`` (3,) or (R, 3) shows through what is left.

    Sample ``i`` covers ``Δ_i = t_{i+1} - t_i`` (the last, ``far - t_{S-1}``), has
    opacity ``α_i = 1 - exp(-σ_i Δ_i)`` and weight ``T_i α_i`` with transmittance
    ``T_i = exp(-Σ_{j<i} σ_j Δ_j)``. A constant density over ``[t_0, far]`` therefore
    gives ``opacity = 1 - exp(-σ (far - t_0))`` exactly, whatever the samples."""
    if density.shape != t.shape or rgb.shape != (*t.shape, 3) or far.shape != t.shape[:1]:
        raise ValueError(f"density (R, S), rgb (R, S, 3), t (R, S), far (R,): got {tuple(density.shape)}, "
                         f"{tuple(rgb.shape)}, {tuple(t.shape)}, {tuple(far.shape)}")
    delta = torch.cat([t[:, 1:] - t[:, :-1], (far[:, None] - t[:, -1:])], 1).clamp(min=0.0)
    tau = density * delta  # optical depth of each interval
    # transmittance up to each sample: exp of the exclusive cumulative sum (no product of
    # many (1 - α) factors, which loses precision)
    before = torch.cat([torch.zeros_like(tau[:, :1]), torch.cumsum(tau, 1)[:, :-1]], 1)
    weights = torch.exp(-before) * (1.0 - torch.exp(-tau))
    opacity = weights.sum(1)
    colour = (weights[..., None] * rgb).sum(1)
    if background is not None:
        colour = colour + (1.0 - opacity)[:, None] * background
    depth = (weights * t).sum(1) / opacity.clamp(min=1e-10)
    return Composite(colour, opacity, depth, weights)
