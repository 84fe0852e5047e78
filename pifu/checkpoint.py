"""Model files that load without executing code.

``model.safetensors`` (:mod:`recon.modelfile`): the weights and three JSON records: the model config (:func:`pifu.config.config_to_dict`), the
:class:`~pifu.config.InferenceConfig` meshes are made with (``recon calibrate`` sets
it), and ``info`` (training step, validation scores, the command, the calibration).
The training state for ``--resume`` is the shared trainer's (:mod:`recon.train`).
"""

from __future__ import annotations

from pathlib import Path

import torch

from recon.modelfile import load_weights, read_model_file, write_model_file

from .config import InferenceConfig, PifuConfig, config_from_dict, config_to_dict, inference_from_dict
from .model import PixelAlignedIF, build_model

__all__ = ["save_model", "load_model", "read_model_info", "MODEL_FORMAT"]

MODEL_FORMAT = "recon-pifu-model/2"


def save_model(path: Path, model: PixelAlignedIF, cfg: PifuConfig, *, inference: InferenceConfig | None = None,
               info: dict | None = None) -> Path:
    """Write weights, config, inference settings and info atomically (a temporary file
    renamed into place)."""
    from dataclasses import asdict

    inference = inference or InferenceConfig()
    inference.validate()
    return write_model_file(path, model, MODEL_FORMAT, {"config": config_to_dict(cfg), "inference": asdict(inference),
                                                        "info": info or {}})


def _open(path: Path):
    return read_model_file(path, MODEL_FORMAT, ("config", "inference", "info"),
                           expected="model.safetensors as `recon train pifu` writes it")


def _records(file) -> tuple[PifuConfig, InferenceConfig, dict]:
    rec = file.records
    return (config_from_dict(rec["config"], where=f"{file.where}: config"),
            inference_from_dict(rec["inference"], where=f"{file.where}: inference"), rec["info"])


def read_model_info(path: Path) -> tuple[PifuConfig, InferenceConfig, dict]:
    """The config, inference settings and info record of a model file, without loading
    its weights."""
    return _records(_open(path))


def load_model(path: Path, device: str | torch.device = "cpu") -> tuple[PixelAlignedIF, InferenceConfig, dict]:
    """Build the model its config describes and load the weights (strictly: every
    tensor present with its shape). Returns ``(model in eval mode, inference, info)``."""
    file = _open(path)
    cfg, inference, info = _records(file)
    return load_weights(lambda: build_model(cfg), file, device), inference, info
