"""PIFuHD's configuration: the coarse level (a :class:`~pifu.config.PifuConfig`), the
fine level, how they are linked (Ω), and the normal net they read; saved as JSON.

The fine level sees the same crop of the subject as the coarse one at ``fine.image_size``
(twice the coarse size in PIFuHD: 1024 over 512), through an hourglass that keeps more
resolution (PIFuHD: one stack, a stride-2 stem and no pooling, so its maps are half
its input). Its MLP reads [fine pixel feature, Ω], Ω being the activation of the coarse
MLP's hidden layer ``omega_layer`` at the same point: the coarse level's whole view of
the point (its global shape, its depth), which the fine level needs no explicit depth
beside. With ``fine.omega`` off the fine MLP reads [fine feature, depth] like a PIFu
level (the paper's "fine level alone").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

from recon.configdict import dataclass_from_dict
from recon.errors import InputError

from ..config import EncoderConfig, HeadConfig, PifuConfig, named_config
from ..normals import NormalNetConfig

__all__ = ["FineConfig", "PifuHDConfig", "NAMED_HD_CONFIGS", "named_hd_config", "hd_config_to_dict",
           "hd_config_from_dict", "HD_CONFIG_FORMAT"]

HD_CONFIG_FORMAT = "recon-pifuhd-config/1"


@dataclass
class FineConfig:
    """The fine level: a high-resolution encoder and its MLP."""

    image_size: int = field(default=1024, metadata={"help": "side of the fine level's image (PIFuHD: 2 x the coarse)"})
    encoder: EncoderConfig = field(
        default_factory=lambda: EncoderConfig(stacks=1, depth=4, channels=16, stem_channels=16, downsample=2,
                                              groups=2),
        metadata={"help": "the fine hourglass (PIFuHD: 1 stack, no pooling after the stem)"},
    )
    head: HeadConfig = field(
        default_factory=lambda: HeadConfig(hidden=(512, 256, 128), skip_layers=(1, 2)),
        metadata={"help": "the fine MLP on [fine feature, Ω] (PIFuHD: 272 -> 512 -> 256 -> 128 -> 1)"},
    )
    omega: bool = field(default=True, metadata={"help": "read the coarse level's Ω (off: the fine level alone, "
                                                        "reading the depth instead)"})
    depth_frequencies: int = field(default=6, metadata={"help": "sin/cos octaves of the depth read without Ω"})
    normal_maps: bool = field(default=True, metadata={"help": "the encoder also sees the normal maps, upsampled"})
    residual: bool = field(
        default=False,
        metadata={"help": "the fine MLP adds a correction to the coarse level's logit, its output layer starting at "
                          "zero so that both levels start as the coarse one: a small fine level then learns detail "
                          "instead of relearning the shape (PIFuHD: off)"},
    )

    @property
    def in_channels(self) -> int:
        return 3 + (6 if self.normal_maps else 0)

    @property
    def crop_step(self) -> int:
        """Training crops start at multiples of this many fine pixels: the encoder's
        stride times its poolings, where its maps of a crop and of the whole image line up."""
        return self.encoder.downsample * 2 ** self.encoder.depth


@dataclass
class PifuHDConfig:
    """Two pixel-aligned levels over one crop of the subject."""

    name: str = "paper"
    coarse: PifuConfig = field(default_factory=lambda: named_config("paper-normals"))
    fine: FineConfig = field(default_factory=FineConfig)
    omega_layer: int = field(
        default=2, metadata={"help": "the coarse MLP's hidden layer (0-based) whose activation is Ω (PIFuHD: 2, the "
                                     "256-wide one of 1024 512 256 128)"})
    normal_net: Optional[NormalNetConfig] = field(
        default=None, metadata={"help": "the normal net the levels read (bundled in the model file); None when "
                                        "neither level sees normal maps"})

    def validate(self) -> None:
        self.coarse.validate()
        if self.coarse.body_features:
            raise InputError("coarse.body_features: PIFuHD's coarse level reads no body (expected false)")
        f = self.fine
        if f.image_size % self.coarse.image_size or f.image_size < self.coarse.image_size:
            raise InputError(f"fine.image_size: expected a multiple of the coarse image size "
                             f"({self.coarse.image_size}), got {f.image_size}")
        if f.image_size % f.crop_step:
            raise InputError(f"fine.image_size: expected a multiple of {f.crop_step} (the encoder's stride x "
                             f"2 ** depth), got {f.image_size}")
        f.encoder.validate()
        f.head.validate()
        if not 0 <= f.depth_frequencies <= 16:
            raise InputError(f"fine.depth_frequencies: expected 0 to 16 octaves, got {f.depth_frequencies}")
        if not 0 <= self.omega_layer < len(self.coarse.head.hidden):
            raise InputError(f"omega_layer: expected a hidden layer of the coarse MLP, 0 to "
                             f"{len(self.coarse.head.hidden) - 1}, got {self.omega_layer}")
        needs = self.coarse.normal_maps or f.normal_maps
        if needs and self.normal_net is None:
            raise InputError("normal_net: a level sees normal maps, so the config needs the normal net's config")
        if self.normal_net is not None:
            self.normal_net.validate()

    @property
    def omega_dim(self) -> int:
        return self.coarse.head.hidden[self.omega_layer]

    @property
    def fine_feature_dim(self) -> int:
        """Input width of the fine MLP: fine features, then Ω or the depth and its encoding."""
        link = self.omega_dim if self.fine.omega else 1 + 2 * self.fine.depth_frequencies
        return self.fine.encoder.channels + link

    @property
    def normal_maps(self) -> bool:
        return self.coarse.normal_maps or self.fine.normal_maps


def _small(fine_normals: bool = True, omega: bool = True, name: str = "small") -> PifuHDConfig:
    coarse = named_config("small-normals" if fine_normals else "small")
    return PifuHDConfig(
        name=name, coarse=coarse,
        fine=FineConfig(image_size=512,
                        encoder=EncoderConfig(stacks=1, depth=2, channels=32, stem_channels=16, downsample=2, groups=4),
                        head=HeadConfig(hidden=(128, 64, 32), skip_layers=(1, 2)), omega=omega,
                        normal_maps=fine_normals, residual=omega),
        omega_layer=2, normal_net=NormalNetConfig() if fine_normals else None)


NAMED_HD_CONFIGS = {
    "paper": PifuHDConfig,
    "small": _small,
    "small-no-normals": lambda: _small(fine_normals=False, name="small-no-normals"),
    "small-fine-alone": lambda: _small(omega=False, name="small-fine-alone"),
}


def named_hd_config(name: str) -> PifuHDConfig:
    """``"paper"`` (PIFuHD's layout), ``"small"`` (this CPU: a 256-px coarse level with
    normal maps, a 512-px fine level), ``"small-no-normals"`` and ``"small-fine-alone"``
    (the fine level without Ω)."""
    if name not in NAMED_HD_CONFIGS:
        raise InputError(f"config: expected one of {sorted(NAMED_HD_CONFIGS)}, got {name!r}")
    cfg = NAMED_HD_CONFIGS[name]()
    if name == "paper":
        cfg.normal_net = NormalNetConfig(name="paper", base_channels=64, downsamplings=4, res_blocks=9,
                                         max_channels=1024)
    cfg.validate()
    return cfg


def hd_config_to_dict(cfg: PifuHDConfig) -> dict:
    return {"format": HD_CONFIG_FORMAT, **dataclasses.asdict(cfg)}


def hd_config_from_dict(data: Any, where: str = "config") -> PifuHDConfig:
    found = data.get("format") if isinstance(data, dict) else type(data).__name__
    if found != HD_CONFIG_FORMAT:
        raise InputError(f"{where}: expected format {HD_CONFIG_FORMAT!r}, found {found!r}")
    data = {k: v for k, v in data.items() if k != "format"}
    if isinstance(data.get("coarse"), dict) and "body_features" not in data["coarse"]:
        # format /1 predates body-guided PIFu: its coarse level reads no body
        data["coarse"] = {**data["coarse"], "body_features": False}
    cfg = dataclass_from_dict(PifuHDConfig, data, where)
    cfg.validate()
    return cfg
