"""Images in: reading RGB/RGBA/grayscale/16-bit files, masks (else the classical
segmentation fallback of :mod:`pifu.segment`), and the subject crop shared by training
and inference.

Arrays: ``rgb`` (H, W, 3) float32 in [0, 1]; ``mask`` (H, W) bool (True = subject).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recon.errors import InputError

from .segment import SEEDS, grabcut_mask, segment_person

__all__ = [
    "LoadedImage",
    "read_image",
    "read_mask",
    "load_subject",
    "grabcut_mask",
    "mask_from_array",
    "subject_box",
    "crop_square",
    "to_network_input",
    "MAX_IMAGE_SIDE",
]

#: Larger inputs are downscaled first (with a note): the network sees at most a few
#: hundred pixels of subject, and GrabCut's cost grows with the pixel count.
MAX_IMAGE_SIDE = 4096


@dataclass
class LoadedImage:
    rgb: np.ndarray  # (H, W, 3) float32 [0, 1]
    mask: np.ndarray  # (H, W) bool
    mask_source: str  # "file", "array", "alpha" or "grabcut"
    downscale: float  # original side / loaded side (1 when not downscaled)
    notes: list[str]
    original_size: tuple[int, int] = (0, 0)  # (width, height) of the file
    segmentation: dict | None = None  # with mask_source "grabcut": how it was seeded (pifu.segment.Segmentation)


def _imread(path: Path, what: str) -> np.ndarray:
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path}: no such file")
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(f"{what} {path}: not a readable image (expected PNG, JPEG or another format OpenCV reads)")
    return img


def _to_unit(img: np.ndarray, path: Path, what: str) -> np.ndarray:
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 65535.0
    if img.dtype in (np.float32, np.float64):
        return np.clip(img.astype(np.float32), 0.0, 1.0)
    raise InputError(f"{what} {path}: unsupported pixel type {img.dtype} (expected 8- or 16-bit, or float)")


def read_image(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """``(rgb, alpha)``: rgb (H, W, 3) float32 [0, 1] and alpha (H, W) float32 or None.
    Grayscale becomes three equal channels; 16-bit images are scaled to [0, 1]."""
    path = Path(path)
    img = _imread(path, "image")
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise InputError(f"image {path}: expected 1 to 4 channels, got shape {img.shape}")
    unit = _to_unit(img, path, "image")
    c = unit.shape[2]
    alpha = unit[..., c - 1] if c in (2, 4) else None
    colour = unit[..., :1] if c <= 2 else unit[..., 2::-1]  # OpenCV is BGR(A)
    rgb = np.repeat(colour, 3, 2) if colour.shape[2] == 1 else colour
    return np.ascontiguousarray(rgb), alpha


def read_mask(path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """A mask file (any channels/bit depth; > half of full scale = subject) of ``shape``."""
    path = Path(path)
    img = _to_unit(_imread(path, "mask"), path, "mask")
    if img.ndim == 3:
        img = img[..., :3].max(2) if img.shape[2] >= 3 else img[..., 0]
    if img.shape != tuple(shape):
        raise InputError(f"mask {path}: expected the image's size {shape[1]}x{shape[0]}, got {img.shape[1]}x{img.shape[0]}")
    return img > 0.5


def mask_from_array(mask, shape: tuple[int, int]) -> np.ndarray:
    """A mask given as an array: (H, W) of ``shape``, bool or numbers (> 0.5 = subject)."""
    m = np.asarray(mask)
    if m.ndim != 2 or m.shape != tuple(shape):
        raise InputError(f"mask array: expected the image's size, shape {tuple(shape)} (H, W), got shape {m.shape}")
    if m.dtype != bool and not np.issubdtype(m.dtype, np.number):
        raise InputError(f"mask array: expected bool or numbers (> 0.5 = subject), got dtype {m.dtype}")
    return m.astype(bool) if m.dtype == bool else m > 0.5


def load_subject(image: str | Path, mask: str | Path | np.ndarray | None = None, *,
                 max_side: int = MAX_IMAGE_SIDE, segmentation_seed: str = "background") -> LoadedImage:
    """Read an image and its subject mask: from ``mask`` if given (a file, or an (H, W)
    array of the image's size: bool, or numbers > 0.5 = subject), else the image's alpha
    channel, else :func:`pifu.segment.segment_person` with ``segmentation_seed``
    (``"background"`` or ``"box"``). Images larger than ``max_side`` are downscaled
    (with a note). Raises :class:`InputError` for unreadable files, mismatched sizes and
    an empty mask."""
    import cv2

    if segmentation_seed not in SEEDS:
        raise InputError(f"segmentation seed: expected one of {', '.join(SEEDS)}, got {segmentation_seed!r}")
    image = Path(image)
    rgb, alpha = read_image(image)
    notes: list[str] = []
    h, w = rgb.shape[:2]
    if isinstance(mask, np.ndarray):
        m = mask_from_array(mask, (h, w))
        source = "array"
    elif mask is not None:
        m = read_mask(mask, (h, w))
        source = "file"
    elif alpha is not None:
        m = alpha > 0.5
        source = "alpha"
    else:
        m = None
        source = "grabcut"
    factor = 1.0
    if max(h, w) > max_side:
        factor = max(h, w) / max_side
        size = (max(1, round(w / factor)), max(1, round(h / factor)))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        if m is not None:
            m = cv2.resize(m.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5
        note = f"image {image}: {w}x{h} is larger than {max_side} px; downscaled to {size[0]}x{size[1]}"
        notes.append(note)
        warnings.warn(note, stacklevel=2)
    segmentation = None
    if m is None:
        seg = segment_person(rgb, seed=segmentation_seed)
        m = seg.mask
        box = seg.seed == "box"  # no model fitted, or none used: JSON null rather than NaN
        segmentation = {"seed": seg.seed, "backdrop_explained": None if box else seg.backdrop_explained,
                        "threshold": None if box else seg.threshold}
        notes.append(f"image {image}: no mask or alpha channel; the subject was segmented by {seg.describe()}")
    if not m.any():
        where = {"file": f"mask {mask}", "array": "the mask array", "alpha": f"the alpha channel of {image}", "grabcut": f"GrabCut on {image}"}[source]
        raise InputError(f"no person found: {where} is empty (expected a subject mask with some pixels set)")
    return LoadedImage(rgb.astype(np.float32), m, source, factor, notes, (w, h), segmentation)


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
