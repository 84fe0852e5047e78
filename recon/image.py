"""Images in: reading RGB/RGBA/grayscale/16-bit files and subject masks (else the
classical segmentation fallback of :mod:`recon.segment`), for any image method.

Arrays: ``rgb`` (H, W, 3) float32 in [0, 1]; ``mask`` (H, W) bool (True = subject).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

from .segment import segment_person

__all__ = [
    "LoadedImage",
    "read_image",
    "read_mask",
    "load_subject",
    "mask_from_array",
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
    segmentation: dict | None = None  # with mask_source "grabcut": how it was seeded (recon.segment.Segmentation)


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
                 max_side: int = MAX_IMAGE_SIDE) -> LoadedImage:
    """Read an image and its subject mask: from ``mask`` if given (a file, or an (H, W)
    array of the image's size: bool, or numbers > 0.5 = subject), else the image's alpha
    channel, else :func:`recon.segment.segment_person`. Images larger than ``max_side`` are downscaled
    (with a note). Raises :class:`InputError` for unreadable files, mismatched sizes and
    an empty mask."""
    import cv2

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
        seg = segment_person(rgb)
        m = seg.mask
        segmentation = {"seed": seg.seed, "backdrop_explained": seg.backdrop_explained, "threshold": seg.threshold}
        notes.append(f"image {image}: no mask or alpha channel; the subject was segmented by {seg.describe()}")
    if not m.any():
        where = {"file": f"mask {mask}", "array": "the mask array", "alpha": f"the alpha channel of {image}", "grabcut": f"GrabCut on {image}"}[source]
        raise InputError(f"no person found: {where} is empty (expected a subject mask with some pixels set)")
    return LoadedImage(rgb.astype(np.float32), m, source, factor, notes, (w, h), segmentation)
