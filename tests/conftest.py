"""Fixtures shared by every test package."""

import cv2
import numpy as np
import pytest


def _person_image_impl(h=120, w=90, channels=3, dtype=np.uint8):
    """A bright capsule-ish figure on a dark, textured background; its true mask."""
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((xx - w / 2) ** 2 / (0.18 * w) ** 2 + (yy - h / 2) ** 2 / (0.4 * h) ** 2) < 1
    rng = np.random.default_rng(0)
    img = np.where(mask[..., None], [0.85, 0.6, 0.5], [0.1, 0.2, 0.15]) + rng.normal(0, 0.02, (h, w, 3))
    img = np.clip(img, 0, 1)
    full = 255 if dtype == np.uint8 else 65535
    out = (img * full + 0.5).astype(dtype)
    if channels == 1:
        out = out.mean(2).astype(dtype)
    return out, mask


def _write_impl(path, arr):
    if arr.ndim == 3 and arr.shape[2] >= 3:
        arr = np.concatenate([arr[..., 2::-1], arr[..., 3:]], 2)  # RGB(A) -> BGR(A)
    assert cv2.imwrite(str(path), arr)
    return path


@pytest.fixture()
def person_image():
    """A factory: ``(image, mask)``, a bright capsule-ish figure on a dark, textured
    background (``h, w, channels, dtype``) and its true mask."""
    return _person_image_impl


@pytest.fixture()
def write_image():
    """``write_image(path, array)``: an RGB(A) or grey array written with OpenCV; returns the path."""
    return _write_impl
