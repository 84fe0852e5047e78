"""PIFuHD's two levels over one crop: the coarse PIFu level, the fine level, Ω.

Both levels see the same square crop of the subject, the coarse one at
``coarse.image_size`` and the fine one at ``fine.image_size`` (twice as many pixels a
side in PIFuHD), so a point's normalised view coordinates (:mod:`pifu.frame`) are the
same for both. In training the fine encoder sees a window of its image (PIFuHD: 512²
of 1024²); :func:`window_coordinates` takes a point's coordinates over the whole image
to the window's, so the point reads the fine feature of the same pixel.

Shapes: coarse input (B, Ic, Sc, Sc), fine input (B, If, Sf, Sf) (RGB in [-1, 1], then
any normal maps), points (B, N, 3) normalised view coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
from torch import nn

from ..hourglass import HourglassEncoder
from ..model import OccupancyHead, PixelAlignedIF, depth_encoding, sample_pixel_features
from ..normals import NormalNet
from .config import PifuHDConfig

__all__ = ["Window", "LevelMaps", "MultiLevelIF", "window_coordinates"]


@dataclass(frozen=True)
class Window:
    """Square windows of the fine images of a batch: each item's top-left pixel
    ``origin`` (B, 2) as (x0, y0), and the side ``size``, in fine pixels of an image of
    side ``full``."""

    origin: torch.Tensor
    size: int
    full: int


def window_coordinates(xy: torch.Tensor, window: Optional[Window]) -> torch.Tensor:
    """Normalised image coordinates (B, N, 2) over the whole image → over each item's
    window (the same point of the picture; None: the whole image). With
    ``align_corners=False`` a coordinate u lies at pixel position ``(u + 1) / 2 · full``;
    in the window, that minus its origin."""
    if window is None:
        return xy
    origin = window.origin.to(xy.device, xy.dtype)[:, None, :]
    return ((xy + 1) * (window.full / 2) - origin) * (2 / window.size) - 1


@dataclass
class LevelMaps:
    """One encoding of a batch: the coarse level's per-stack maps, the fine level's map
    (B, C, h, w) of the whole fine image or of ``window``."""

    coarse: list[torch.Tensor]
    fine: torch.Tensor
    window: Optional[Window] = None


class MultiLevelIF(nn.Module):
    """``fine(F_fine(x_img), Ω(x))``: PIFuHD's occupancy, with the coarse level's own
    occupancy and depth maps beside it. ``normal_net`` (when a level sees normal maps)
    is carried along so that one file holds everything digitizing needs."""

    def __init__(self, cfg: PifuHDConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.coarse = PixelAlignedIF(cfg.coarse)
        self.fine_encoder = HourglassEncoder(cfg.fine.encoder, cfg.fine.in_channels)
        self.fine_head = OccupancyHead(cfg.fine_feature_dim, cfg.fine.head)
        self.normal_net = NormalNet(cfg.normal_net) if cfg.normal_net is not None else None
        if cfg.fine.residual:  # a correction that starts at zero: both levels start as the coarse one
            nn.init.zeros_(self.fine_head.out.weight)
            nn.init.zeros_(self.fine_head.out.bias)
        self.detach_omega = True  # the coarse level frozen (PIFuHD's first fine stage); training may clear it

    @property
    def depth_head(self):
        """The coarse level's depth maps (what carving reads)."""
        return self.coarse.depth_head

    def encode(self, coarse_input: torch.Tensor, fine_input: torch.Tensor, window: Optional[Window] = None) -> LevelMaps:
        """Both levels' maps; ``fine_input`` is the window's pixels when ``window`` is given."""
        fs = self.cfg.fine.image_size if window is None else window.size
        if fine_input.ndim != 4 or fine_input.shape[1:] != (self.cfg.fine.in_channels, fs, fs):
            raise ValueError(f"fine_input: expected shape (B, {self.cfg.fine.in_channels}, {fs}, {fs}), got "
                             f"{tuple(fine_input.shape)}")
        if self.detach_omega:
            with torch.no_grad():
                coarse = self.coarse.encode(coarse_input)
        else:
            coarse = self.coarse.encode(coarse_input)
        return LevelMaps(coarse, self.fine_encoder(fine_input)[-1], window)

    def omega(self, maps: LevelMaps, points: torch.Tensor):
        """``(coarse logits (B, N), Ω (B, H, N))`` at ``points``; both detached while the
        coarse level is frozen."""
        lg, om = self.coarse.query_hidden(maps.coarse, points, self.cfg.omega_layer, logits=True)
        return (lg.detach(), om.detach()) if self.detach_omega else (lg, om)

    def query_levels(self, maps: LevelMaps, points: torch.Tensor, *, logits: bool = False):
        """``(fine occupancy (B, N), coarse occupancy (B, N))`` at normalised view points
        (or their logits). With ``fine.residual`` the fine logit is the coarse one plus
        the fine MLP's correction."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        coarse, om = self.omega(maps, points)
        feat = sample_pixel_features(maps.fine, window_coordinates(points[..., :2], maps.window))
        if self.cfg.fine.omega:
            link = om.to(feat.dtype)
        else:
            link = depth_encoding(points[..., 2].to(feat.dtype), self.cfg.fine.depth_frequencies)
        fine = self.fine_head(torch.cat([feat, link], 1), return_logits=True)
        if self.cfg.fine.residual:
            fine = fine + coarse.to(fine.dtype)
        return (fine, coarse) if logits else (torch.sigmoid(fine), torch.sigmoid(coarse))

    def query(self, maps: LevelMaps, points: torch.Tensor, *, logits: bool = False) -> torch.Tensor:
        """The fine level's occupancy (B, N) (or logits)."""
        return self.query_levels(maps, points, logits=logits)[0]

    def query_with_depth(self, maps: LevelMaps, points: torch.Tensor):
        """The fine occupancy (B, N) with the coarse level's (front, back) depths at
        the points' pixels (:meth:`pifu.model.PixelAlignedIF.query_with_depth`)."""
        front, back = self.coarse.depth_bounds_of(maps.coarse, points[..., :2])
        return self.query(maps, points), front, back

    def depth_bounds_of(self, maps: LevelMaps, xy: torch.Tensor):
        return self.coarse.depth_bounds_of(maps.coarse, xy)

    @staticmethod
    def batch_size(maps: LevelMaps) -> int:
        return maps.fine.shape[0]

    def forward(self, coarse_input: torch.Tensor, fine_input: torch.Tensor, points: torch.Tensor,
                window: Optional[Window] = None):
        """Training forward: the fine level's logits (B, N) at ``points``, and when the
        coarse level trains too (Ω not detached) its per-stack logits and depth maps
        (:meth:`pifu.model.PixelAlignedIF.forward`; empty lists while it is frozen)."""
        maps = self.encode(coarse_input, fine_input, window)
        fine = self.query(maps, points, logits=True)
        if self.detach_omega:
            return fine, [], []
        return fine, self.coarse.query(maps.coarse, points, all_stacks=True, logits=True), \
            self.coarse.depth_maps(maps.coarse)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The fine level's parameters, and the coarse level's too when Ω is not detached
        (end to end); never the normal net's."""
        params = list(self.fine_encoder.parameters()) + list(self.fine_head.parameters())
        return params + ([] if self.detach_omega else list(self.coarse.parameters()))
