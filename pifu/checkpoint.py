"""Checkpoints that load without executing code.

* ``model.safetensors``: the weights (safetensors never runs code) and, in its
  metadata, the model config as JSON (:func:`pifu.config.config_to_dict`) plus a
  JSON ``info`` record (training step, validation scores, the command).
* ``checkpoint.pt`` (training state for ``--resume``): a dict of tensors and JSON
  strings written by ``torch.save`` and read with ``torch.load(weights_only=True)``,
  which refuses any pickle that would construct other objects or call functions.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from recon.errors import InputError
from recon.io import current_umask, json_default

from .config import PifuConfig, config_from_dict, config_to_dict
from .model import PixelAlignedIF, build_model

__all__ = ["save_model", "load_model", "read_model_info", "save_training_state", "load_training_state", "MODEL_FORMAT"]

MODEL_FORMAT = "recon-pifu-model/1"


def save_model(path: Path, model: PixelAlignedIF, cfg: PifuConfig, info: dict | None = None) -> Path:
    """Write weights + config atomically (a temporary file renamed into place)."""
    from safetensors.torch import save_file

    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format": MODEL_FORMAT, "config": json.dumps(config_to_dict(cfg)), "info": json.dumps(info or {})}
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


def read_model_info(path: Path) -> tuple[PifuConfig, dict]:
    """The config and info record of a model file, without loading its weights."""
    f = _open(path)
    meta = f.metadata() or {}
    if meta.get("format") != MODEL_FORMAT:
        raise InputError(f"checkpoint {path}: expected format {MODEL_FORMAT!r} in its metadata, found {meta.get('format')!r}")
    try:
        cfg_data, info = json.loads(meta["config"]), json.loads(meta.get("info", "{}"))
    except (KeyError, json.JSONDecodeError) as e:
        raise InputError(f"checkpoint {path}: its config metadata is missing or not JSON ({e})") from None
    return config_from_dict(cfg_data, where=f"checkpoint {path}: config"), info


def load_model(path: Path, device: str | torch.device = "cpu") -> tuple[PixelAlignedIF, dict]:
    """Build the model its config describes and load the weights (strictly: every
    tensor present with its shape). Returns ``(model in eval mode, info)``."""
    cfg, info = read_model_info(path)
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
    return model.to(device).eval(), info


def save_training_state(path: Path, model: PixelAlignedIF, opt: torch.optim.Optimizer, step: int, cfg: PifuConfig,
                        train_config: dict) -> Path:
    path = Path(path)
    state = {
        "format": MODEL_FORMAT,
        "config": json.dumps(config_to_dict(cfg)),
        "train_config": json.dumps(train_config, default=json_default),
        "step": int(step),
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
    }
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    tmp.replace(path)
    return path


def load_training_state(path: Path, cfg: PifuConfig | None = None) -> dict:
    """Read ``checkpoint.pt`` with ``weights_only=True``; a file that needs arbitrary
    unpickling (e.g. one crafted to run code) is refused with :class:`InputError`."""
    import pickle

    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise InputError(
            f"checkpoint {path}: refused, it holds objects other than tensors and plain data "
            f"(torch.load weights_only=True: {str(e).splitlines()[0]})"
        ) from None
    except (RuntimeError, EOFError, OSError) as e:
        raise InputError(f"checkpoint {path}: not a readable training checkpoint ({e})") from None
    if not isinstance(state, dict) or state.get("format") != MODEL_FORMAT:
        raise InputError(f"checkpoint {path}: expected a dict of format {MODEL_FORMAT!r}")
    saved = config_from_dict(json.loads(state["config"]), where=f"checkpoint {path}: config")
    if cfg is not None and config_to_dict(saved) != config_to_dict(cfg):
        raise InputError(f"checkpoint {path}: trained with model config {saved.name!r}, which differs from the requested one")
    return state
