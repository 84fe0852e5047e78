"""PIFu configuration: plain dataclasses, saved as JSON beside the weights.

A checkpoint stores its :class:`PifuConfig` as a plain dict (never a pickled object),
and :func:`config_from_dict` refuses unknown or missing keys, so a checkpoint written
by a different version of the code fails with a message instead of a wrong model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from recon.errors import InputError

__all__ = [
    "EncoderConfig",
    "HeadConfig",
    "PifuConfig",
    "NAMED_CONFIGS",
    "named_config",
    "config_to_dict",
    "config_from_dict",
    "CONFIG_FORMAT",
]

CONFIG_FORMAT = "recon-pifu-config/4"
#: Older formats this code reads, with the values that reproduce their models.
_UPGRADES = {
    "recon-pifu-config/1": {"depth_maps": False, "depth_gap_unit": 0.02, "facing": False, "depth_quantiles": []},
    "recon-pifu-config/2": {"facing": False, "depth_quantiles": []},
    "recon-pifu-config/3": {"depth_quantiles": []},
}
#: The most quantiles a depth map may carry per side.
MAX_DEPTH_QUANTILES = 9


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
    facing: bool = field(
        default=False,
        metadata={"help": "also predict, from every stack's features over the whole image, the direction the subject "
                          "faces in the view (supervised in training) and give it to the occupancy and depth-map heads: an "
                          "orthographic image looks alike from the front and the back, and pixel-local features "
                          "alone hedge between the two depth orders (PIFu: off)"},
    )
    depth_quantiles: tuple[float, ...] = field(
        default=(),
        metadata={"help": "empty: one front and one back depth map, trained by L1 (their median); q1 < ... < qK "
                          "in (0, 1): K maps per side, each trained by the pinball loss at its quantile, the head "
                          "sees the gap to every one, and carving keeps what lies between the front's lowest and "
                          "the back's highest: a stride one image cannot decide keeps both of its hypotheses "
                          "(needs depth_maps)"},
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

    def validate(self) -> None:
        if self.image_size < 32 or self.image_size % (8 * self.encoder.downsample):
            raise InputError(
                f"image_size: expected a multiple of {8 * self.encoder.downsample} >= 32, got {self.image_size}"
            )
        if not 0 <= self.depth_frequencies <= 16:
            raise InputError(f"depth_frequencies: expected 0 to 16 octaves, got {self.depth_frequencies}")
        if not self.depth_gap_unit > 0:
            raise InputError(f"depth_gap_unit: expected a positive normalised depth, got {self.depth_gap_unit}")
        q = list(self.depth_quantiles)
        if q and not self.depth_maps:
            raise InputError(f"depth_quantiles: {q} need depth_maps (a model without depth maps has none)")
        if len(q) > MAX_DEPTH_QUANTILES or not all(0 < a < 1 for a in q) or any(a >= b for a, b in zip(q, q[1:])):
            raise InputError(f"depth_quantiles: expected at most {MAX_DEPTH_QUANTILES} increasing quantiles in "
                             f"(0, 1), got {q}")
        if not self.margin >= 1.0:
            raise InputError(f"margin: expected a factor >= 1 around the subject, got {self.margin}")
        self.encoder.validate()
        self.head.validate()

    @property
    def depth_map_count(self) -> int:
        """Depth maps per side: one per quantile, or the one L1 map (0 without ``depth_maps``)."""
        return max(1, len(self.depth_quantiles)) if self.depth_maps else 0

    @property
    def feature_dim(self) -> int:
        """Input width of the head: image features, the depth and its sin/cos encoding,
        the gaps to the predicted front and back depths (``depth_maps``; one per
        quantile and side), and the predicted facing direction (``facing``), in this order."""
        return (self.encoder.channels + 1 + 2 * self.depth_frequencies + 2 * self.depth_map_count
                + (3 if self.facing else 0))


def _small() -> PifuConfig:
    return PifuConfig(
        name="small",
        image_size=256,
        encoder=EncoderConfig(stacks=2, depth=2, channels=64, stem_channels=32, downsample=4, groups=8),
        head=HeadConfig(hidden=(256, 128, 64), skip_layers=(1, 2)),
        depth_frequencies=6,
        depth_maps=True,
    )


def _small_pifu() -> PifuConfig:
    return dataclasses.replace(_small(), name="small-pifu", depth_maps=False, facing=False)


NAMED_CONFIGS = {"paper": PifuConfig, "small": _small, "small-pifu": _small_pifu}


def named_config(name: str) -> PifuConfig:
    """``"paper"`` (PIFu's size, about 15.6 M parameters), ``"small"`` (trains on a CPU;
    with depth maps) or ``"small-pifu"`` (the small one without them, as PIFu)."""
    if name not in NAMED_CONFIGS:
        raise InputError(f"config: expected one of {sorted(NAMED_CONFIGS)}, got {name!r}")
    cfg = NAMED_CONFIGS[name]()
    cfg.validate()
    return cfg


def config_to_dict(cfg: Any) -> dict:
    """A dataclass config as plain JSON-able data (tuples become lists)."""
    d = dataclasses.asdict(cfg)
    return {"format": CONFIG_FORMAT, **d} if isinstance(cfg, PifuConfig) else d


def _build(cls: type, data: Any, where: str):
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    missing = sorted(n for n, f in fields.items() if n not in data)
    if unknown or missing:
        raise InputError(
            f"{where}: does not match this version of the code (unknown keys {unknown}, missing keys {missing})"
        )
    kwargs = {}
    for name, f in fields.items():
        value = data[name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            value = _build(type(default), value, f"{where}.{name}")
        elif isinstance(default, tuple):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def config_from_dict(data: dict, where: str = "config") -> PifuConfig:
    """The inverse of :func:`config_to_dict`; refuses a config of another format or shape."""
    found = data.get("format") if isinstance(data, dict) else type(data).__name__
    if found != CONFIG_FORMAT and found not in _UPGRADES:
        raise InputError(f"{where}: expected format {CONFIG_FORMAT!r}, found {found!r}")
    data = {**_UPGRADES.get(found, {}), **{k: v for k, v in data.items() if k != "format"}}
    cfg = _build(PifuConfig, data, where)
    cfg.validate()
    return cfg
