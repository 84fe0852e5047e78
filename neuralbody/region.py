"""Where the person can be: the samples a frame's network evaluates.

Model no more than the scene needs. A sample can hold the person only near the posed
body or inside the training views' visual hull; everywhere else it is empty by
definition and never reaches the network. :class:`SampleRegion` is that set for one
frame, of one of three kinds:

* ``"band+hull"`` (the default): within ``band_m`` of the posed body, or inside the
  visual hull of the training masks (clothes far from the body, e.g. a skirt);
* ``"band"``: within ``band_m`` of the posed body only;
* ``"box"``: every sample in the body's box (Neural Body's own sampling; the reference
  the others' speed-up is measured against).

:class:`BodyBand` answers "is this point within ``band_m`` of a body vertex?" from a
sparse set of voxels (the vertices' cells, dilated), without a dense volume.
"""

from __future__ import annotations

import math
from typing import Literal, Optional

import torch

from recon.visual_hull import MaskHull

from .sparse import lookup, voxel_keys

__all__ = ["BodyBand", "SampleRegion", "frame_region", "REGION_KINDS", "RegionKind"]

RegionKind = Literal["band+hull", "band", "box"]
REGION_KINDS: tuple[str, ...] = ("band+hull", "band", "box")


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


class SampleRegion:
    """One frame's region of kind ``kind`` (see the module doc): ``band`` in the body
    frame, ``hull`` (a :class:`recon.visual_hull.MaskHull`) in the world frame."""

    def __init__(self, kind: str, band: Optional[BodyBand] = None, hull: Optional[MaskHull] = None) -> None:
        if kind not in REGION_KINDS:
            raise ValueError(f"kind: expected one of {REGION_KINDS}, got {kind!r}")
        if kind != "box" and band is None or kind == "band+hull" and hull is None:
            raise ValueError(f"a {kind!r} region needs {'a band and a hull' if kind == 'band+hull' else 'a band'}")
        self.kind, self.band, self.hull = kind, band, hull

    def contains(self, world: torch.Tensor, body: torch.Tensor) -> torch.Tensor:
        """(N,) bool for the same points (N, 3) in the world and in the body frame."""
        if self.kind == "box":
            return torch.ones(len(world), dtype=torch.bool, device=world.device)
        keep = self.band.contains(body)
        if self.kind == "band+hull":
            rest = ~keep
            if rest.any():  # the hull only where the band says no
                keep[rest] = self.hull.contains(world[rest]).to(keep.device)
        return keep


def frame_region(kind: str, vertices_body: torch.Tensor, band_m: float, hull: Optional[MaskHull] = None
                 ) -> SampleRegion:
    """The :class:`SampleRegion` of one frame from its posed vertices (V, 3) in the body
    frame and, for ``"band+hull"``, its training masks' hull."""
    band = BodyBand(vertices_body, band_m) if kind != "box" else None
    return SampleRegion(kind, band, hull)
