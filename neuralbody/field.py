"""Where the person can be, and the per-frame density field for the shared pipeline.

Model no more than the scene needs: the person lies within a band around the posed
body, so samples outside it are empty by definition and never reach the network.
:class:`BodyBand` answers "is this point within ``band_m`` of a body vertex?" from a
sparse set of voxels (the vertices' cells, dilated), without a dense volume.
:class:`NeuralBodyField` is one frame's density, in world metres, for
:func:`recon.pipeline.field_to_mesh`.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from recon.field import Bounds, Field, FieldKind

from .sparse import lookup, voxel_keys

__all__ = ["BodyBand", "NeuralBodyField"]


def _first_of_each(keys: torch.Tensor) -> torch.Tensor:
    """Indices of one element of each distinct key."""
    _, inverse = torch.unique(keys, return_inverse=True)
    return torch.zeros(int(inverse.max()) + 1, dtype=torch.int64).scatter_(0, inverse, torch.arange(len(keys)))


class BodyBand:
    """The points within at least ``band_m`` of some vertex (and within at most
    ``band_m + √3 cell`` of one): the vertices' cells of side ``cell_m``, dilated by
    ``ceil(band_m / cell_m)`` cells in every direction. Points and vertices (V, 3) in
    one frame (the body frame)."""

    def __init__(self, vertices: torch.Tensor, band_m: float, cell_m: float | None = None) -> None:
        if not band_m > 0:
            raise ValueError(f"band_m: expected a positive band in metres, got {band_m}")
        self.cell = float(cell_m or band_m / 2)
        reach = math.ceil(band_m / self.cell)
        cells = torch.floor(vertices.detach().double() / self.cell).to(torch.int64)
        cells = cells[_first_of_each(voxel_keys(cells))]  # one per occupied cell
        r = torch.arange(-reach, reach + 1)
        offsets = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        self.keys = torch.unique(voxel_keys((cells[:, None, :] + offsets[None]).reshape(-1, 3)), sorted=True)
        lo = vertices.detach().double().amin(0) - band_m - self.cell
        hi = vertices.detach().double().amax(0) + band_m + self.cell
        self.lo, self.hi = lo, hi

    def contains(self, points: torch.Tensor) -> torch.Tensor:
        """(N,) bool for points (N, 3)."""
        cells = torch.floor(points.detach().double() / self.cell).to(torch.int64)
        inside_box = ((points >= self.lo.to(points.dtype)) & (points <= self.hi.to(points.dtype))).all(1)
        out = torch.zeros(len(points), dtype=torch.bool, device=points.device)
        if inside_box.any():
            out[inside_box] = lookup(self.keys, voxel_keys(cells[inside_box])) >= 0
        return out


class NeuralBodyField(Field):
    """One frame's density (per metre) at world points, zero outside the band around
    the posed body. ``to_body(points) -> points`` maps world to body frame; bounds are
    the world box of the band."""

    def __init__(self, model, volumes, to_body, band: BodyBand, world_lo: np.ndarray, world_hi: np.ndarray,
                 level: float) -> None:
        super().__init__(Bounds(tuple(float(v) for v in world_lo), tuple(float(v) for v in world_hi)),
                         FieldKind.DENSITY, level=level)
        self.model, self.volumes, self.to_body, self.band = model, volumes, to_body, band
        self.evaluated = 0  # network evaluations (points inside the band), for the stats

    @torch.no_grad()
    def forward(self, points: torch.Tensor) -> torch.Tensor:
        body = self.to_body(points.to(torch.float32))
        keep = self.band.contains(body)
        out = torch.zeros(len(points), dtype=torch.float32)
        if keep.any():
            out[keep] = self.model.density(self.volumes, body[keep]).float()
            self.evaluated += int(keep.sum())
        return out
