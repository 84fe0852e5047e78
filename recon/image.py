"""Images in: reading RGB/RGBA/grayscale/16-bit files and subject masks (else the
classical segmentation fallback of :mod:`recon.segment`), for any image method.

Arrays: ``rgb`` (H, W, 3) float32 in [0, 1]; ``mask`` (H, W) bool (True = subject).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import InputError

from .segment import segment_person

__all__ = [
    "LoadedImage",
    "image_size",
    "check_image_pixels",
    "read_image",
    "read_mask",
    "load_subject",
    "mask_from_array",
    "is_mask_name",
    "sibling_mask",
    "write_mask",
    "IMAGE_SUFFIXES",
    "MAX_IMAGE_SIDE",
    "MAX_IMAGE_PIXELS",
    "MIN_SUBJECT_PX",
    "MIN_TRANSPARENT_FRACTION",
]

#: Larger inputs are downscaled first (with a note): the network sees at most a few
#: hundred pixels of subject, and GrabCut's cost grows with the pixel count.
MAX_IMAGE_SIDE = 4096

#: Files whose header claims more pixels are refused before any pixel is decoded
#: (``recon digitize --max-image-pixels`` raises it). 100 MP is a 10000x10000 photo,
#: about 0.3 GB decoded at 8 bits; a few-hundred-byte PNG can claim 60000x60000 (10 GB).
MAX_IMAGE_PIXELS = 100_000_000

#: The subject's mask box must span at least this many pixels along its longer side: a
#: network that sees a few pixels of person can only return a blob of the default size.
MIN_SUBJECT_PX = 32

#: An alpha channel is a matte only when at least this share of the image is transparent
#: (alpha <= 0.5); a (nearly) opaque alpha is how many editors save plain photos, and as a
#: mask it would make the whole frame the subject.
MIN_TRANSPARENT_FRACTION = 0.01


@dataclass
class LoadedImage:
    rgb: np.ndarray  # (H, W, 3) float32 [0, 1]
    mask: np.ndarray  # (H, W) bool
    mask_source: str  # "file", "array", "alpha", or the segmenter's: "grabcut" or "segmenter"
    downscale: float  # original side / loaded side (1 when not downscaled)
    notes: list[str]
    original_size: tuple[int, int] = (0, 0)  # (width, height) of the file
    segmentation: dict | None = None  # when segmented: the segmenter's record (recon.segment.Segmentation.record)


def image_size(path: str | Path, what: str = "image") -> tuple[int, int] | None:
    """``(width, height)`` from the file's header, without decoding its pixels; None when
    Pillow does not know the format (OpenCV may still read it). Raises
    :class:`InputError` for a missing file."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path}: no such file")
    # Pillow refuses "bombs" above its own global limit while opening; the size is all we
    # read here and our limit is checked by the caller, so its check is lifted for the call.
    limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
    try:
        with Image.open(path) as im:
            return tuple(int(v) for v in im.size)
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = limit


def check_image_pixels(path: str | Path, what: str = "image",
                       max_pixels: int | None = MAX_IMAGE_PIXELS) -> tuple[int, int] | None:
    """:func:`image_size`, refusing a file whose header claims more than ``max_pixels``."""
    size = image_size(path, what)
    if size is not None and max_pixels is not None and size[0] * size[1] > max_pixels:
        raise InputError(
            f"{what} {path}: its header claims {size[0]}x{size[1]} = {size[0] * size[1] / 1e6:.0f} MP, more than "
            f"the limit of {max_pixels / 1e6:.0f} MP (expected a smaller image; --max-image-pixels raises the limit)")
    return size


def _imread(path: Path, what: str, *, max_pixels: int | None = MAX_IMAGE_PIXELS,
            max_side: int | None = None) -> tuple[np.ndarray, tuple[int, int]]:
    """The file's pixels as OpenCV decodes them (BGR(A), native bit depth) and the file's
    ``(width, height)``. The header is checked against ``max_pixels`` before decoding;
    with ``max_side``, a JPEG more than twice as large is decoded at 1/2, 1/4 or 1/8 scale
    (libjpeg's own reduction), other formats are resized at their bit depth."""
    import cv2

    path = Path(path)
    size = check_image_pixels(path, what, max_pixels)
    flags = cv2.IMREAD_UNCHANGED
    if size is not None and max_side is not None and path.suffix.lower() in (".jpg", ".jpeg"):
        reduce = max(size) / max_side
        for factor, flag in ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                             (2, cv2.IMREAD_REDUCED_COLOR_2)):
            if reduce >= factor:
                flags = flag | cv2.IMREAD_IGNORE_ORIENTATION  # as IMREAD_UNCHANGED: the file's own pixel layout
                break
    data = np.fromfile(str(path), dtype=np.uint8)
    try:
        img = cv2.imdecode(data, flags) if data.size else None
    except cv2.error as exc:  # e.g. over OpenCV's own pixel limit for a format Pillow does not know
        msg = str(exc).strip().splitlines()[-1]
        raise InputError(f"{what} {path}: OpenCV could not decode it ({msg})") from None
    if img is None:
        raise InputError(f"{what} {path}: not a readable image (expected PNG, JPEG or another format OpenCV reads)")
    if size is None:
        size = (int(img.shape[1]), int(img.shape[0]))
    if max_side is not None and max(img.shape[:2]) > max_side:
        factor = max(size) / max_side
        target = (max(1, round(size[0] / factor)), max(1, round(size[1] / factor)))
        img = cv2.resize(img, target, interpolation=cv2.INTER_AREA)
    return img, size


def _to_unit(img: np.ndarray, path: Path, what: str) -> np.ndarray:
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16:
        return img.astype(np.float32) / 65535.0
    if img.dtype in (np.float32, np.float64):
        return np.clip(img.astype(np.float32), 0.0, 1.0)
    raise InputError(f"{what} {path}: unsupported pixel type {img.dtype} (expected 8- or 16-bit, or float)")


def read_image(path: str | Path, *, max_pixels: int | None = MAX_IMAGE_PIXELS,
               max_side: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(rgb, alpha)``: rgb (H, W, 3) float32 [0, 1] and alpha (H, W) float32 or None.
    Grayscale becomes three equal channels; 16-bit images are scaled to [0, 1]. Files
    over ``max_pixels`` are refused from their header; with ``max_side`` the image is
    downscaled while (JPEG) or right after decoding, before conversion to float."""
    rgb, alpha, _ = _read_image(Path(path), max_pixels, max_side)
    return rgb, alpha


def _read_image(path: Path, max_pixels: int | None, max_side: int | None):
    """:func:`read_image` and the file's ``(width, height)`` (its header, read once)."""
    img, size = _imread(path, "image", max_pixels=max_pixels, max_side=max_side)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise InputError(f"image {path}: expected 1 to 4 channels, got shape {img.shape}")
    unit = _to_unit(img, path, "image")
    c = unit.shape[2]
    alpha = unit[..., c - 1] if c in (2, 4) else None
    colour = unit[..., :1] if c <= 2 else unit[..., 2::-1]  # OpenCV is BGR(A)
    rgb = np.repeat(colour, 3, 2) if colour.shape[2] == 1 else colour
    return np.ascontiguousarray(rgb), alpha, size


def read_mask(path: str | Path, shape: tuple[int, int], *, max_pixels: int | None = MAX_IMAGE_PIXELS) -> np.ndarray:
    """A mask file (any channels/bit depth; > half of full scale = subject) of ``shape``."""
    path = Path(path)
    img = _to_unit(_imread(path, "mask", max_pixels=max_pixels)[0], path, "mask")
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


#: PIFu's sample layout: ``name_mask.png`` (or another image suffix) beside ``name.png``.
MASK_SUFFIX = "_mask"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def is_mask_name(path: str | Path) -> bool:
    """A file named like a mask in PIFu's layout (``<name>_mask.<image suffix>``)."""
    path = Path(path)
    return path.stem.endswith(MASK_SUFFIX) and path.suffix.lower() in IMAGE_SUFFIXES


def sibling_mask(image: str | Path) -> Path | None:
    """``<name>_mask.<ext>`` beside ``<name>.<ext>`` (PIFu's layout), the first of the
    image suffixes that exists; None when there is none."""
    image = Path(image)
    for suffix in (image.suffix, *IMAGE_SUFFIXES):
        candidate = image.with_name(f"{image.stem}{MASK_SUFFIX}{suffix}")
        if candidate.is_file() and candidate != image:
            return candidate
    return None


def write_mask(mask: np.ndarray, path: str | Path, size: tuple[int, int] | None = None, *, force: bool = False) -> Path:
    """Write a subject mask as an 8-bit PNG (white = person), at ``size`` (width, height)
    if given (nearest neighbour, e.g. back to the file's size)."""
    import cv2

    from .io import atomic_output

    img = mask.astype(np.uint8) * 255
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(int(v) for v in size), interpolation=cv2.INTER_NEAREST)
    with atomic_output(path, force=force, suffixes=(".png",)) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise InputError(f"mask {path}: OpenCV could not write it")
    return Path(path)


def _resize_mask(m: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    if m.shape == tuple(shape):
        return m
    return cv2.resize(m.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_AREA) > 0.5


def load_subject(image: str | Path, mask: str | Path | np.ndarray | None = None, *,
                 max_side: int = MAX_IMAGE_SIDE, max_pixels: int | None = MAX_IMAGE_PIXELS,
                 min_subject_px: int = MIN_SUBJECT_PX, segment: Callable | None = None) -> LoadedImage:
    """Read an image and its subject mask: from ``mask`` if given (a file, or an (H, W)
    array of the file's size: bool, or numbers > 0.5 = subject), else the image's alpha
    channel when it is a matte (at least :data:`MIN_TRANSPARENT_FRACTION` of it
    transparent), else ``segment(rgb)`` (default :func:`recon.segment.segment_person`,
    GrabCut): a result with ``mask``, ``source``, ``describe()``, ``confidence()`` and
    ``record()``, as :class:`recon.segment.Segmentation` (a method may bring a learned
    segmenter).

    Files over ``max_pixels`` are refused from their header, before decoding; images
    larger than ``max_side`` are downscaled while decoding (with a note). Raises
    :class:`InputError` for unreadable or oversized files, mismatched sizes, an empty
    mask and a subject whose mask box is under ``min_subject_px`` along its longer side."""
    image = Path(image)
    if mask is None:
        mask = sibling_mask(image)
    rgb, alpha, (w, h) = _read_image(image, max_pixels, max_side)
    shape = rgb.shape[:2]
    notes: list[str] = []
    factor = max(h, w) / max(shape)
    if shape != (h, w):
        notes.append(f"image {image}: {w}x{h} is larger than {max_side} px; downscaled to {shape[1]}x{shape[0]}")
    if isinstance(mask, np.ndarray):
        m = _resize_mask(mask_from_array(mask, (h, w)), shape)
        source = "array"
    elif mask is not None:
        m = _resize_mask(read_mask(mask, (h, w), max_pixels=max_pixels), shape)
        source = "file"
        notes.append(f"image {image}: the mask is the file {mask}")
    elif alpha is not None and (alpha <= 0.5).mean() >= MIN_TRANSPARENT_FRACTION:
        m = alpha > 0.5
        source = "alpha"
        notes.append(f"image {image}: the mask is its alpha channel (a matte)")
    else:
        if alpha is not None:
            notes.append(f"image {image}: its alpha channel is opaque in {100 * (alpha > 0.5).mean():.1f}% of pixels, "
                         f"so it is not a matte (under {100 * MIN_TRANSPARENT_FRACTION:g}% transparent); "
                         "the subject was segmented instead")
        m = None
    segmentation = None
    if m is None:
        seg = (segment or segment_person)(rgb)
        m, source = seg.mask, seg.source
        segmentation = seg.record()
        notes.append(f"image {image}: no mask or alpha matte, so the person was found by automatic segmentation, "
                     f"{seg.describe()}; {seg.confidence()}")
        where = f"the automatic segmentation of {image}"
    else:
        where = {"file": f"mask {mask}", "array": "the mask array", "alpha": f"the alpha channel of {image}"}[source]
    if not m.any():
        raise InputError(f"no person found: {where} is empty (expected a subject mask with some pixels set)")
    rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
    box_h, box_w = (rows[-1] - rows[0] + 1) * factor, (cols[-1] - cols[0] + 1) * factor  # in file pixels
    if max(box_h, box_w) < min_subject_px:
        raise InputError(
            f"subject too small: {where} spans {box_w:.0f}x{box_h:.0f} px, under the minimum of {min_subject_px} px "
            "along its longer side (expected a larger image of the person, or a mask that covers them)")
    return LoadedImage(rgb.astype(np.float32), m, source, factor, notes, (w, h), segmentation)
