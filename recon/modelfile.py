"""Model files that load without executing code: safetensors weights plus JSON records.

Every network the toolkit ships or trains (a method's model, a normal net, the person
segmenter) is one ``.safetensors`` file: the tensors, and string metadata holding a
``format`` tag and JSON records (the config the network is rebuilt from, ``info``).
Nothing is pickled, so a model file from anywhere is safe to open. This module owns
the file: writing it atomically with ordinary permissions, opening it with errors that
name the file and what was expected, and loading weights strictly; what the records
mean belongs to whoever wrote them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

from .errors import InputError

__all__ = ["write_model_file", "read_model_file", "load_weights", "ModelFile"]


def write_model_file(path: Path, model, fmt: str, records: dict[str, Any]) -> Path:
    """Write ``model``'s state dict (a module, or a dict of tensors) to ``path`` with
    metadata ``format = fmt`` and each record JSON-encoded, atomically (a temporary file
    renamed into place)."""
    from safetensors.torch import save_file

    from .io import current_umask, json_default

    path = Path(path)
    state = model if isinstance(model, dict) else model.state_dict()
    state = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    meta = {"format": fmt, **{k: json.dumps(v, default=json_default) for k, v in records.items()}}
    tmp = path.with_name(f".{path.name}.tmp")
    save_file(state, str(tmp), metadata=meta)
    os.chmod(tmp, 0o666 & ~current_umask())  # safetensors writes 0600; a model file is an ordinary file
    tmp.replace(path)
    return path


class ModelFile:
    """An opened model file: its ``records`` (decoded JSON) and its tensors, read lazily."""

    def __init__(self, path: Path, handle, records: dict[str, Any], what: str) -> None:
        self.path, self._handle, self.records, self.what = path, handle, records, what

    @property
    def where(self) -> str:
        return f"{self.what} {self.path}"

    def state(self) -> dict:
        return {k: self._handle.get_tensor(k) for k in self._handle.keys()}

    def config(self, cls: type, key: str = "config"):
        """Record ``key`` as the dataclass ``cls`` (unknown, missing or mistyped keys
        refused), validated: errors name the file and the record."""
        from .configdict import dataclass_from_dict

        cfg = dataclass_from_dict(cls, self.records[key], f"{self.where}: {key}")
        try:
            cfg.validate()
        except InputError as e:
            raise InputError(f"{self.where}: {key}: {e}") from None
        return cfg


def read_model_file(path: Path, fmt: str, required: tuple[str, ...], *, what: str = "checkpoint",
                    expected: str = "") -> ModelFile:
    """Open ``path`` and decode its records; refuses a missing or unreadable file, another
    format and a missing or non-JSON record, each by name (``what`` names the kind of
    file in messages, ``expected`` says how one is made). Optional records are decoded
    when present."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    hint = f"; expected {expected}" if expected else ""
    if not path.is_file():
        raise InputError(f"{what} {path}: no such file{hint}")
    try:
        handle = safe_open(str(path), framework="pt", device="cpu")
    except (SafetensorError, OSError, ValueError) as e:
        raise InputError(f"{what} {path}: not a readable safetensors model file ({e}){hint}") from None
    meta = handle.metadata() or {}
    if meta.get("format") != fmt:
        raise InputError(f"{what} {path}: expected format {fmt!r} in its metadata, found {meta.get('format')!r} "
                         "(a file of another kind or of another version of recon)")
    records = {}
    for key, text in meta.items():
        if key == "format":
            continue
        try:
            records[key] = json.loads(text)
        except json.JSONDecodeError as e:
            if key in required:
                raise InputError(f"{what} {path}: its metadata record {key!r} is not JSON ({e})") from None
            records[key] = text  # a foreign annotation: kept as written
    missing = [k for k in required if k not in records]
    if missing:
        raise InputError(f"{what} {path}: its metadata lacks the record(s) {missing} (expected {list(required)})")
    return ModelFile(path, handle, records, what)


def load_weights(build: Callable[[], Any], file: ModelFile, device="cpu"):
    """Build the network (``build()``), check the file is not far larger than it (a
    config that does not describe these weights), load the weights strictly (every
    tensor present, none extra, each of its shape) and return it in eval mode on
    ``device``. Errors name the file and the first mismatching tensors."""
    from .configdict import check_model_fits_file

    check_model_fits_file(build, file.path.stat().st_size, f"{file.where}: config")
    model = build()
    state = file.state()
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(state) & set(expected) if state[k].shape != expected[k].shape)
    if missing or unexpected or wrong:
        raise InputError(
            f"{file.where}: its weights do not fit the network its config describes in this version of the code "
            f"({len(missing)} missing, e.g. {missing[:3]}; {len(unexpected)} unexpected, e.g. {unexpected[:3]}; "
            f"{len(wrong)} of another shape, e.g. {wrong[:3]})")
    model.load_state_dict(state)
    return model.to(device).eval()
