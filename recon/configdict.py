"""Config dataclasses from JSON records (model files, run configs), checked by type.

A model file's config is user input: a hand-edited or crafted record must be refused
with a message naming the file and the key, never crash a constructor later (``"abc"``
where an int belongs) or be accepted silently (an unknown ``projection``). Supported
field types are those of :mod:`recon.cliargs`: ``bool``, ``int``, ``float``, ``str``,
``Literal[...]``, ``Optional[X]``, ``tuple[X, ...]`` and nested dataclasses.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from .errors import InputError

__all__ = ["dataclass_from_dict", "check_model_fits_file"]


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _value(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin is Union:
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None and type(None) in get_args(tp):
            return None
        if len(args) == 1:
            return _value(args[0], value, where)
    if dataclasses.is_dataclass(tp):
        return dataclass_from_dict(tp, value, where)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices or type(value) is bool:
            raise InputError(f"{where}: expected one of {list(choices)}, got {_describe(value)}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{where}: expected a list, got {_describe(value)}")
        args = get_args(tp)
        if origin is tuple and args and Ellipsis not in args:
            if len(value) != len(args):
                raise InputError(f"{where}: expected {len(args)} values, got {len(value)}")
            items = [_value(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value))]
        else:
            elem = args[0] if args else Any
            items = [_value(elem, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true or false, got {_describe(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where}: expected an integer, got {_describe(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {_describe(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {_describe(value)}")
        return value
    return value  # Any and types the records do not use


def dataclass_from_dict(cls: type, data: Any, where: str) -> Any:
    """``cls(**data)`` with every key present, no unknown key and each value of its
    field's type (ints are accepted for floats, lists for tuples). Raises
    :class:`InputError` naming ``where`` and the key, e.g. ``checkpoint m.safetensors:
    config.encoder.channels: expected an integer, got 'abc'``. Value ranges are the
    dataclass's own ``validate()``."""
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    missing = sorted(n for n in fields if n not in data)
    if unknown or missing:
        raise InputError(
            f"{where}: does not match this version of the code (unknown keys {unknown}, missing keys {missing})"
        )
    hints = get_type_hints(cls)
    return cls(**{name: _value(hints[name], data[name], f"{where}.{name}") for name in fields})


def check_model_fits_file(build, file_bytes: int, where: str) -> int:
    """Refuse a config whose model holds more weights than its file can: ``build()`` runs
    on PyTorch's meta device (no memory is allocated), and a model file must hold every
    parameter and buffer, so a config that describes more bytes than the file has (a
    crafted ``channels: 1e6`` asks for terabytes) is an error before any allocation.
    Returns the model's bytes."""
    import torch

    try:
        with torch.device("meta"):
            model = build()
    except (ValueError, TypeError, RuntimeError) as exc:
        raise InputError(f"{where}: does not describe a model this version can build ({exc})") from None
    need = sum(math.prod(t.shape) * t.element_size() for t in [*model.parameters(), *model.buffers()])
    if need > file_bytes:
        raise InputError(f"{where}: describes a model of {need:,} bytes of weights, more than the file's "
                         f"{file_bytes:,} bytes (expected the config the weights were trained with)")
    return need
