"""Front and back normal maps predicted from one image (PIFuHD's normal nets).

PIFuHD feeds its implicit functions the image together with two normal maps: the
normals of the surface the camera sees (front) and of the surface behind it (back),
each predicted from the RGB image by a pix2pixHD generator. :class:`NormalNet` is that
generator, small enough for this CPU and with one trunk for both maps (PIFuHD trains
two separate 182 M-parameter nets): a 7×7 stem, ``downsamplings`` stride-2
convolutions that double the channels, ``res_blocks`` residual blocks, as many
transposed convolutions back up, and a 7×7 head with six outputs, normalised to two
unit vectors per pixel. Instance norm and ReLU throughout, as pix2pixHD.

Frames. The maps are in the frame of the image the network sees (the PIFu crop):
x right, y down, z away from the viewer; outward normals, so a front normal points
towards the camera (z < 0) and a back one away from it. The targets are the exact
normals of the scan along each pixel's ray (:func:`pifu.data.front_back_maps`), so
the crop, zoom and mirror augmentations carry over to them.

Shapes: images (B, 3, S, S) in [-1, 1] (:func:`pifu.image.to_network_input`), masks
(B, S, S) bool, normal maps (B, 6, S, S): front xyz, back xyz.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from recon.checks import check_int
from recon.errors import InputError

__all__ = ["NormalNetConfig", "NormalNet", "normal_loss", "angular_error_deg", "named_normal_config",
           "NORMAL_CONFIGS"]


@dataclass
class NormalNetConfig:
    """A small pix2pixHD global generator that predicts front and back normal maps."""

    name: str = "small"
    base_channels: int = field(default=16, metadata={"help": "channels of the stem (doubled at each downsampling)"})
    downsamplings: int = field(default=3, metadata={"help": "stride-2 convolutions (pix2pixHD: 4)"})
    res_blocks: int = field(default=4, metadata={"help": "residual blocks at the lowest resolution (pix2pixHD: 9)"})
    max_channels: int = field(default=128, metadata={"help": "cap on the doubled channels"})

    def validate(self) -> None:
        check_int("base_channels", self.base_channels, 1)
        check_int("downsamplings", self.downsamplings, 0)
        check_int("res_blocks", self.res_blocks, 0)
        check_int("max_channels", self.max_channels, self.base_channels)

    def channels(self, level: int) -> int:
        return min(self.base_channels * 2 ** level, self.max_channels)


NORMAL_CONFIGS = {
    "small": NormalNetConfig,
    # pix2pixHD's global generator at its own widths (64 base, 4 down, 9 blocks), one trunk for both maps
    "paper": lambda: NormalNetConfig(name="paper", base_channels=64, downsamplings=4, res_blocks=9, max_channels=1024),
}


def named_normal_config(name: str) -> NormalNetConfig:
    if name not in NORMAL_CONFIGS:
        raise InputError(f"config: expected one of {sorted(NORMAL_CONFIGS)}, got {name!r}")
    cfg = NORMAL_CONFIGS[name]()
    cfg.validate()
    return cfg


def _block(cin: int, cout: int, kernel: int, stride: int = 1) -> nn.Sequential:
    pad = kernel // 2
    return nn.Sequential(nn.Conv2d(cin, cout, kernel, stride, pad, padding_mode="reflect" if stride == 1 else "zeros"),
                         nn.InstanceNorm2d(cout, affine=True), nn.ReLU(True))


class _Residual(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, 1, 1, padding_mode="reflect"), nn.InstanceNorm2d(channels, affine=True),
            nn.ReLU(True),
            nn.Conv2d(channels, channels, 3, 1, 1, padding_mode="reflect"), nn.InstanceNorm2d(channels, affine=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class NormalNet(nn.Module):
    """Image (B, 3, S, S) → front and back unit normals (B, 6, S, S); S must be a
    multiple of ``2 ** downsamplings``."""

    def __init__(self, cfg: NormalNetConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        layers: list[nn.Module] = [_block(3, cfg.channels(0), 7)]
        for level in range(cfg.downsamplings):
            layers.append(_block(cfg.channels(level), cfg.channels(level + 1), 3, stride=2))
        layers += [_Residual(cfg.channels(cfg.downsamplings)) for _ in range(cfg.res_blocks)]
        for level in reversed(range(cfg.downsamplings)):
            layers += [nn.ConvTranspose2d(cfg.channels(level + 1), cfg.channels(level), 3, 2, 1, output_padding=1),
                       nn.InstanceNorm2d(cfg.channels(level), affine=True), nn.ReLU(True)]
        layers.append(nn.Conv2d(cfg.channels(0), 6, 7, 1, 3, padding_mode="reflect"))
        self.net = nn.Sequential(*layers)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"image: expected shape (B, 3, S, S), got {tuple(image.shape)}")
        step = 2 ** self.cfg.downsamplings
        if image.shape[2] % step or image.shape[3] % step:
            raise ValueError(f"image: expected sides divisible by {step} (2 ** downsamplings), got "
                             f"{tuple(image.shape[2:])}")
        out = self.net(image)
        return torch.cat([F.normalize(out[:, :3], dim=1, eps=1e-6), F.normalize(out[:, 3:], dim=1, eps=1e-6)], 1)

    @torch.no_grad()
    def predict(self, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Normal maps (B, 6, S, S), zero outside ``mask`` (B, S, S): what a PIFuHD
        level reads."""
        return self(image) * mask[:, None].to(image.dtype)


def normal_loss(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """L1 plus angular loss (1 − cos) over the pixels where the target exists, front and
    back alike: ``pred``, ``target`` (B, 6, S, S), ``valid`` (B, 2, S, S) bool (a ray
    that hit the scan). Returns the loss and its parts (floats)."""
    p, t = pred.unflatten(1, (2, 3)), target.unflatten(1, (2, 3))  # (B, 2, 3, S, S)
    w = valid.to(pred.dtype)
    count = w.sum().clamp(min=1.0)
    l1 = ((p - t).abs().sum(2) * w).sum() / count / 3
    cos = (p * t).sum(2)
    angular = ((1 - cos) * w).sum() / count
    return l1 + angular, {"l1": float(l1.detach()), "angular": float(angular.detach())}


def angular_error_deg(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Per-map mean angle (degrees) between predicted and true normals where the target
    exists: (B, 2) for front and back."""
    p, t = pred.unflatten(1, (2, 3)), target.unflatten(1, (2, 3))
    angle = torch.rad2deg(torch.arccos((p * t).sum(2).clamp(-1, 1)))
    w = valid.to(angle.dtype)
    return (angle * w).sum((2, 3)) / w.sum((2, 3)).clamp(min=1)
