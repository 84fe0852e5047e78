"""Error types of the toolkit.

Every error a user can cause is raised *before* heavy work starts, with a message
that names the input, what was expected and what was found. All of them derive
from :class:`ReconError`, which is also a :class:`ValueError`, so callers that
only know the standard library can still catch them.
"""

from __future__ import annotations


class ReconError(ValueError):
    """Base class of all user-facing errors raised by recon."""


class InputError(ReconError):
    """A user-supplied value, array or file is not what was expected."""


class FieldError(ReconError):
    """A field cannot be extracted: NaN/inf values, no surface in the bounds, a level
    outside the value range."""


class ResourceError(ReconError):
    """A request would need more memory (or other resources) than this machine has."""


class OutputExistsError(ReconError, FileExistsError):
    """An output file exists and overwriting it was not asked for (``force``/``--force``)."""


class MissingDependencyError(ReconError, ImportError):
    """An optional dependency is needed for this operation but not installed.

    Raised late, at the point of use, so that importing recon never fails because an
    optional package is missing (trimesh's approach)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a resumable job; the message says what was kept and how to go on
    (the CLI prints it instead of its generic note)."""


def require(module: str, purpose: str):
    """Import ``module`` or raise :class:`MissingDependencyError` naming ``purpose``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - exercised only without the package
        raise MissingDependencyError(
            f"{purpose} needs the Python package '{module}', which could not be imported "
            f"({exc}). Install recon's dependencies with `make setup` (or `pip install -e .`)."
        ) from exc
