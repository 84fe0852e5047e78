"""PIFuHD model files: one ``model.safetensors`` holding both levels and the normal net
they read (:mod:`recon.modelfile`), with three JSON records: the config
(:func:`pifu.hd.config.hd_config_to_dict`), the :class:`~pifu.config.InferenceConfig`
(``recon calibrate`` sets it) and ``info``."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from recon.modelfile import load_weights, read_model_file, write_model_file

from ..config import InferenceConfig, inference_from_dict
from .config import PifuHDConfig, hd_config_from_dict, hd_config_to_dict
from .model import MultiLevelIF

__all__ = ["HD_MODEL_FORMAT", "save_hd_model", "load_hd_model", "read_hd_model_info", "is_hd_model_file"]

HD_MODEL_FORMAT = "recon-pifuhd-model/1"


def save_hd_model(path: Path, model: MultiLevelIF, cfg: PifuHDConfig, *, inference: InferenceConfig | None = None,
                  info: dict | None = None) -> Path:
    inference = inference or InferenceConfig()
    inference.validate()
    return write_model_file(path, model, HD_MODEL_FORMAT, {"config": hd_config_to_dict(cfg),
                                                           "inference": asdict(inference), "info": info or {}})


def _open(path: Path):
    return read_model_file(path, HD_MODEL_FORMAT, ("config", "inference", "info"), what="PIFuHD model",
                           expected="model.safetensors as `recon train pifuhd` writes it")


def _records(file) -> tuple[PifuHDConfig, InferenceConfig, dict]:
    rec = file.records
    return (hd_config_from_dict(rec["config"], where=f"{file.where}: config"),
            inference_from_dict(rec["inference"], where=f"{file.where}: inference"), rec["info"])


def read_hd_model_info(path: Path) -> tuple[PifuHDConfig, InferenceConfig, dict]:
    return _records(_open(path))


def load_hd_model(path: Path, device: str | torch.device = "cpu") -> tuple[MultiLevelIF, InferenceConfig, dict]:
    """``(model in eval mode, inference, info)``; every tensor must be present with its shape."""
    file = _open(path)
    cfg, inference, info = _records(file)
    return load_weights(lambda: MultiLevelIF(cfg), file, device), inference, info


def is_hd_model_file(path: Path) -> bool:
    """Whether ``path`` is a readable safetensors file of the PIFuHD format (False for
    anything else, including unreadable files, which the right loader then reports)."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), "pt") as f:
            return (f.metadata() or {}).get("format") == HD_MODEL_FORMAT
    except (SafetensorError, OSError, ValueError):  # not one: the loader it goes to names the problem
        return False
