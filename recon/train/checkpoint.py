"""``RUN/checkpoint.pt``: the training state for ``--resume``, loadable without executing code.

A dict of tensors, numbers, strings, lists and dicts (the model's and optimizer's state
dicts, the gradient scaler's, torch's RNG states, the step) written by ``torch.save``
and read with ``torch.load(weights_only=True)``, which refuses any pickle that would
construct other objects or call functions. The training config record travels as a
JSON string, so that its structure never depends on what the unpickler allows.

Keys: ``format`` (:data:`CHECKPOINT_FORMAT`), ``step`` (updates done), ``world_size``,
``config`` (JSON: ``{"trainer": ..., "task": ...}``), ``model``, ``optimizer``,
``scaler`` (``{}`` when no gradient scaler runs), ``rng`` (``{"cpu": ByteTensor,
"cuda": ByteTensor or None}``), ``val`` (the last validation scores), ``running``
(the loss sums since the last train line, so a resumed run logs what an uninterrupted
one would).
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch

from recon.errors import InputError
from recon.io import atomic_output

from .config import CHECKPOINT_FORMAT

__all__ = ["save_checkpoint", "load_checkpoint"]

_KEYS = {"step": int, "world_size": int, "config": str, "model": dict, "optimizer": dict, "scaler": dict,
         "rng": dict, "val": dict, "running": dict}


def save_checkpoint(path: Path, state: dict) -> Path:
    """Write ``state`` (see the module docstring) atomically: into a hidden temporary file
    in the same folder, renamed onto ``path`` once complete, so that an interruption
    (Ctrl-C, a killed job, a full disk) leaves the previous checkpoint intact."""
    path = Path(path)
    with atomic_output(path, force=True, suffixes=None) as tmp:
        torch.save({"format": CHECKPOINT_FORMAT, **state}, tmp)
    return path


def _first_reason(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    named = [ln for ln in lines if "GLOBAL" in ln or "Unsupported" in ln]
    return (named or lines or [type(exc).__name__])[0]


def load_checkpoint(path: Path) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` (tensors on CPU).

    Raises :class:`InputError` for a missing file, one that needs arbitrary unpickling
    (e.g. crafted to run code: refused, nothing of it runs), a corrupt or truncated
    file, and a file of another format."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "weights only" in str(e).lower() and "GLOBAL" in str(e):  # a class or function: crafted or foreign
            raise InputError(
                f"checkpoint {path}: refused, it holds objects other than tensors and plain data "
                f"(torch.load weights_only=True: {_first_reason(e)})"
            ) from None
        raise InputError(f"checkpoint {path}: not a readable training checkpoint ({_first_reason(e)})") from None
    except Exception as e:  # noqa: BLE001 - torch raises RuntimeError, KeyError, EOFError, ... on corrupt files
        raise InputError(
            f"checkpoint {path}: not a readable training checkpoint ({type(e).__name__}: {_first_reason(e)})"
        ) from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise InputError(f"checkpoint {path}: expected a dict of format {CHECKPOINT_FORMAT!r}, found {found!r}")
    wrong = [k for k, tp in _KEYS.items() if not isinstance(state.get(k), tp)]
    if wrong:
        raise InputError(f"checkpoint {path}: missing or mistyped entries {wrong} (expected {CHECKPOINT_FORMAT})")
    return state
