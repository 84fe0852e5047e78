"""Neural Body configuration: plain dataclasses (light: no torch import)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from recon.checks import check_int, positive
from recon.errors import InputError

__all__ = ["NeuralBodyConfig", "named_config", "NAMED_CONFIGS", "GEOMETRIES"]

#: What the geometry head predicts (:attr:`NeuralBodyConfig.geometry`).
GEOMETRIES = ("density", "sdf")


@dataclass
class NeuralBodyConfig:
    """Structured latent codes on the body's vertices, diffused by a sparse CNN and
    decoded into density and colour."""

    name: str = "paper"
    code_dim: int = field(default=16, metadata={"help": "latent code channels per body vertex"})
    voxel_size_m: float = field(default=0.005, metadata={"help": "voxel size (m) the codes are gathered at"})
    stem_channels: int = field(default=16, metadata={"help": "channels of the two submanifold convolutions"})
    stage_channels: tuple[int, ...] = field(
        default=(32, 64, 128, 128),
        metadata={"help": "channels of the stride-2 stages; their volumes (2, 4, 8, 16 x the voxel) are sampled"})
    stage_convs: tuple[int, ...] = field(
        default=(2, 2, 3, 3), metadata={"help": "submanifold convolutions after each stage's stride-2 one"})
    density_hidden: tuple[int, ...] = field(default=(256, 256, 256), metadata={"help": "density MLP widths"})
    colour_hidden: tuple[int, int] = field(
        default=(256, 128), metadata={"help": "colour MLP widths: before and after the view and position inputs"})
    frame_latent_dim: int = field(default=128, metadata={"help": "per-frame latent code (appearance) channels"})
    view_frequencies: int = field(default=4, metadata={"help": "octaves of the view direction's encoding"})
    position_frequencies: int = field(default=10, metadata={"help": "octaves of the position's encoding"})
    geometry: str = field(
        default="density",
        metadata={"help": "what the geometry head predicts: a density (Neural Body's) or a signed distance whose "
                          "density is VolSDF's Laplace CDF (sdf; the surface is its zero level)"})
    sdf_beta_init_m: float = field(
        default=0.02, metadata={"help": "sdf: initial scale beta (m) of the Laplace density; learnt"})
    sdf_beta_min_m: float = field(
        default=0.002, metadata={"help": "sdf: floor of beta (m); a sharper density than the ray samples can "
                                         "resolve would not train"})

    def validate(self) -> None:
        for name in ("code_dim", "stem_channels", "frame_latent_dim"):
            check_int(name, getattr(self, name), 1)
        positive("voxel_size_m", self.voxel_size_m)
        if not self.stage_channels or len(self.stage_channels) != len(self.stage_convs):
            raise InputError(f"stage_channels and stage_convs: expected one entry per stage each, got "
                             f"{list(self.stage_channels)} and {list(self.stage_convs)}")
        for c in (*self.stage_channels, *self.density_hidden, *self.colour_hidden):
            check_int("a width", c, 1)
        for n in self.stage_convs:
            check_int("stage_convs", n, 0)
        for name in ("view_frequencies", "position_frequencies"):
            check_int(name, getattr(self, name), 0)
        if self.geometry not in GEOMETRIES:
            raise InputError(f"geometry: expected one of {list(GEOMETRIES)}, got {self.geometry!r}")
        positive("sdf_beta_init_m", self.sdf_beta_init_m)
        positive("sdf_beta_min_m", self.sdf_beta_min_m)
        if self.sdf_beta_min_m > self.sdf_beta_init_m:
            raise InputError(f"sdf_beta_min_m: expected at most sdf_beta_init_m ({self.sdf_beta_init_m}), got "
                             f"{self.sdf_beta_min_m}")

    @property
    def feature_dim(self) -> int:
        """Width of a query point's feature: the sampled stage volumes, concatenated."""
        return sum(self.stage_channels)

    @property
    def stage_voxel_sizes(self) -> tuple[float, ...]:
        """The voxel size (m) of each stage's volume."""
        return tuple(self.voxel_size_m * 2 ** (i + 1) for i in range(len(self.stage_channels)))


def _cpu() -> NeuralBodyConfig:
    """Small enough to train on two CPU cores: 1 cm voxels (2-16 cm volumes), thin
    stages and MLPs."""
    return NeuralBodyConfig(name="cpu", voxel_size_m=0.01, stem_channels=16, stage_channels=(16, 32, 32, 32),
                            stage_convs=(1, 1, 1, 1), density_hidden=(128, 128), colour_hidden=(128, 64),
                            frame_latent_dim=32, view_frequencies=4, position_frequencies=6)


NAMED_CONFIGS = {"paper": NeuralBodyConfig, "cpu": _cpu}


def named_config(name: str, geometry: str = "density") -> NeuralBodyConfig:
    """``"paper"`` (Neural Body's sizes, for a GPU) or ``"cpu"`` (small), with a density
    (Neural Body's) or signed-distance geometry head."""
    if name not in NAMED_CONFIGS:
        raise InputError(f"config: expected one of {sorted(NAMED_CONFIGS)}, got {name!r}")
    cfg = dataclasses.replace(NAMED_CONFIGS[name](), geometry=geometry)
    cfg.validate()
    return cfg
