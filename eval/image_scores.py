"""Image scores of a rendering against the truth: PSNR and SSIM, over the whole image
and inside the body's projected box (Neural Body's protocol)."""

from __future__ import annotations

import warnings

import numpy as np

__all__ = ["image_scores"]


def image_scores(rendered: np.ndarray, truth: np.ndarray, box: tuple[int, int, int, int]) -> dict:
    """PSNR (dB) and SSIM of a rendering against the masked truth (both (H, W, 3) in
    [0, 1]): over the whole image, and inside the body's projected box (Neural Body's
    protocol)."""
    from skimage.metrics import structural_similarity

    def psnr(a, b):
        mse = float(np.mean((a - b) ** 2))
        return float("inf") if mse == 0 else -10 * np.log10(mse)

    u0, v0, u1, v1 = box
    crop = (slice(v0, v1), slice(u0, u1))
    out = {"psnr_image": psnr(rendered, truth), "ssim_image": float(structural_similarity(
        rendered, truth, channel_axis=2, data_range=1.0))}
    a, b = rendered[crop], truth[crop]
    side = min(a.shape[:2])
    if side == 0:  # the body projects to no pixel: nothing to score, not a perfect score
        warnings.warn(f"image scores: the body's box {box} holds no pixel; psnr_box and ssim_box are NaN",
                      stacklevel=2)
        out["psnr_box"], out["ssim_box"] = float("nan"), float("nan")
        return out
    out["psnr_box"] = psnr(a, b)
    out["ssim_box"] = (float(structural_similarity(a, b, channel_axis=2, data_range=1.0, win_size=min(7, side - (1 - side % 2))))
                       if side >= 3 else None)
    return out
