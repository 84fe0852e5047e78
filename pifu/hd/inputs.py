"""What each PIFuHD level sees of one crop, the same in training and digitizing.

The crop is prepared once at the fine size (:func:`pifu.digitize.prepare_image`, or
the training set's items): the fine image (B, 3, Sf, Sf) in [-1, 1], background zero,
and its mask (B, Sf, Sf). The coarse image is its box-filtered reduction to
(B, 3, Sc, Sc), masked again by the reduced mask (as the coarse level was trained on
crisp masked crops), so that a coarse pixel covers exactly ``Sf / Sc`` fine pixels a
side and the two images show the same picture. The normal maps are made at the coarse
size, where the normal net was trained (PIFuHD too predicts them at 512²): the normal
net's, or given ones (a scan's true normals, the upper bound), then upsampled for the
fine level (as PIFuHD does) and zeroed off the fine mask.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F

from .config import PifuHDConfig

__all__ = ["level_inputs"]


@torch.no_grad()
def _normals(normal_net, coarse_rgb: torch.Tensor, coarse_mask: torch.Tensor) -> torch.Tensor:
    return normal_net.predict(coarse_rgb, coarse_mask)


def level_inputs(cfg: PifuHDConfig, fine_image: torch.Tensor, fine_mask: torch.Tensor, *,
                 normal_net=None, normals: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(coarse input (B, Ic, Sc, Sc), fine input (B, If, Sf, Sf))`` of fine images
    (B, 3, Sf, Sf) and masks (B, Sf, Sf) bool. ``normals`` (B, 6, Sc, Sc): the front and
    back normals to give both levels (default: ``normal_net``'s, needed when a level
    sees normal maps)."""
    sc, sf = cfg.coarse.image_size, cfg.fine.image_size
    if fine_image.ndim != 4 or fine_image.shape[1:] != (3, sf, sf):
        raise ValueError(f"fine_image: expected shape (B, 3, {sf}, {sf}), got {tuple(fine_image.shape)}")
    if fine_mask.shape != (fine_image.shape[0], sf, sf):
        raise ValueError(f"fine_mask: expected shape ({fine_image.shape[0]}, {sf}, {sf}), got {tuple(fine_mask.shape)}")
    k = sf // sc
    m = fine_mask.to(fine_image.dtype)[:, None]
    coarse_mask = (F.avg_pool2d(m, k) > 0.5) if k > 1 else m > 0.5
    coarse_rgb = (F.avg_pool2d(fine_image, k) if k > 1 else fine_image) * coarse_mask
    if not cfg.normal_maps:
        return coarse_rgb, fine_image
    if normals is None:
        if normal_net is None:
            raise ValueError("normals: a level sees normal maps; give the normal net or the normals")
        normals = _normals(normal_net, coarse_rgb, coarse_mask[:, 0])
    if normals.shape != (fine_image.shape[0], 6, sc, sc):
        raise ValueError(f"normals: expected shape ({fine_image.shape[0]}, 6, {sc}, {sc}), got {tuple(normals.shape)}")
    normals = normals.to(fine_image.dtype)
    coarse = torch.cat([coarse_rgb, normals], 1) if cfg.coarse.normal_maps else coarse_rgb
    if not cfg.fine.normal_maps:
        return coarse, fine_image
    up = F.interpolate(normals, size=(sf, sf), mode="bilinear", align_corners=False) if k > 1 else normals
    return coarse, torch.cat([fine_image, up * m], 1)
