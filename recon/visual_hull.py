"""The visual hull of a frame's masks: is a world point inside the silhouette of every
camera that sees it?

Used by video methods (to skip samples where the person cannot be) and by the video
benchmark (as the baseline of what the masks alone say). Masks are the undistorted
ones a :class:`recon.video_set.VideoSet` reads, so points project through the pinhole
``K [R | t]`` alone. A camera carves only what it sees: a point behind it or outside
its image is kept by that camera (a subject partly out of one view is not cut off).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

__all__ = ["MaskHull"]


class MaskHull:
    """The intersection of the masks' viewing cones. ``cameras``: pinhole cameras (``K``,
    ``R``, ``t`` in metres, ``width``, ``height``), ``masks``: one (H, W) bool per camera,
    each grown by ``dilate_px`` pixels first (a margin for mask and calibration error)."""

    def __init__(self, cameras: Sequence, masks: Sequence[np.ndarray], dilate_px: int = 0) -> None:
        if len(cameras) != len(masks) or not cameras:
            raise ValueError(f"cameras and masks: expected one mask per camera, got {len(cameras)} and {len(masks)}")
        if dilate_px < 0:
            raise ValueError(f"dilate_px: expected pixels >= 0, got {dilate_px}")
        grown = []
        for cam, mask in zip(cameras, masks):
            mask = np.asarray(mask, bool)
            if mask.shape != (cam.height, cam.width):
                raise ValueError(f"mask: expected ({cam.height}, {cam.width}) for its camera, got {mask.shape}")
            if dilate_px:
                import cv2

                k = np.ones((2 * dilate_px + 1,) * 2, np.uint8)
                mask = cv2.dilate(mask.astype(np.uint8), k) > 0
            grown.append(torch.from_numpy(np.ascontiguousarray(mask)))
        self.masks = grown
        self.sizes = [(cam.width, cam.height) for cam in cameras]
        # (C, 3, 4) projection matrices K [R | t], float64: points metres from the origin
        self.P = torch.from_numpy(np.stack([np.asarray(c.K, np.float64) @ np.concatenate(
            [np.asarray(c.R, np.float64), np.asarray(c.t, np.float64).reshape(3, 1)], 1) for c in cameras]))

    def contains(self, points: torch.Tensor) -> torch.Tensor:
        """(N,) bool for world points (N, 3)."""
        X = points.detach().to(torch.float64).cpu()
        Xh = torch.cat([X, torch.ones(len(X), 1, dtype=X.dtype)], 1)
        inside = torch.ones(len(X), dtype=torch.bool)
        for P, mask, (w, h) in zip(self.P, self.masks, self.sizes):
            uvw = Xh @ P.T
            z = uvw[:, 2]
            seen = z > 0
            u = torch.full_like(z, -1.0)
            v = torch.full_like(z, -1.0)
            u[seen], v[seen] = torch.floor(uvw[seen, 0] / z[seen]), torch.floor(uvw[seen, 1] / z[seen])
            seen &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
            hit = torch.ones(len(X), dtype=torch.bool)  # unseen: not carved by this camera
            hit[seen] = mask[v[seen].long(), u[seen].long()]
            inside &= hit
        return inside.to(points.device)
