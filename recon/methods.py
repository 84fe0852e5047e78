"""The registry of reconstruction methods, resolved lazily.

Each entry names a method package by string, so listing methods (``recon --help``,
``recon digitize --method``) imports no network code. A method package offers the
same small surface (its ``__init__``):

* ``Config``: its model config dataclass, and ``named_config(name)``;
* ``build_model(config)``: the network;
* ``train(...)``: training through :mod:`recon.train`;
* ``load(checkpoint=None, device="cpu")``: a loaded model (the shipped one when
  ``checkpoint`` is None and the method ships one, ``SHIPPED_CHECKPOINT``) whose
  ``field(...)`` returns a :class:`recon.pipeline.MethodField` for
  :func:`recon.pipeline.field_to_mesh` (an image method's takes an image, a video
  method's a video and a frame).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Literal

from .errors import InputError

__all__ = ["MethodEntry", "METHODS", "method_names", "load_method"]


@dataclass(frozen=True)
class MethodEntry:
    name: str
    package: str  # the importable package that implements it
    input: Literal["image", "video"]
    summary: str
    train_command: str  # "module:Class" of its ``recon train NAME`` verb (a config dataclass with main())
    train_summary: str  # that class's docstring's first line (recon --help lists it without importing it)


METHODS: dict[str, MethodEntry] = {
    "pifu": MethodEntry("pifu", "pifu", "image", "PIFu: a pixel-aligned implicit function over a stacked hourglass",
                        "pifu.train_config:TrainConfig",
                        "Train a PIFu model on a single-image set (one process; under torchrun: DDP)."),
    "pifuhd": MethodEntry("pifuhd", "pifu.hd", "image",
                          "PIFuHD: a coarse and a fine pixel-aligned level linked by Ω, with predicted normal maps",
                          "pifu.hd.train_config:HDTrainConfig",
                          "Train PIFuHD's fine level over a trained coarse level (one process; under torchrun: DDP)."),
    "body-guided": MethodEntry("body-guided", "pifu.guided", "image",
                               "body-guided PIFu (ICON-style): an anny body fitted to the image gives the field depth",
                               "pifu.guided.train_config:GuidedTrainConfig",
                               "Train a body-guided PIFu model on a single-image set and its scans' bodies (one "
                               "process; under torchrun: DDP)."),
    "neuralbody": MethodEntry("neuralbody", "neuralbody", "video",
                              "Neural Body: structured latent codes on the body, a sparse CNN, volume rendering",
                              "neuralbody.training:TrainConfig",
                              "Train a Neural Body model on a multi-view video (ZJU-MoCap layout)."),
}


def method_names(input: str | None = None) -> list[str]:
    """The registered methods (those taking ``input``, ``"image"`` or ``"video"``)."""
    return [n for n, e in METHODS.items() if input is None or e.input == input]


def load_method(name: str, input: str | None = None) -> ModuleType:
    """Import and return the package of method ``name``."""
    names = method_names(input)
    if name not in names:
        what = f"{input} method" if input else "method"
        raise InputError(f"method: expected a registered {what} ({', '.join(names)}), got {name!r}")
    return importlib.import_module(METHODS[name].package)
