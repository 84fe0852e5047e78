"""Neural Body model files (:mod:`recon.modelfile`): the weights, and as JSON records
the model config, the subject's vertex and frame counts, and ``info``."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from recon.errors import InputError
from recon.modelfile import load_weights, read_model_file, write_model_file

__all__ = ["save_model", "load_model", "MODEL_FORMAT"]

MODEL_FORMAT = "recon-neuralbody-model/1"


def save_model(path: Path, model, cfg, *, vertices: int, frames: int, info: dict | None = None) -> Path:
    """Write the model atomically (a temporary file renamed into place)."""
    return write_model_file(path, model, MODEL_FORMAT, {"config": asdict(cfg), "vertices": int(vertices),
                                                        "frames": int(frames), "info": info or {}})


def load_model(path: Path, device: str | torch.device = "cpu"):
    """``(model in eval mode, info)`` from a file :func:`save_model` wrote; refuses other
    formats and weights that do not fit the config."""
    from .config import NeuralBodyConfig
    from .model import NeuralBody

    file = read_model_file(path, MODEL_FORMAT, ("config", "vertices", "frames"),
                           expected="model.safetensors as `recon video train` writes it")
    rec = file.records
    try:
        vertices, frames, info = int(rec["vertices"]), int(rec["frames"]), dict(rec.get("info", {}))
    except (TypeError, ValueError) as e:
        raise InputError(f"{file.where}: its metadata does not describe a model of this version ({e})") from None
    if not (0 < vertices <= 10**7 and 0 < frames <= 10**6):
        raise InputError(f"{file.where}: expected 1 to 10^7 vertices and 1 to 10^6 frames, got {vertices} "
                         f"and {frames}")
    cfg = file.config(NeuralBodyConfig)
    return load_weights(lambda: NeuralBody(cfg, vertices, frames), file, device), info
