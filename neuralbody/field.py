"""The per-frame field of a trained model, for the shared pipeline:
:class:`NeuralBodyField` is one frame's density (or, for an SDF model, signed
distance) in world metres for :func:`recon.pipeline.field_to_mesh`, empty outside the
frame's :class:`neuralbody.region.SampleRegion` (where the person can be)."""

from __future__ import annotations

import numpy as np
import torch

from recon.field import Bounds, Field, FieldKind

__all__ = ["NeuralBodyField"]


class NeuralBodyField(Field):
    """One frame's density (per metre) at world points, zero outside ``region`` (a
    :class:`neuralbody.region.SampleRegion`); for an SDF model its signed distance
    (metres), ``outside_m`` outside the region. ``to_body(points) -> points`` maps world
    to body frame; bounds are the world box ``world_lo``, ``world_hi`` (3,)."""

    def __init__(self, model, volumes, to_body, region, world_lo: np.ndarray, world_hi: np.ndarray,
                 level: float, outside_m: float = 0.1) -> None:
        kind = FieldKind.SIGNED_DISTANCE if model.is_sdf else FieldKind.DENSITY
        super().__init__(Bounds(tuple(float(v) for v in world_lo), tuple(float(v) for v in world_hi)), kind,
                         level=level)
        self.model, self.volumes, self.to_body, self.region = model, volumes, to_body, region
        self.empty = float(outside_m) if model.is_sdf else 0.0  # the value where nobody can be
        self.evaluated = 0  # network evaluations (points inside the region), for the stats

    @torch.no_grad()
    def forward(self, points: torch.Tensor) -> torch.Tensor:
        points = points.to(torch.float32)
        body = self.to_body(points)
        keep = self.region.contains(points, body)
        out = torch.full((len(points),), self.empty, dtype=torch.float32)
        if keep.any():
            query = self.model.signed_distance if self.model.is_sdf else self.model.density
            out[keep] = query(self.volumes, body[keep]).float()
            self.evaluated += int(keep.sum())
        return out
