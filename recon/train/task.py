"""What a method supplies to the trainer: its model, optimizer, schedule, data, loss,
validation and model file. Everything else (devices, DDP, data order, mixed precision,
run folder, checkpoints, resume, logs) is the trainer's, so that every method trains,
resumes and logs the same way.

A method may subclass :class:`TrainTask` to inherit the optional hooks' defaults, or
just provide the methods (the trainer looks the optional ones up with ``getattr``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:  # annotations only: importing this module must not import torch
    import torch

__all__ = ["ItemSource", "TrainTask"]


@runtime_checkable
class ItemSource(Protocol):
    """A training set addressed by ``(index, epoch)``.

    The epoch is an argument (not an internal counter) so that an item is a pure
    function of its address: DataLoader workers, other DDP ranks and a resumed run all
    draw exactly the item the uninterrupted single-process run drew (augmentation and
    point sampling seeded from ``(index, epoch)``)."""

    def __len__(self) -> int: ...

    def item(self, index: int, epoch: int) -> dict:
        """Item ``index`` (``0 <= index < len(self)``) as drawn in ``epoch``; the same every call."""
        ...


class TrainTask(Protocol):
    """A method's side of training (PIFu, Neural Body, PIFuHD).

    Call order in each process: ``build_model`` (after ``torch.manual_seed(seed)``),
    then on a fresh run ``init_weights``, then ``build_optimizer``; on ``--resume`` the
    checkpoint's model, optimizer and RNG states replace what these built, so
    ``build_optimizer`` must build the same parameter groups on a resumed run as on a
    fresh one. Then ``dataset``, and per step ``learning_rate``, ``loss``; on rank 0
    ``validate`` and ``save_model``.
    """

    #: Optional: keys of :meth:`config_record` (dotted for nested ones, e.g.
    #: ``"sampling.cache"``; everything under a key included) that may change on
    #: ``--resume`` without changing what is trained, e.g. the path of a data folder
    #: that moved. Everything else must stay as the run started.
    resume_exempt: frozenset[str] = frozenset()
    #: Optional: settings added to :meth:`config_record` after runs were saved, each
    #: with the value those runs trained with (nested as the record is), so that
    #: ``--resume`` continues such a run while the setting keeps that value.
    resume_added: dict = {}

    def config_record(self) -> dict:
        """The method's full training config as JSON values (model config, losses,
        sampling, learning rate, ...). Stored with the trainer's settings in
        ``RUN/train_config.json`` and the checkpoint; ``--resume`` refuses a run whose
        record differs, so anything that changes what is trained belongs here."""
        ...

    def build_model(self) -> torch.nn.Module:
        """A freshly initialised model (on CPU; the trainer moves it to the device)."""
        ...

    def build_optimizer(self, model: torch.nn.Module) -> torch.optim.Optimizer:
        """The optimizer of ``model`` (the plain module, already on the device). A param
        group's optional ``"lr_scale"`` multiplies the scheduled rate for that group
        (e.g. new heads learning faster than a fine-tuned encoder)."""
        ...

    def learning_rate(self, step: int) -> float:
        """The rate of update ``step`` (0-based: the number of updates done before it);
        the trainer sets every param group's ``lr`` from it before each update."""
        ...

    def dataset(self) -> ItemSource:
        """The training items (every rank gets the same set; the trainer splits each step's batch)."""
        ...

    def collate(self, items: list[dict]) -> dict:
        """One process's batch from its ``batch_size`` items (usually stacked tensors,
        e.g. ``(B, ...)``). Runs in the DataLoader workers when ``--workers`` > 0, so it
        must not touch the device."""
        ...

    def loss(self, model: torch.nn.Module, batch: dict, device: torch.device) -> tuple[torch.Tensor, dict[str, float]]:
        """``(loss, parts)`` of one batch: ``loss`` a scalar tensor to minimise, the mean
        over the batch's items (so that DDP's gradient average over ranks equals the
        gradient of the whole step's batch), and ``parts`` named floats to log (the same
        names every step). Called under autocast when mixed precision is on: compute
        the loss itself from ``.float()`` outputs where precision matters. ``model`` is
        the DDP wrapper under torchrun: call it (its forward synchronises gradients);
        reach for ``model.module`` only for things other than the training forward.
        The batch is still where ``collate`` left it: move it to ``device`` here."""
        ...

    def validate(self, model: torch.nn.Module, device: torch.device) -> dict[str, float]:
        """Scores of the plain (unwrapped) model on fixed validation data. Rank 0 only,
        under ``torch.no_grad()``, in eval mode and with torch's RNG forked (so that
        validating does not change the training's random stream)."""
        ...

    def save_model(self, path: Path, model: torch.nn.Module, info: dict[str, Any]) -> None:
        """Write the deployable model file (e.g. ``RUN/model.safetensors``) atomically.
        ``info``: ``{"step": int, "val": scores, "train_command": str}``. Rank 0 only."""
        ...

    def init_weights(self, model: torch.nn.Module) -> None:
        """Optional: start a fresh run from other weights (fine-tuning). Not called on
        ``--resume``, whose weights come from the checkpoint. Called on every rank."""
        return None

    def start_info(self) -> dict:
        """Optional: extra JSON fields of the ``start`` line of ``metrics.jsonl`` (set
        sizes, validation items, ...); called after ``init_weights`` and ``dataset``."""
        return {}
