"""Command-line flags from config dataclasses.

Each CLI verb is a dataclass with a ``main()`` method (nerfstudio's pattern); its
class docstring's first line is the verb's one-line description and each field's
``metadata["help"]`` its flag's help. A field whose type is itself a dataclass
(e.g. :class:`recon.post.PostConfig`) contributes its own fields as flat flags.

Supported field types: ``bool`` (``--flag`` / ``--no-flag``), ``int``, ``float``,
``str``, ``pathlib.Path``, ``Literal[...]`` (choices), ``Optional[X]`` and
``tuple[X, ...]`` / ``list[X]`` (several values).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

__all__ = ["add_dataclass_arguments", "dataclass_from_args", "describe"]


def describe(cls: type) -> str:
    """First line of a class docstring."""
    return (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    if get_origin(tp) is Union:
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, *, group_title: str | None = None,
                            defaults: dict | None = None) -> None:
    """Add one flag per field of the dataclass ``cls`` (recursing into dataclass fields).
    A dataclass field's defaults are those of its ``default_factory`` instance (e.g.
    digitization's own post-processing), then its ``metadata["defaults"]`` (field name →
    value) on top, e.g. a method's own batch size for the shared trainer's."""
    hints = get_type_hints(cls)
    target = parser.add_argument_group(group_title) if group_title else parser
    defaults = defaults or {}
    unknown = set(defaults) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise TypeError(f"defaults for {cls.__name__}: no fields {sorted(unknown)}")
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, optional = _unwrap_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            nested = {}
            if f.default_factory is not dataclasses.MISSING:  # the factory's values, where they differ from the class's
                made = f.default_factory()
                plain = {g.name: g.default for g in dataclasses.fields(tp) if g.default is not dataclasses.MISSING}
                nested = {name: getattr(made, name) for name, value in plain.items() if getattr(made, name) != value}
            nested.update(f.metadata.get("defaults") or {})
            add_dataclass_arguments(parser, tp, group_title=f.metadata.get("group") or describe(tp) or tp.__name__,
                                    defaults=nested)
            continue
        meta = dict(f.metadata)
        help_text = meta.get("help", "")
        names = [meta.get("flag", _flag(f.name)), *meta.get("aliases", ())]
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default = None if required else (f.default if f.default is not dataclasses.MISSING else f.default_factory())
        if f.name in defaults:
            required, default = False, defaults[f.name]
        kwargs: dict[str, Any] = {"dest": f.name, "help": help_text}
        if meta.get("positional"):
            names = [f.name]
            kwargs.pop("dest")
            kwargs["metavar"] = meta.get("metavar", f.name.upper())
        if tp is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
            kwargs["default"] = default
        else:
            origin = get_origin(tp)
            if origin in (tuple, list):
                args = [a for a in get_args(tp) if a is not Ellipsis]
                elem = args[0] if args else str
                fixed = origin is tuple and Ellipsis not in get_args(tp)
                kwargs["nargs"] = len(args) if fixed else "+"
                kwargs["type"] = _converter(elem)
            elif origin is Literal:
                kwargs["choices"] = list(get_args(tp))
                kwargs["type"] = type(get_args(tp)[0])
            else:
                kwargs["type"] = _converter(tp)
            if required and not meta.get("positional"):
                kwargs["required"] = True
            else:
                kwargs["default"] = default
            if "metavar" in meta and not meta.get("positional"):
                kwargs["metavar"] = meta["metavar"]
        if help_text and not required and default is not None and tp is not bool:
            kwargs["help"] = f"{help_text} (default: {_show(default)})"
        target.add_argument(*names, **kwargs)


def _show(value: Any) -> str:
    if isinstance(value, (tuple, list)):
        return " ".join(str(v) for v in value) if value else "none"
    return str(value)


def _converter(tp: Any):
    if tp in (int, float, str):
        return tp
    if tp is pathlib.Path:
        return pathlib.Path
    raise TypeError(f"unsupported CLI field type {tp!r}")


def dataclass_from_args(cls: type, ns: argparse.Namespace):
    """Build ``cls`` from a parsed namespace (inverse of :func:`add_dataclass_arguments`)."""
    hints = get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, _ = _unwrap_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            kwargs[f.name] = dataclass_from_args(tp, ns)
        elif hasattr(ns, f.name):
            value = getattr(ns, f.name)
            if isinstance(value, list) and get_origin(tp) is tuple:
                value = tuple(value)
            kwargs[f.name] = value
    return cls(**kwargs)

