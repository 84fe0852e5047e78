"""PIFuHD inference: the same pipeline as PIFu's (:mod:`pifu.digitize`: masks, frames,
carving, silhouette fill, colours), with the crop prepared at the fine size and both
levels encoded from it (:func:`pifu.hd.inputs.level_inputs`). The surface is the fine
level's; carving and the fill read the coarse level's depth maps."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from recon.image import LoadedImage

from ..config import InferenceConfig, PifuConfig
from ..digitize import DEFAULT_SUBJECT_SIZE_M, PifuField, PreparedImage, Reconstructor, prepare_image
from .config import PifuHDConfig
from .inputs import level_inputs
from .model import MultiLevelIF

__all__ = ["HDReconstructor", "load"]


@dataclass
class HDReconstructor(Reconstructor):
    """A loaded PIFuHD model (``pifu.hd.load(checkpoint)``), digitizing as
    :class:`pifu.digitize.Reconstructor` does."""

    model: MultiLevelIF

    @property
    def config(self) -> PifuConfig:
        """The coarse level's config (its margin frames the crop)."""
        return self.model.cfg.coarse

    @property
    def hd_config(self) -> PifuHDConfig:
        return self.model.cfg

    def prepare(self, loaded: LoadedImage, camera=None, *, subject_depth_m: float | None = None,
                subject_size_m: float = DEFAULT_SUBJECT_SIZE_M) -> PreparedImage:
        fine = replace(self.config, image_size=self.hd_config.fine.image_size)
        return prepare_image(loaded, fine, camera, subject_depth_m=subject_depth_m, subject_size_m=subject_size_m)

    @property
    def normal_net(self):
        return self.model.normal_net

    @torch.no_grad()
    def encode(self, prepared: PreparedImage, inference: InferenceConfig | None = None, *,
               normal_maps=None, body=None) -> PifuField:
        if body is not None:
            from recon.errors import InputError

            raise InputError("body: a PIFuHD model reads no body features (expected none; see --method body-guided)")
        cfg = self.hd_config
        img = prepared.image[None].to(self.device)
        mask = torch.from_numpy(np.ascontiguousarray(prepared.mask))[None].to(self.device)
        normals = None
        if normal_maps is not None and cfg.normal_maps:
            normals = self.normals_of(prepared, None, cfg.coarse.image_size, normal_maps)
        coarse, fine = level_inputs(cfg, img, mask, normal_net=self.model.normal_net, normals=normals)
        return PifuField(self.model, self.model.encode(coarse, fine), prepared.frame, inference or self.inference,
                         mask=prepared.mask)

    def save(self, path: Path, *, inference: InferenceConfig | None = None, info: dict | None = None) -> Path:
        from .checkpoint import save_hd_model

        return save_hd_model(path, self.model, self.hd_config, inference=inference or self.inference,
                             info=self.info if info is None else info)


def load(checkpoint: str | Path, device: str | torch.device = "cpu") -> HDReconstructor:
    """An :class:`HDReconstructor` from a PIFuHD ``model.safetensors`` (:mod:`pifu.hd.checkpoint`)."""
    from .checkpoint import load_hd_model

    model, inference, info = load_hd_model(Path(checkpoint), device)
    return HDReconstructor(model, inference, info)
