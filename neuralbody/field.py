"""The per-frame density field of a trained model, for the shared pipeline:
:class:`NeuralBodyField` is one frame's density in world metres for
:func:`recon.pipeline.field_to_mesh`, empty outside the frame's
:class:`neuralbody.region.SampleRegion` (where the person can be)."""

from __future__ import annotations

import numpy as np
import torch

from recon.field import Bounds, Field, FieldKind

__all__ = ["NeuralBodyField"]


class NeuralBodyField(Field):
    """One frame's density (per metre) at world points, zero outside ``region`` (a
    :class:`neuralbody.region.SampleRegion`). ``to_body(points) -> points`` maps world
    to body frame; bounds are the world box ``world_lo``, ``world_hi`` (3,)."""

    def __init__(self, model, volumes, to_body, region, world_lo: np.ndarray, world_hi: np.ndarray,
                 level: float) -> None:
        super().__init__(Bounds(tuple(float(v) for v in world_lo), tuple(float(v) for v in world_hi)),
                         FieldKind.DENSITY, level=level)
        self.model, self.volumes, self.to_body, self.region = model, volumes, to_body, region
        self.evaluated = 0  # network evaluations (points inside the region), for the stats

    @torch.no_grad()
    def forward(self, points: torch.Tensor) -> torch.Tensor:
        points = points.to(torch.float32)
        body = self.to_body(points)
        keep = self.region.contains(points, body)
        out = torch.zeros(len(points), dtype=torch.float32)
        if keep.any():
            out[keep] = self.model.density(self.volumes, body[keep]).float()
            self.evaluated += int(keep.sum())
        return out
