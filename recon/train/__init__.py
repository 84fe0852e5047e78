"""A method-independent trainer: devices, DDP under torchrun, data order, mixed precision,
run folder, checkpoints, ``--resume`` and logs, shared by every method (PIFu, Neural
Body, PIFuHD). A method supplies a :class:`TrainTask` (model, optimizer, schedule, data,
loss, validation, model file) and calls ``train(task, cfg)`` with a :class:`TrainerConfig`.

Importing this package (and :mod:`recon.train.config`) does not import torch, so that a
CLI can build its flags cheaply: :func:`train` and the other torch-side names load
:mod:`recon.train.trainer` on first access.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .config import CHECKPOINT_FORMAT, RESUME_EXEMPT, RUN_FORMAT, TrainerConfig
from .errors import TrainingDiverged
from .task import ItemSource, TrainTask

if TYPE_CHECKING:
    from .checkpoint import load_checkpoint, save_checkpoint
    from .trainer import MODEL_FILE, config_differences, resolve_device, step_items, train

__all__ = [
    "CHECKPOINT_FORMAT",
    "ItemSource",
    "MODEL_FILE",
    "RESUME_EXEMPT",
    "RUN_FORMAT",
    "TrainTask",
    "TrainerConfig",
    "TrainingDiverged",
    "config_differences",
    "load_checkpoint",
    "resolve_device",
    "save_checkpoint",
    "step_items",
    "train",
]

_LAZY = {
    "train": "trainer", "resolve_device": "trainer", "step_items": "trainer", "config_differences": "trainer",
    "MODEL_FILE": "trainer", "load_checkpoint": "checkpoint", "save_checkpoint": "checkpoint",
}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
