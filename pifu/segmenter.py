"""A learned person segmenter for images that come without a mask.

GrabCut (:mod:`recon.segment`) separates a person from a plain backdrop, but on a
cluttered photo it takes coloured clutter for the person (mask IoU 0.23 on the
photo-like held-out views). :class:`PersonSegmenter` is a small U-Net trained on the
toolkit's own photo-like renders (``recon synth single-image --photo``: clutter,
lighting, noise, JPEG, people cut at the frame), where every mask is exact:
``recon train segmenter``, weights shipped in ``pifu/weights/person_segmenter.safetensors``.

The network works at half its input's resolution: a stride-2 stem, an encoder of
``levels`` stride-2 stages that double the channels, a decoder with skip connections
back to the stem's resolution, and a full-resolution head that sees the upsampled
features beside the image itself, so the boundary follows the image's edges.
:func:`segment_with` runs it on any photo: the image is resized so its longer side is
``input_side``, padded to the network's stride, and the logits are resized back to
the photo (bilinear: a sub-pixel boundary at the photo's size), then cut to the
largest connected component with its holes filled, as a person is.

Shapes: images (B, 3, H, W) in [-1, 1], H and W multiples of :meth:`PersonSegmenter.stride`;
logits (B, 1, H, W); ``rgb`` arrays (H, W, 3) float in [0, 1].
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from recon.checks import check_int
from recon.errors import InputError

__all__ = ["SegmenterConfig", "PersonSegmenter", "NetSegmentation", "segment_with", "save_segmenter",
           "load_segmenter", "shipped_segmenter", "segmentation_loss", "mask_iou", "SEGMENTER_FORMAT",
           "SHIPPED_SEGMENTER", "RELIABLE_UNCERTAIN_SHARE"]

SEGMENTER_FORMAT = "recon-person-segmenter/1"
SHIPPED_SEGMENTER = Path(__file__).parent / "weights" / "person_segmenter.safetensors"

#: A mask is called likely reliable when the pixels the network is unsure of (a
#: probability between 0.1 and 0.9) are under this share of the mask's area. On the
#: held-out views (``recon bench segment``) the masks it calls so average IoU 0.96
#: (photo-like, 5 % of them) and 0.98 (clean, 20 %), against 0.88 and 0.92 overall.
RELIABLE_UNCERTAIN_SHARE = 0.08


@dataclass
class SegmenterConfig:
    """A small U-Net person segmenter."""

    base_channels: int = field(default=16, metadata={"help": "channels at the stem (doubled at each stage)"})
    levels: int = field(default=4, metadata={"help": "stride-2 encoder stages after the stem"})
    max_channels: int = field(default=128, metadata={"help": "cap on the doubled channels"})
    head_channels: int = field(default=8, metadata={"help": "channels of the full-resolution head"})
    input_side: int = field(default=256, metadata={"help": "photos are resized so their longer side is this"})

    def validate(self) -> None:
        check_int("base_channels", self.base_channels, 1)
        check_int("levels", self.levels, 1)
        check_int("max_channels", self.max_channels, self.base_channels)
        check_int("head_channels", self.head_channels, 1)
        check_int("input_side", self.input_side, 2 ** (self.levels + 1))

    def channels(self, level: int) -> int:
        return min(self.base_channels * 2 ** level, self.max_channels)


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True))


class PersonSegmenter(nn.Module):
    """Image (B, 3, H, W) in [-1, 1] → person logits (B, 1, H, W)."""

    def __init__(self, cfg: SegmenterConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        c = cfg.channels
        self.stem = nn.Sequential(_conv(3, c(0), 2), _conv(c(0), c(0)))
        self.down = nn.ModuleList(nn.Sequential(_conv(c(i), c(i + 1), 2), _conv(c(i + 1), c(i + 1)))
                                  for i in range(cfg.levels))
        self.up = nn.ModuleList(nn.Sequential(_conv(c(i + 1) + c(i), c(i)), _conv(c(i), c(i)))
                                for i in reversed(range(cfg.levels)))
        self.head = nn.Sequential(_conv(c(0) + 3, cfg.head_channels), _conv(cfg.head_channels, cfg.head_channels),
                                  nn.Conv2d(cfg.head_channels, 1, 3, 1, 1))

    @property
    def stride(self) -> int:
        return 2 ** (self.cfg.levels + 1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"image: expected shape (B, 3, H, W), got {tuple(image.shape)}")
        if image.shape[2] % self.stride or image.shape[3] % self.stride:
            raise ValueError(f"image: expected sides divisible by {self.stride}, got {tuple(image.shape[2:])}")
        skips = [self.stem(image)]
        for stage in self.down:
            skips.append(stage(skips[-1]))
        x = skips.pop()
        for stage in self.up:
            skip = skips.pop()
            x = stage(torch.cat([F.interpolate(x, size=skip.shape[2:], mode="bilinear", align_corners=False), skip], 1))
        x = F.interpolate(x, size=image.shape[2:], mode="bilinear", align_corners=False)
        return self.head(torch.cat([x, image], 1))


def segmentation_loss(logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """Binary cross-entropy plus soft Dice (1 − Dice) per image, for logits (B, 1, H, W)
    and target masks (B, H, W) bool. Dice keeps a thin person (a side view) from being
    outweighed by the background."""
    t = target[:, None].to(logits.dtype)
    bce = F.binary_cross_entropy_with_logits(logits, t)
    p = torch.sigmoid(logits)
    dice = 1 - ((2 * (p * t).sum((1, 2, 3)) + 1) / (p.sum((1, 2, 3)) + t.sum((1, 2, 3)) + 1)).mean()
    return bce + dice, {"bce": float(bce.detach()), "dice": float(dice.detach())}


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (1 when both are empty)."""
    union = np.logical_or(pred, gt).sum()
    return float(np.logical_and(pred, gt).sum() / union) if union else 1.0


@dataclass
class NetSegmentation:
    """What :func:`segment_with` found: the mask and how sure the network was."""

    mask: np.ndarray  # (H, W) bool: the largest connected component, holes filled
    probability: np.ndarray  # (H, W) float32 in [0, 1] at the photo's size
    uncertain_share: float  # pixels with 0.1 < p < 0.9, over the mask's area
    components: int  # connected components of p > 0.5 before the largest was kept
    source: str = "segmenter"
    chosen_by: str = ""  # when a rule chose this mask among several (digitize --segmenter auto): why

    def describe(self) -> str:
        why = f", {self.chosen_by}" if self.chosen_by else ""
        return (f"the learned person segmenter ({100 * self.uncertain_share:.1f} % of the mask's area is uncertain; "
                f"{self.components} region{'s' if self.components != 1 else ''} found, the largest kept){why}")

    def confidence(self) -> str:
        if not self.mask.any():
            return "unreliable: the segmenter found no person; give a mask"
        if self.uncertain_share <= RELIABLE_UNCERTAIN_SHARE:
            return "likely reliable (the segmenter is sure of almost every pixel)"
        return ("check it: the segmenter is unsure of a large part of the outline (a cluttered background, or a "
                "person it has not learnt); save the mask with --save-mask and look")

    def record(self) -> dict:
        return {"segmenter": "learned", "uncertain_share": self.uncertain_share, "components": self.components,
                "chosen_by": self.chosen_by or None}


def _largest_filled(fg: np.ndarray) -> tuple[np.ndarray, int]:
    import cv2
    from scipy import ndimage

    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(fg, bool), 0
    keep = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return ndimage.binary_fill_holes(keep), n - 1


@torch.no_grad()
def segment_with(net: PersonSegmenter, rgb: np.ndarray) -> NetSegmentation:
    """Segment the person in ``rgb`` (H, W, 3) float in [0, 1] with ``net`` (see the
    module doc)."""
    import cv2

    rgb = np.asarray(rgb, np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"segment: expected an (H, W, 3) image, got shape {rgb.shape}")
    h, w = rgb.shape[:2]
    scale = net.cfg.input_side / max(h, w)
    sh, sw = max(1, round(h * scale)), max(1, round(w * scale))
    small = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    ph, pw = -sh % net.stride, -sw % net.stride
    padded = cv2.copyMakeBorder(small, ph // 2, ph - ph // 2, pw // 2, pw - pw // 2, cv2.BORDER_REFLECT_101)
    x = torch.from_numpy(np.ascontiguousarray(padded.transpose(2, 0, 1)))[None] * 2 - 1
    param = next(net.parameters())
    logits = net(x.to(param.device, param.dtype))[0, 0].float().cpu().numpy()
    logits = logits[ph // 2: ph // 2 + sh, pw // 2: pw // 2 + sw]
    logits = cv2.resize(logits, (w, h), interpolation=cv2.INTER_LINEAR)
    prob = 1 / (1 + np.exp(-np.clip(logits, -30, 30)))
    mask, components = _largest_filled(prob > 0.5)
    uncertain = float(((prob > 0.1) & (prob < 0.9)).sum() / max(int(mask.sum()), 1))
    return NetSegmentation(mask, prob.astype(np.float32), uncertain, components)


def save_segmenter(path: Path, net: PersonSegmenter, info: dict | None = None) -> Path:
    """Write the segmenter atomically (:mod:`recon.modelfile`): weights, config, ``info``."""
    from recon.modelfile import write_model_file

    return write_model_file(path, net, SEGMENTER_FORMAT, {"config": asdict(net.cfg), "info": info or {}})


def load_segmenter(path: Path, device: str | torch.device = "cpu") -> tuple[PersonSegmenter, dict]:
    """``(segmenter in eval mode, info)`` from a file :func:`save_segmenter` wrote."""
    from recon.modelfile import load_weights, read_model_file

    file = read_model_file(path, SEGMENTER_FORMAT, ("config",), what="segmenter",
                           expected="model.safetensors as `recon train segmenter` writes it")
    cfg = file.config(SegmenterConfig)
    return load_weights(lambda: PersonSegmenter(cfg), file, device), dict(file.records.get("info", {}))


@functools.lru_cache(maxsize=2)
def shipped_segmenter(path: Path | None = None) -> PersonSegmenter:
    """The shipped segmenter (or the one at ``path``), loaded once per process."""
    path = Path(path) if path is not None else SHIPPED_SEGMENTER
    if path == SHIPPED_SEGMENTER and not path.is_file():
        raise InputError(f"segmenter {path}: the shipped weights are missing from this checkout (expected the file "
                         "`recon train segmenter` writes; or pass --segmenter grabcut, or give a mask)")
    return load_segmenter(path)[0]
