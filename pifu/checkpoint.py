"""Model files that load without executing code.

``model.safetensors``: the weights (safetensors never runs code) and, in its metadata,
three JSON records: the model config (:func:`pifu.config.config_to_dict`), the
:class:`~pifu.config.InferenceConfig` meshes are made with (``recon calibrate`` sets
it), and ``info`` (training step, validation scores, the command, the calibration).
The training state for ``--resume`` is the shared trainer's (:mod:`recon.train`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from recon.configdict import check_model_fits_file
from recon.errors import InputError
from recon.io import current_umask, json_default

from .config import InferenceConfig, PifuConfig, config_from_dict, config_to_dict, inference_from_dict
from .model import PixelAlignedIF, build_model

__all__ = ["save_model", "load_model", "read_model_info", "MODEL_FORMAT"]

MODEL_FORMAT = "recon-pifu-model/2"


def save_model(path: Path, model: PixelAlignedIF, cfg: PifuConfig, *, inference: InferenceConfig | None = None,
               info: dict | None = None) -> Path:
    """Write weights, config, inference settings and info atomically (a temporary file
    renamed into place)."""
    from dataclasses import asdict

    from safetensors.torch import save_file

    path = Path(path)
    inference = inference or InferenceConfig()
    inference.validate()
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format": MODEL_FORMAT, "config": json.dumps(config_to_dict(cfg)),
            "inference": json.dumps(asdict(inference)), "info": json.dumps(info or {}, default=json_default)}
    tmp = path.with_name(f".{path.name}.tmp")
    save_file(state, str(tmp), metadata=meta)
    os.chmod(tmp, 0o666 & ~current_umask())  # safetensors writes 0600; a model file is an ordinary file
    tmp.replace(path)
    return path


def _open(path: Path):
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {path}: no such file")
    try:
        return safe_open(str(path), framework="pt", device="cpu")
    except (SafetensorError, OSError, ValueError) as e:
        raise InputError(
            f"checkpoint {path}: not a readable safetensors model file ({e}); expected model.safetensors as "
            "`recon train pifu` writes it"
        ) from None


def read_model_info(path: Path) -> tuple[PifuConfig, InferenceConfig, dict]:
    """The config, inference settings and info record of a model file, without loading
    its weights."""
    f = _open(path)
    meta = f.metadata() or {}
    if meta.get("format") != MODEL_FORMAT:
        raise InputError(f"checkpoint {path}: expected format {MODEL_FORMAT!r} in its metadata, found "
                         f"{meta.get('format')!r} (a model file of another version of recon)")
    try:
        cfg_data, inf_data, info = (json.loads(meta[k]) for k in ("config", "inference", "info"))
    except (KeyError, json.JSONDecodeError) as e:
        raise InputError(f"checkpoint {path}: its metadata is missing a record or is not JSON ({e})") from None
    return (config_from_dict(cfg_data, where=f"checkpoint {path}: config"),
            inference_from_dict(inf_data, where=f"checkpoint {path}: inference"), info)


def load_model(path: Path, device: str | torch.device = "cpu") -> tuple[PixelAlignedIF, InferenceConfig, dict]:
    """Build the model its config describes and load the weights (strictly: every
    tensor present with its shape). Returns ``(model in eval mode, inference, info)``."""
    cfg, inference, info = read_model_info(path)
    check_model_fits_file(lambda: build_model(cfg), Path(path).stat().st_size, f"checkpoint {path}: config")
    f = _open(path)
    state = {k: f.get_tensor(k) for k in f.keys()}
    model = build_model(cfg)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(state) & set(expected) if state[k].shape != expected[k].shape)
    if missing or unexpected or wrong:
        raise InputError(
            f"checkpoint {path}: its weights do not match the model its config describes in this version of the code "
            f"({len(missing)} missing, e.g. {missing[:3]}; {len(unexpected)} unexpected, e.g. {unexpected[:3]}; "
            f"{len(wrong)} of another shape, e.g. {wrong[:3]})"
        )
    model.load_state_dict(state)
    return model.to(device).eval(), inference, info
