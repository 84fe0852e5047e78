"""Stacked-hourglass image encoder (Newell et al.; PIFu's HGFilter), with GroupNorm.

``HourglassEncoder(cfg, in_channels)(images)`` maps images (B, in_channels, H, W) to one feature map per
stack, each (B, C, H/d, W/d) with ``d = cfg.downsample``. Every stack's map is
supervised during training (intermediate supervision); inference uses the last.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import EncoderConfig

__all__ = ["ConvBlock", "Hourglass", "HourglassEncoder"]


class ConvBlock(nn.Module):
    """Pre-activation residual block of three 3×3 convolutions whose outputs (C/2, C/4,
    C/4) are concatenated (the hierarchical block of Bulat & Tzimiropoulos)."""

    def __init__(self, cin: int, cout: int, groups: int) -> None:
        super().__init__()
        half, quarter = cout // 2, cout // 4
        self.n1, self.c1 = nn.GroupNorm(groups, cin), nn.Conv2d(cin, half, 3, padding=1, bias=False)
        self.n2, self.c2 = nn.GroupNorm(groups, half), nn.Conv2d(half, quarter, 3, padding=1, bias=False)
        self.n3, self.c3 = nn.GroupNorm(groups, quarter), nn.Conv2d(quarter, cout - half - quarter, 3, padding=1, bias=False)
        self.skip = (
            nn.Sequential(nn.GroupNorm(groups, cin), nn.ReLU(True), nn.Conv2d(cin, cout, 1, bias=False))
            if cin != cout
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.c1(F.relu(self.n1(x)))
        b = self.c2(F.relu(self.n2(a)))
        c = self.c3(F.relu(self.n3(b)))
        return torch.cat([a, b, c], 1) + self.skip(x)


class Hourglass(nn.Module):
    """One hourglass of recursion ``depth``: pool, recurse, upsample, add the skip."""

    def __init__(self, depth: int, channels: int, groups: int) -> None:
        super().__init__()
        self.up = ConvBlock(channels, channels, groups)
        self.low1 = ConvBlock(channels, channels, groups)
        self.low2 = Hourglass(depth - 1, channels, groups) if depth > 1 else ConvBlock(channels, channels, groups)
        self.low3 = ConvBlock(channels, channels, groups)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        low = self.low3(self.low2(self.low1(F.avg_pool2d(x, 2))))
        return self.up(x) + F.interpolate(low, size=x.shape[-2:], mode="nearest")


class HourglassEncoder(nn.Module):
    """Stem (7×7 stride-2 convolution, blocks, optional pooling) then ``stacks`` hourglasses."""

    def __init__(self, cfg: EncoderConfig, in_channels: int = 3) -> None:
        super().__init__()
        cfg.validate()
        g, s, c = cfg.groups, cfg.stem_channels, cfg.channels
        self.cfg, self.in_channels = cfg, int(in_channels)
        self.stem = nn.Sequential(nn.Conv2d(self.in_channels, s, 7, stride=2, padding=3), nn.GroupNorm(g, s), nn.ReLU(True))
        self.block1 = ConvBlock(s, 2 * s, g)
        self.block2 = ConvBlock(2 * s, 2 * s, g)
        self.block3 = ConvBlock(2 * s, c, g)
        self.hourglasses = nn.ModuleList(Hourglass(cfg.depth, c, g) for _ in range(cfg.stacks))
        self.tops = nn.ModuleList(ConvBlock(c, c, g) for _ in range(cfg.stacks))
        self.lins = nn.ModuleList(
            nn.Sequential(nn.Conv2d(c, c, 1), nn.GroupNorm(g, c), nn.ReLU(True)) for _ in range(cfg.stacks)
        )
        self.outs = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(cfg.stacks))
        # re-injection of each stack's features and output into the next stack's input
        self.back_feat = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(cfg.stacks - 1))
        self.back_out = nn.ModuleList(nn.Conv2d(c, c, 1) for _ in range(cfg.stacks - 1))

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images (B, in_channels, H, W) (RGB in [-1, 1], then any normal maps) → ``stacks``
        maps (B, C, H/d, W/d)."""
        if images.ndim != 4 or images.shape[1] != self.in_channels:
            raise ValueError(f"images: expected shape (B, {self.in_channels}, H, W), got {tuple(images.shape)}")
        x = self.block1(self.stem(images))
        if self.cfg.downsample == 4:
            x = F.avg_pool2d(x, 2)
        x = self.block3(self.block2(x))
        maps = []
        for i in range(self.cfg.stacks):
            y = self.lins[i](self.tops[i](self.hourglasses[i](x)))
            out = self.outs[i](y)
            maps.append(out)
            if i + 1 < self.cfg.stacks:
                x = x + self.back_feat[i](y) + self.back_out[i](out)
        return maps
