"""Neural Body model files: weights in safetensors (which never runs code) with JSON
metadata: the model config, the subject's vertex and frame counts, and ``info``."""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import torch

from recon.configdict import check_model_fits_file, dataclass_from_dict
from recon.errors import InputError
from recon.io import current_umask, json_default

__all__ = ["save_model", "load_model", "MODEL_FORMAT"]

MODEL_FORMAT = "recon-neuralbody-model/1"


def save_model(path: Path, model, cfg, *, vertices: int, frames: int, info: dict | None = None) -> Path:
    """Write the model atomically (a temporary file renamed into place)."""
    from safetensors.torch import save_file

    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format": MODEL_FORMAT, "config": json.dumps(asdict(cfg)), "vertices": str(int(vertices)),
            "frames": str(int(frames)), "info": json.dumps(info or {}, default=json_default)}
    tmp = path.with_name(f".{path.name}.tmp")
    save_file(state, str(tmp), metadata=meta)
    os.chmod(tmp, 0o666 & ~current_umask())
    tmp.replace(path)
    return path


def load_model(path: Path, device: str | torch.device = "cpu"):
    """``(model in eval mode, info)`` from a file :func:`save_model` wrote; refuses other
    formats and weights that do not fit the config."""
    from safetensors import SafetensorError, safe_open

    from .config import NeuralBodyConfig
    from .model import NeuralBody

    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {path}: no such file")
    try:
        f = safe_open(str(path), framework="pt", device="cpu")
    except (SafetensorError, OSError, ValueError) as e:
        raise InputError(f"checkpoint {path}: not a readable safetensors model file ({e})") from None
    meta = f.metadata() or {}
    if meta.get("format") != MODEL_FORMAT:
        raise InputError(f"checkpoint {path}: expected format {MODEL_FORMAT!r}, found {meta.get('format')!r}")
    try:
        data, info = json.loads(meta["config"]), json.loads(meta.get("info", "{}"))
        vertices, frames = int(meta["vertices"]), int(meta["frames"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"checkpoint {path}: its metadata does not describe a model of this version ({e})") from None
    if not (0 < vertices <= 10**7 and 0 < frames <= 10**6):
        raise InputError(f"checkpoint {path}: expected 1 to 10^7 vertices and 1 to 10^6 frames, got {vertices} "
                         f"and {frames}")
    cfg = dataclass_from_dict(NeuralBodyConfig, data, f"checkpoint {path}: config")
    try:
        cfg.validate()
    except InputError as e:
        raise InputError(f"checkpoint {path}: config: {e}") from None
    check_model_fits_file(lambda: NeuralBody(cfg, vertices, frames), path.stat().st_size, f"checkpoint {path}: config")
    model = NeuralBody(cfg, vertices, frames)
    try:
        model.load_state_dict({k: f.get_tensor(k) for k in f.keys()})
    except RuntimeError as e:
        raise InputError(f"checkpoint {path}: its weights do not fit its config ({str(e).splitlines()[0]})") from None
    return model.to(device).eval(), info
