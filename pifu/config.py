"""PIFu configuration: plain dataclasses, saved as JSON beside the weights.

A checkpoint stores its :class:`PifuConfig` as a plain dict (never a pickled object),
and :func:`config_from_dict` refuses unknown or missing keys, so a checkpoint written
by a different version of the code fails with a message instead of a wrong model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, Optional

from recon.configdict import dataclass_from_dict
from recon.errors import InputError

__all__ = [
    "EncoderConfig",
    "HeadConfig",
    "PifuConfig",
    "InferenceConfig",
    "NAMED_CONFIGS",
    "named_config",
    "same_but_normals",
    "same_but_inputs",
    "config_to_dict",
    "config_from_dict",
    "inference_from_dict",
    "CONFIG_FORMAT",
    "READABLE_FORMATS",
]

CONFIG_FORMAT = "recon-pifu-config/7"
#: Earlier formats :func:`config_from_dict` still reads, with the fields they lack at
#: their defaults (/5: no ``normal_maps``, so an RGB-only model, as it was; /6: no
#: ``body_features``).
READABLE_FORMATS = {"recon-pifu-config/5": {"normal_maps": False, "body_features": False},
                    "recon-pifu-config/6": {"body_features": False}}


@dataclass
class EncoderConfig:
    """Stacked-hourglass image encoder (PIFu's HGFilter)."""

    stacks: int = field(default=4, metadata={"help": "hourglass stacks (each one is supervised)"})
    depth: int = field(default=2, metadata={"help": "recursion depth of each hourglass"})
    channels: int = field(default=256, metadata={"help": "feature channels of every hourglass (and the output)"})
    stem_channels: int = field(default=64, metadata={"help": "channels of the 7x7 stem convolution"})
    downsample: Literal[2, 4] = field(
        default=4, metadata={"help": "feature map = image / this (PIFu: 4, a stride-2 stem plus one pooling)"}
    )
    groups: int = field(default=32, metadata={"help": "GroupNorm groups (must divide every channel count)"})

    def validate(self) -> None:
        if self.stacks < 1 or self.depth < 1:
            raise InputError(f"encoder: expected stacks >= 1 and depth >= 1, got {self.stacks}, {self.depth}")
        if self.downsample not in (2, 4):
            raise InputError(f"encoder.downsample: expected 2 or 4, got {self.downsample}")
        # ConvBlocks split their output into 1/2, 1/4, 1/4, each normalised in groups; the
        # stem feeds a block of twice its width.
        for name, c in (("channels", self.channels), ("2 x stem_channels", 2 * self.stem_channels)):
            if c < 4 * self.groups or c % (4 * self.groups):
                raise InputError(f"encoder.{name}: expected a multiple of 4 x groups ({4 * self.groups}), got {c}")


@dataclass
class HeadConfig:
    """The occupancy MLP on [pixel-aligned feature, depth] (PIFu's SurfaceClassifier)."""

    hidden: tuple[int, ...] = field(
        default=(1024, 512, 256, 128), metadata={"help": "hidden widths (PIFu: 1024 512 256 128)"}
    )
    skip_layers: tuple[int, ...] = field(
        default=(1, 2, 3),
        metadata={"help": "hidden layers (0-based) that also receive the input feature (PIFu: 1 2 3)"},
    )
    negative_slope: float = field(default=0.01, metadata={"help": "leaky ReLU slope"})

    def validate(self) -> None:
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise InputError(f"head.hidden: expected positive widths, got {list(self.hidden)}")
        if any(not 0 < s < len(self.hidden) for s in self.skip_layers):
            raise InputError(
                f"head.skip_layers: expected indices in 1..{len(self.hidden) - 1}, got {list(self.skip_layers)}"
            )


@dataclass
class PifuConfig:
    """A pixel-aligned implicit function: the model and the frame it sees the world in."""

    name: str = "paper"
    image_size: int = field(default=512, metadata={"help": "square input image size in pixels"})
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    projection: Literal["orthographic", "weak-perspective"] = field(
        default="orthographic",
        metadata={"help": "how query points project into the image (weak perspective: one scale per image)"},
    )
    depth_frequencies: int = field(
        default=0,
        metadata={"help": "0: the head sees the raw depth (PIFu); K > 0: also sin/cos of it at K octaves, which "
                          "lets a small head learn sharp depth profiles in far fewer steps"},
    )
    depth_maps: bool = field(
        default=False,
        metadata={"help": "also predict the subject's front and back depth maps from every stack (supervised densely "
                          "in training) and give the head each point's depth gap to both: depth the occupancy loss "
                          "alone teaches slowly (PIFu: off)"},
    )
    depth_gap_unit: float = field(
        default=0.02,
        metadata={"help": "normalised depth that makes one unit of the head's depth-gap inputs (0.02: about 2 cm "
                          "on a 1.7 m subject framed with margin 1.1)"},
    )
    margin: float = field(
        default=1.1,
        metadata={"help": "crop size = margin x the subject's larger mask side (as the synthetic views are framed)"},
    )
    normal_maps: bool = field(
        default=False,
        metadata={"help": "the encoder also sees front and back normal maps of the subject (PIFuHD: 9 input channels, "
                          "RGB then front xyz then back xyz; pifu.normals predicts them)"},
    )
    body_features: bool = field(
        default=False,
        metadata={"help": "the head also sees local features of a body model fitted to the image at each point "
                          "(signed distance, normal, gaps to the body's front and back: pifu.body_features; ICON)"},
    )

    def validate(self) -> None:
        if self.image_size < 32 or self.image_size % (8 * self.encoder.downsample):
            raise InputError(
                f"image_size: expected a multiple of {8 * self.encoder.downsample} >= 32, got {self.image_size}"
            )
        if not 0 <= self.depth_frequencies <= 16:
            raise InputError(f"depth_frequencies: expected 0 to 16 octaves, got {self.depth_frequencies}")
        if not self.depth_gap_unit > 0:
            raise InputError(f"depth_gap_unit: expected a positive normalised depth, got {self.depth_gap_unit}")
        if not self.margin >= 1.0:
            raise InputError(f"margin: expected a factor >= 1 around the subject, got {self.margin}")
        self.encoder.validate()
        self.head.validate()

    @property
    def in_channels(self) -> int:
        """Channels of the encoder's input: RGB, and the two normal maps with ``normal_maps``."""
        return 3 + (6 if self.normal_maps else 0)

    @property
    def feature_dim(self) -> int:
        """Input width of the head: image features, the depth and its sin/cos encoding,
        (``depth_maps``) the gaps to the predicted front and back depths and
        (``body_features``) the body's features, in this order."""
        from .body_features import BODY_FEATURE_DIM

        return (self.encoder.channels + 1 + 2 * self.depth_frequencies + (2 if self.depth_maps else 0)
                + (BODY_FEATURE_DIM if self.body_features else 0))


@dataclass
class InferenceConfig:
    """How a model's occupancy becomes a surface: stored in its model file (set by
    ``recon calibrate``) and overridable per call."""

    level: float = field(default=0.5, metadata={"help": "occupancy level of the surface, in (0, 1)"})
    depth_margin_m: Optional[float] = field(
        default=None,
        metadata={"help": "carve away occupancy more than this (m) in front of the predicted front depth or behind "
                          "the predicted back depth (None: no carving; needs a model with depth maps)"},
    )
    silhouette_fill: Optional[float] = field(
        default=None,
        metadata={"help": "fill rays through the mask that never reach the level: their surface goes where the "
                          "occupancy reaches this fraction of the ray's maximum (None: no fill)"},
    )
    silhouette_fill_floor: float = field(
        default=0.0,
        metadata={"help": "leave a masked ray unfilled when its occupancy never exceeds this (the mask is taken to "
                          "be wrong there)"},
    )

    def validate(self) -> None:
        if not 0.0 < self.level < 1.0:
            raise InputError(f"level: expected an occupancy level in (0, 1), got {self.level}")
        if self.depth_margin_m is not None and not 0 <= self.depth_margin_m < float("inf"):
            raise InputError(f"depth_margin_m: expected a finite margin >= 0 m (or none), got {self.depth_margin_m}")
        if self.silhouette_fill is not None and not 0 < self.silhouette_fill <= 1:
            raise InputError(f"silhouette_fill: expected a fraction in (0, 1] of each ray's maximum (or none), "
                             f"got {self.silhouette_fill}")
        if not 0 <= self.silhouette_fill_floor < 1:
            raise InputError(f"silhouette_fill_floor: expected an occupancy in [0, 1), got {self.silhouette_fill_floor}")

    def with_overrides(self, **overrides) -> "InferenceConfig":
        """A copy with the given fields replaced where the value is not None; for the
        optional settings, ``inf`` (margin) and 0 (fill) ask for none."""
        changes = {k: v for k, v in overrides.items() if v is not None}
        if changes.get("depth_margin_m") == float("inf"):
            changes["depth_margin_m"] = None
        if changes.get("silhouette_fill") == 0:
            changes["silhouette_fill"] = None
        out = dataclasses.replace(self, **changes)
        out.validate()
        return out


def _small() -> PifuConfig:
    return PifuConfig(
        name="small",
        image_size=256,
        encoder=EncoderConfig(stacks=2, depth=2, channels=64, stem_channels=32, downsample=4, groups=8),
        head=HeadConfig(hidden=(256, 128, 64), skip_layers=(1, 2)),
        depth_frequencies=6,
        depth_maps=True,
    )


def _small_normals() -> PifuConfig:
    return dataclasses.replace(_small(), name="small-normals", normal_maps=True)


def _paper_normals() -> PifuConfig:
    return PifuConfig(name="paper-normals", normal_maps=True)


def _small_body() -> PifuConfig:
    return dataclasses.replace(_small(), name="small-body", body_features=True)


NAMED_CONFIGS = {"paper": PifuConfig, "small": _small, "paper-normals": _paper_normals, "small-normals": _small_normals,
                 "small-body": _small_body}


def named_config(name: str) -> PifuConfig:
    """``"paper"`` (PIFu's size, about 15.6 M parameters), ``"small"`` (trains on a CPU;
    with depth maps), each of them with normal maps (``"paper-normals"``, PIFuHD's
    coarse level; ``"small-normals"``), and ``"small-body"``: the small one reading a
    fitted body's features (the body-guided method)."""
    if name not in NAMED_CONFIGS:
        raise InputError(f"config: expected one of {sorted(NAMED_CONFIGS)}, got {name!r}")
    cfg = NAMED_CONFIGS[name]()
    cfg.validate()
    return cfg


def same_but_normals(without: PifuConfig, with_normals: PifuConfig) -> bool:
    """Whether ``with_normals`` is ``without`` plus normal maps (names aside): the model
    whose weights :func:`pifu.model.state_for_wider_input` can start it from."""
    a = dataclasses.replace(without, name="", normal_maps=True)
    return with_normals.normal_maps and not without.normal_maps and \
        config_to_dict(a) == config_to_dict(dataclasses.replace(with_normals, name=""))


def same_but_inputs(narrow: PifuConfig, wide: PifuConfig) -> bool:
    """Whether ``wide`` is ``narrow`` plus normal maps and/or body features (names
    aside): the model whose weights :func:`pifu.model.state_for_wider_input` can start
    it from (the new inputs' weights at zero)."""
    if (narrow.normal_maps and not wide.normal_maps) or (narrow.body_features and not wide.body_features):
        return False
    if (narrow.normal_maps, narrow.body_features) == (wide.normal_maps, wide.body_features):
        return False
    a = dataclasses.replace(narrow, name="", normal_maps=wide.normal_maps, body_features=wide.body_features)
    return config_to_dict(a) == config_to_dict(dataclasses.replace(wide, name=""))


def config_to_dict(cfg: Any) -> dict:
    """A dataclass config as plain JSON-able data (tuples become lists)."""
    d = dataclasses.asdict(cfg)
    return {"format": CONFIG_FORMAT, **d} if isinstance(cfg, PifuConfig) else d


def inference_from_dict(data: dict, where: str = "inference") -> InferenceConfig:
    """An :class:`InferenceConfig` from its JSON dict (unknown or missing keys and values
    of the wrong type refused: :func:`recon.configdict.dataclass_from_dict`)."""
    cfg = dataclass_from_dict(InferenceConfig, data, where)
    cfg.validate()
    return cfg


def config_from_dict(data: dict, where: str = "config") -> PifuConfig:
    """The inverse of :func:`config_to_dict`; refuses a config of another format or shape."""
    found = data.get("format") if isinstance(data, dict) else type(data).__name__
    if found != CONFIG_FORMAT and found not in READABLE_FORMATS:
        raise InputError(f"{where}: expected format {CONFIG_FORMAT!r} (or {sorted(READABLE_FORMATS)}), found {found!r}")
    data = {**READABLE_FORMATS.get(found, {}), **{k: v for k, v in data.items() if k != "format"}}
    cfg = dataclass_from_dict(PifuConfig, data, where)
    cfg.validate()
    return cfg
