"""Which way a person faces in one image: a small classifier of the body's yaw.

A silhouette and a predicted normal map leave a body's front and back nearly
interchangeable, and a body fit (:func:`recon.bodyfit.fit_body`) started from four yaws
turned one held-out view in four around (docs/PIFU.md, "Body-guided digitization"). The
image itself says more: a face, the feet, the knees' bend. :class:`OrientationNet` reads
the person's crop (the RGB inside the mask, and the mask) and gives a distribution over
:attr:`OrientationConfig.bins` yaw bins in :func:`recon.bodyfit.facing_yaw_deg`'s
convention (0: facing the camera, about the image's up axis); the fit starts from its
most likely yaw, and from the opposite one too when that keeps a fair share of the mass
(:func:`start_yaws`).

Trained on the toolkit's own renders, whose bodies are known (``recon train
orientation``, :mod:`pifu.orientation_training`); weights shipped in
``pifu/weights/body_orientation.safetensors``.

Shapes: network inputs (B, 4, S, S): RGB in [-1, 1] zeroed off the mask, then the mask
in {-1, 1}; logits (B, bins).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from recon.checks import check_int
from recon.errors import InputError

__all__ = ["OrientationConfig", "OrientationNet", "orientation_input", "yaw_bin_targets", "yaw_distribution",
           "start_yaws", "save_orientation", "load_orientation", "shipped_orientation", "ORIENTATION_FORMAT",
           "SHIPPED_ORIENTATION", "OPPOSITE_MIN_SHARE"]

ORIENTATION_FORMAT = "recon-body-orientation/1"
SHIPPED_ORIENTATION = Path(__file__).parent / "weights" / "body_orientation.safetensors"
#: The fit also starts from the opposite yaw when the half circle around it holds at
#: least this share of the probability (a front/back call the net is unsure of).
OPPOSITE_MIN_SHARE = 0.2


@dataclass
class OrientationConfig:
    """A small CNN classifier of the facing yaw."""

    input_side: int = field(default=128, metadata={"help": "the crop's side (pixels) the network sees"})
    base_channels: int = field(default=16, metadata={"help": "channels of the first stage (doubled per stage)"})
    stages: int = field(default=5, metadata={"help": "stride-2 convolution stages"})
    max_channels: int = field(default=128, metadata={"help": "cap on the doubled channels"})
    bins: int = field(default=24, metadata={"help": "yaw bins over the full turn"})
    label_sigma_deg: float = field(default=15.0, metadata={"help": "width of the soft (wrapped Gaussian) target"})

    def validate(self) -> None:
        for name in ("input_side", "base_channels", "stages", "max_channels", "bins"):
            check_int(f"OrientationConfig.{name}", getattr(self, name), minimum=1)
        if self.input_side % 2 ** self.stages:
            raise InputError(f"OrientationConfig.input_side: expected a multiple of 2 ** stages = {2 ** self.stages}, "
                             f"got {self.input_side}")
        if not self.label_sigma_deg > 0:
            raise InputError(f"OrientationConfig.label_sigma_deg: expected > 0, got {self.label_sigma_deg}")

    @property
    def bin_centers_deg(self) -> np.ndarray:
        return np.arange(self.bins) * (360.0 / self.bins)


class OrientationNet(nn.Module):
    """Strided 3×3 convolutions with batch norm and ReLU, global average pooling and a
    linear classifier over the yaw bins."""

    def __init__(self, cfg: OrientationConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        layers, c_in = [], 4
        for i in range(cfg.stages):
            c = min(cfg.max_channels, cfg.base_channels * 2**i)
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True),
                       nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True)]
            c_in = c
        self.trunk = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(c_in, 64), nn.ReLU(True), nn.Linear(64, cfg.bins))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        S = self.cfg.input_side
        if x.ndim != 4 or x.shape[1] != 4 or x.shape[2:] != (S, S):
            raise InputError(f"orientation input: expected (B, 4, {S}, {S}), got {tuple(x.shape)}")
        return self.head(self.trunk(x).mean((2, 3)))


def orientation_input(rgb: np.ndarray, mask: np.ndarray, side: int, margin: float = 0.1) -> torch.Tensor:
    """The network's input (4, side, side) for one person: the square around the mask's
    box (``margin`` of its longer side added all round), ``rgb`` (H, W, 3) in [0, 1]
    zeroed off the mask and mapped to [-1, 1], then the mask."""
    import cv2

    mask = np.asarray(mask, bool)
    rgb = np.asarray(rgb, np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[:2] != mask.shape:
        raise InputError(f"orientation input: expected rgb (H, W, 3) and mask (H, W) of one size, got "
                         f"{rgb.shape} and {mask.shape}")
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise InputError("orientation input: the mask is empty (expected the person's pixels)")
    half = 0.5 * max(rows.max() - rows.min() + 1, cols.max() - cols.min() + 1) * (1 + 2 * margin)
    scale = side / (2 * half)
    image = rgb * mask[..., None]
    fmask = mask.astype(np.float32)
    if scale < 0.5:  # a large photo: area-average first, so the warp below does not alias
        f = 2 * scale
        size = (max(1, round(mask.shape[1] * f)), max(1, round(mask.shape[0] * f)))
        fx, fy = size[0] / mask.shape[1], size[1] / mask.shape[0]
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        fmask = cv2.resize(fmask, size, interpolation=cv2.INTER_AREA)
        rows, cols, scale = (rows + 0.5) * fy - 0.5, (cols + 0.5) * fx - 0.5, scale / f
    # pixel centres at integer coordinates (OpenCV's): the box's centre goes to the crop's
    cy, cx = (rows.min() + rows.max()) / 2, (cols.min() + cols.max()) / 2
    c = (side - 1) / 2
    m = np.array([[scale, 0, c - scale * cx], [0, scale, c - scale * cy]], np.float32)
    crop = cv2.warpAffine(image, m, (side, side), flags=cv2.INTER_LINEAR, borderValue=0)
    mcrop = cv2.warpAffine(fmask, m, (side, side), flags=cv2.INTER_LINEAR, borderValue=0)
    out = np.concatenate([crop.transpose(2, 0, 1) * 2 - 1, (mcrop > 0.5)[None] * 2.0 - 1], 0)
    return torch.from_numpy(np.ascontiguousarray(out, np.float32))


def yaw_bin_targets(yaw_deg: torch.Tensor, cfg: OrientationConfig) -> torch.Tensor:
    """Soft targets (B, bins): a wrapped Gaussian of ``label_sigma_deg`` around each yaw (B,)."""
    centers = torch.as_tensor(cfg.bin_centers_deg, dtype=torch.float32, device=yaw_deg.device)
    d = torch.remainder(yaw_deg[:, None].float() - centers[None] + 180.0, 360.0) - 180.0
    w = torch.exp(-0.5 * (d / cfg.label_sigma_deg) ** 2)
    return w / w.sum(1, keepdim=True)


def yaw_distribution(logits: torch.Tensor, cfg: OrientationConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(yaw_deg (B,), probabilities (B, bins))``: the circular mean of the bins near
    the most likely one, and the softmax."""
    p = torch.softmax(logits.float(), 1).cpu().numpy()
    centers = np.radians(cfg.bin_centers_deg)
    # the bins within 4 target widths of the peak: the mode's mass, not the other mode's
    reach = min(cfg.bins // 2 - 1, max(1, math.ceil(4 * cfg.label_sigma_deg * cfg.bins / 360.0)))
    yaws = []
    for row in p:
        k = int(row.argmax())
        idx = [(k + j) % cfg.bins for j in range(-reach, reach + 1)]
        c, s = (row[idx] * np.cos(centers[idx])).sum(), (row[idx] * np.sin(centers[idx])).sum()
        yaws.append(math.degrees(math.atan2(s, c)))
    return np.asarray(yaws), p


def start_yaws(yaw_deg: float, probabilities: np.ndarray, cfg: OrientationConfig,
               opposite_min_share: float = OPPOSITE_MIN_SHARE) -> tuple[float, ...]:
    """The fit's start yaws: the most likely one, and the opposite one when the half
    circle around that holds at least ``opposite_min_share`` of the probability."""
    d = np.remainder(cfg.bin_centers_deg - (yaw_deg + 180.0) + 180.0, 360.0) - 180.0
    opposite = float(probabilities[np.abs(d) < 90.0].sum())
    if opposite >= opposite_min_share:
        return (float(yaw_deg), float(yaw_deg + 180.0))
    return (float(yaw_deg),)


@torch.no_grad()
def predict_yaw(net: OrientationNet, rgb: np.ndarray, mask: np.ndarray) -> tuple[float, np.ndarray]:
    """``(yaw_deg, probabilities (bins,))`` of one person (``rgb`` (H, W, 3) in [0, 1], ``mask`` (H, W))."""
    device = next(net.parameters()).device
    x = orientation_input(rgb, mask, net.cfg.input_side)[None].to(device)
    yaw, p = yaw_distribution(net.eval()(x), net.cfg)
    return float(yaw[0]), p[0]


def save_orientation(path: Path, net: OrientationNet, info: dict | None = None) -> Path:
    """Write the classifier atomically (:mod:`recon.modelfile`): weights, config, ``info``."""
    from recon.modelfile import write_model_file

    return write_model_file(path, net, ORIENTATION_FORMAT, {"config": asdict(net.cfg), "info": info or {}})


def load_orientation(path: Path, device: str | torch.device = "cpu") -> tuple[OrientationNet, dict]:
    """``(classifier in eval mode, info)`` from a file :func:`save_orientation` wrote."""
    from recon.modelfile import load_weights, read_model_file

    file = read_model_file(path, ORIENTATION_FORMAT, ("config",), what="orientation classifier",
                           expected="model.safetensors as `recon train orientation` writes it")
    cfg = file.config(OrientationConfig)
    return load_weights(lambda: OrientationNet(cfg), file, device), dict(file.records.get("info", {}))


@functools.lru_cache(maxsize=2)
def shipped_orientation(path: Path | None = None) -> OrientationNet:
    """The shipped classifier (or the one at ``path``), loaded once per process."""
    path = Path(path) if path is not None else SHIPPED_ORIENTATION
    if path == SHIPPED_ORIENTATION and not path.is_file():
        raise InputError(f"orientation classifier {path}: the shipped weights are missing from this checkout "
                         "(expected the file `recon train orientation` writes)")
    return load_orientation(path)[0]
