"""The subject crop shared by PIFu's training and inference, and the network's input.

Arrays: ``rgb`` (H, W, 3) float32 in [0, 1]; ``mask`` (H, W) bool (True = subject).
"""

from __future__ import annotations

import numpy as np

from recon.errors import InputError

__all__ = ["subject_box", "crop_square", "to_network_input"]


def subject_box(mask: np.ndarray, margin: float) -> tuple[float, float, float]:
    """The square crop ``(x0, y0, side)`` in pixels centred on the mask's bounding box,
    ``side = margin ·`` its larger side (how the synthetic views frame their scans)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise InputError("mask: empty (no subject pixels)")
    x_lo, x_hi, y_lo, y_hi = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = margin * float(max(x_hi - x_lo, y_hi - y_lo))
    return (x_lo + x_hi) / 2 - side / 2, (y_lo + y_hi) / 2 - side / 2, side


def crop_square(img: np.ndarray, x0: float, y0: float, side: float, out_size: int, *, nearest: bool = False,
                fill: float = 0.0) -> np.ndarray:
    """Resample the square ``[x0, x0 + side)²`` of ``img`` to ``out_size``² (outside: ``fill``).
    Pixel centres map exactly as :meth:`pifu.frame.ViewFrame.crop` maps the camera."""
    import cv2

    f = out_size / side
    # u_out = (u_in - x0) f in continuous pixel coordinates; OpenCV's maps are in
    # pixel-centre coordinates, where that is u_out_c = (u_in_c + 0.5 - x0) f - 0.5
    M = np.array([[f, 0, (0.5 - x0) * f - 0.5], [0, f, (0.5 - y0) * f - 0.5]], np.float64)
    src = img.astype(np.float32)
    if not nearest and f < 1:  # shrinking: pre-blur by area so the crop does not alias
        k = 1.0 / f
        src = cv2.GaussianBlur(src, (0, 0), sigmaX=0.5 * k, sigmaY=0.5 * k)
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    out = cv2.warpAffine(src, M, (out_size, out_size), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
    return out


def to_network_input(rgb: np.ndarray, mask: np.ndarray):
    """(S, S, 3) [0, 1] and (S, S) mask → a (3, S, S) float32 tensor in [-1, 1] with the
    background zeroed (PIFu's masked input)."""
    import torch

    x = (rgb.astype(np.float32) * 2 - 1) * mask[..., None].astype(np.float32)
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))
