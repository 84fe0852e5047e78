"""The pixel-aligned implicit function: encoder, pixel-aligned query, occupancy head.

Query points are given in *normalised view coordinates* (see :mod:`pifu.frame`):
``x, y`` in [-1, 1] across the image (``grid_sample``'s convention with
``align_corners=False``, so pixel ``i``'s centre is ``2 (i + 0.5) / W - 1``) and
``z`` the depth from the subject's centre plane in the same units. The head sees
``[feature(x, y), z]`` (optionally with sin/cos of z at ``depth_frequencies``
octaves) and returns the occupancy probability.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import HeadConfig, PifuConfig
from .hourglass import HourglassEncoder

__all__ = ["OccupancyHead", "PixelAlignedIF", "sample_pixel_features", "build_model", "count_parameters"]


def sample_pixel_features(maps: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Bilinear features (B, C, N) of ``maps`` (B, C, h, w) at normalised image points
    ``xy`` (B, N, 2) (x right, y down, in [-1, 1]); zero outside the image."""
    if xy.ndim != 3 or xy.shape[-1] != 2:
        raise ValueError(f"xy: expected shape (B, N, 2), got {tuple(xy.shape)}")
    out = F.grid_sample(maps, xy.unsqueeze(2).to(maps.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)
    return out[..., 0]


class OccupancyHead(nn.Module):
    """PIFu's SurfaceClassifier as 1×1 convolutions over points: leaky ReLU hidden
    layers, the input feature concatenated into the ``skip_layers``, sigmoid output."""

    def __init__(self, in_dim: int, cfg: HeadConfig) -> None:
        super().__init__()
        cfg.validate()
        self.skips = set(cfg.skip_layers)
        self.slope = cfg.negative_slope
        layers, prev = [], in_dim
        for i, width in enumerate(cfg.hidden):
            layers.append(nn.Conv1d(prev + (in_dim if i in self.skips else 0), width, 1))
            prev = width
        self.hidden = nn.ModuleList(layers)
        self.out = nn.Conv1d(prev, 1, 1)

    def forward(self, feat: torch.Tensor, return_logits: bool = False) -> torch.Tensor:
        """feat (B, D, N) → occupancy (B, N) in [0, 1] (or its logits)."""
        x = feat
        for i, layer in enumerate(self.hidden):
            if i in self.skips:
                x = torch.cat([x, feat], 1)
            x = F.leaky_relu(layer(x), self.slope)
        logits = self.out(x)[:, 0]
        return logits if return_logits else torch.sigmoid(logits)


class PixelAlignedIF(nn.Module):
    """PIFu: ``f(F(x_img), z) = occupancy``, one head shared by every stack's features."""

    def __init__(self, cfg: PifuConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.encoder = HourglassEncoder(cfg.encoder)
        self.head = OccupancyHead(cfg.feature_dim, cfg.head)

    def encode(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images (B, 3, S, S) in [-1, 1], S = ``cfg.image_size`` → per-stack maps."""
        s = self.cfg.image_size
        if images.ndim != 4 or images.shape[1:] != (3, s, s):
            raise ValueError(f"images: expected shape (B, 3, {s}, {s}), got {tuple(images.shape)}")
        return self.encoder(images)

    def query(self, maps: list[torch.Tensor], points: torch.Tensor, *, all_stacks: bool = False, logits: bool = False):
        """Occupancy at normalised view points (B, N, 3): (B, N) from the last stack, or
        a list over stacks with ``all_stacks`` (intermediate supervision)."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        z = self.depth_features(points[..., 2].to(maps[0].dtype))
        chosen = maps if all_stacks else maps[-1:]
        out = [self.head(torch.cat([sample_pixel_features(m, points[..., :2]), z], 1), logits) for m in chosen]
        return out if all_stacks else out[0]

    def depth_features(self, z: torch.Tensor) -> torch.Tensor:
        """(B, N) normalised depth → (B, 1 + 2K, N): z, then sin/cos(2^k π z) for k < K."""
        k = self.cfg.depth_frequencies
        if k == 0:
            return z.unsqueeze(1)
        f = (2.0 ** torch.arange(k, device=z.device, dtype=z.dtype)) * math.pi
        a = z.unsqueeze(1) * f[None, :, None]
        return torch.cat([z.unsqueeze(1), torch.sin(a), torch.cos(a)], 1)

    def forward(self, images: torch.Tensor, points: torch.Tensor) -> list[torch.Tensor]:
        """Training forward: per-stack occupancy logits (B, N)."""
        return self.query(self.encode(images), points, all_stacks=True, logits=True)


def build_model(cfg: PifuConfig) -> PixelAlignedIF:
    return PixelAlignedIF(cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
