"""The trainer's settings, shared by every method (light: no torch import, so that the
CLI can build its flags without loading torch).

A method's training command holds a :class:`TrainerConfig` (as a dataclass field, whose
fields become flat flags through :mod:`recon.cliargs`, or as a base class) beside its own
settings (model, losses, sampling, learning rate), which it reports through
``TrainTask.config_record``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal, Optional

from recon.errors import InputError

__all__ = ["TrainerConfig", "RESUME_EXEMPT", "RUN_FORMAT", "CHECKPOINT_FORMAT"]

#: ``format`` of ``RUN/train_config.json``.
RUN_FORMAT = "recon-train-run/1"
#: ``format`` of ``RUN/checkpoint.pt``.
CHECKPOINT_FORMAT = "recon-train-checkpoint/1"

#: Trainer settings that may change on ``--resume`` without changing the run: they say
#: where and how this invocation runs, not what it trains (the weights of a resumed run
#: on the same device equal an uninterrupted run's whatever their values). ``output``:
#: a run folder may be moved; ``device``: a run may move to another machine (the
#: numerics then differ slightly, as between any two devices). Everything else, the
#: logging, validation and checkpoint cadences included (they shape the run's record),
#: must stay as the run started.
RESUME_EXEMPT: frozenset[str] = frozenset(
    {"output", "resume", "force", "stop_after", "progress", "threads", "workers", "device", "snapshot_every"}
)


@dataclass
class TrainerConfig:
    """Steps, batches, devices, mixed precision, run folder, logs and checkpoints of a training run."""

    output: Path = field(
        metadata={"help": "run folder (created if its parent exists); one that holds files is refused unless "
                          "--resume or --force", "aliases": ("-o",)}
    )
    steps: int = field(default=2000, metadata={"help": "optimizer steps of the whole run"})
    batch_size: int = field(
        default=4, metadata={"help": "items per step and process (under torchrun a step takes this x processes)"}
    )
    seed: int = field(default=0, metadata={"help": "seed of the model's initialisation, the data order and torch's RNG"})
    device: Literal["auto", "cpu", "cuda"] = field(
        default="auto", metadata={"help": "where to train (auto: CUDA when torch sees a GPU, else CPU)"}
    )
    amp: bool = field(
        default=True,
        metadata={"help": "mixed precision on CUDA: float16 autocast with a gradient scaler (no effect on CPU)"},
    )
    cpu_amp: Literal["off", "bfloat16", "float16"] = field(
        default="off",
        metadata={"help": "mixed precision on CPU, to test the AMP path without a GPU: bfloat16 autocast, or "
                          "float16 autocast with a gradient scaler as on CUDA (rarely faster than float32)"},
    )
    threads: int = field(default=0, metadata={"help": "torch CPU threads per process (0: torch's default)"})
    workers: int = field(default=0, metadata={"help": "data-loading worker processes (0: load in the training process)"})
    log_every: int = field(default=10, metadata={"help": "write a train line to metrics.jsonl every N steps"})
    val_every: int = field(default=250, metadata={"help": "validate every N steps (and at the last step of each invocation)"})
    checkpoint_every: int = field(
        default=250,
        metadata={"help": "write checkpoint.pt and the model file every N steps (and at the last step of each invocation)"},
    )
    snapshot_every: Optional[int] = field(
        default=None,
        metadata={"help": "also keep the model file of every N-th step as snapshots/step_<N>.safetensors (its info "
                          "says the training seconds so far), e.g. to chart accuracy against training time"},
    )
    stop_after: Optional[int] = field(
        default=None,
        metadata={"help": "end this invocation after N steps, checkpointed (continue with --resume), e.g. for job "
                          "time limits"},
    )
    resume: bool = field(
        default=False,
        metadata={"help": "continue the run in --output from its checkpoint.pt (refused if its training config differs)"},
    )
    force: bool = field(
        default=False,
        metadata={"help": "clear the run in --output (every file of it) and start over; refused for a folder "
                          "that holds no run"},
    )
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})

    def validate(self) -> None:
        """Raise :class:`InputError` naming the first bad setting, what it expects and what it got."""
        for name in ("steps", "batch_size", "log_every", "val_every", "checkpoint_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        for name in ("threads", "workers", "seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise InputError(f"{name}: expected an integer >= 0, got {value!r}")
        for name in ("stop_after", "snapshot_every"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
                raise InputError(f"{name}: expected a positive step count or None, got {value!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise InputError(f"device: expected 'auto', 'cpu' or 'cuda', got {self.device!r}")
        if self.cpu_amp not in ("off", "bfloat16", "float16"):
            raise InputError(f"cpu_amp: expected 'off', 'bfloat16' or 'float16', got {self.cpu_amp!r}")
        if self.resume and self.force:
            raise InputError("--resume and --force: expected at most one (--resume continues the run in --output, "
                             "--force clears it and starts over), got both")

    def record(self) -> dict:
        """The settings as JSON values (paths as strings), as ``train_config.json`` stores them."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = str(value) if isinstance(value, Path) else list(value) if isinstance(value, tuple) else value
        return out
