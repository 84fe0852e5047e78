"""The trainer's own user-facing error (kept here, not in :mod:`recon.errors`, which other
parts of the toolkit share)."""

from __future__ import annotations

from recon.errors import ReconError

__all__ = ["TrainingDiverged"]


class TrainingDiverged(ReconError):
    """The loss became NaN or infinite. A :class:`ReconError`, so the CLI reports it as a
    message (exit status 2), not a traceback: it is a property of the settings (learning
    rate, mixed precision, data), not a bug."""

    def __init__(self, message: str, step: int):
        super().__init__(message)
        #: the update (1-based) whose loss was not finite
        self.step = step

    def __reduce__(self):  # picklable with its step (e.g. across worker processes)
        return type(self), (str(self), self.step)
