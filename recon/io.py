"""Mesh and file IO of recon.

Guarantees
----------
* **Formats.** :func:`read_mesh` and :func:`write_mesh` handle OBJ, PLY (binary and
  ascii) and GLB (:data:`MESH_SUFFIXES`, case-insensitive). The mesh container is
  :class:`trimesh.Trimesh`, always built and loaded with ``process=False`` so that
  vertices are never merged, dropped or reordered: vertex count, vertex order and
  face order survive a write -> read round trip in every format (for OBJ the loader
  is asked to ``maintain_order``, otherwise trimesh drops unreferenced vertices).
* **What is written.** Positions, triangles and per-vertex colours (uint8 RGBA in
  ``mesh.visual.vertex_colors``), nothing else (no normals, UVs or sidecar files, so
  every output is one file and the write can be atomic). Face colours are converted
  to vertex colours (trimesh averages them) and textures are baked to vertex colours
  (``TextureVisuals.to_color``), both to keep the vertex layout unchanged.
  A mesh without colours is written without colours and reads back without them
  (``mesh.visual.kind is None``); no colours are invented.
* **Precision.** PLY and GLB store positions as float32: float32 values round-trip
  bit-exactly (about 0.1 um at 1 m for float64 input). OBJ is text: positions are
  printed with :data:`OBJ_DIGITS` decimal places (trimesh's ``digits`` counts decimals,
  not significant digits), i.e. an absolute error <= 5e-10 m. Colours round-trip
  exactly in PLY and GLB (``COLOR_0``, normalised uint8); OBJ stores them as
  ``v x y z r g b`` floats, so RGB round-trips exactly but alpha cannot be stored
  (reads back as 255; writing non-opaque colours to OBJ warns).
* **Errors.** Bad input raises :class:`recon.errors.InputError` naming the path, what
  was expected and what was found (missing file, folder, unsupported extension,
  corrupt or truncated content, no triangle mesh inside, NaN/inf vertices, face
  indices out of range); never a raw traceback from a parser. Polygons with more
  than three corners are triangulated by trimesh's loaders, so they never come
  through as such.
* **Writes are atomic and never clobber.** Every writer (:func:`write_mesh`,
  :func:`write_json`, :func:`atomic_write`, :func:`atomic_output`) writes into a
  hidden temporary file in the target's folder and ``os.replace``-s it onto the
  target only once complete, so an interrupted write (exception, Ctrl-C) leaves no
  half-written file that looks complete, and the temporary file is removed. An
  existing target is refused with :class:`recon.errors.OutputExistsError` unless
  ``force=True`` (``--force``); a missing output folder is an error, never created
  silently. Empty meshes are refused (never a silently empty file).
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import re
import struct
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, BinaryIO, Literal, Union

import numpy as np

from recon.errors import InputError, OutputExistsError

if TYPE_CHECKING:  # trimesh costs most of a CLI start-up: imported where used
    import trimesh

__all__ = [
    "MESH_SUFFIXES",
    "OBJ_DIGITS",
    "atomic_output",
    "check_output_files",
    "check_set_record",
    "remove_stale_temporaries",
    "atomic_write",
    "check_output_path",
    "current_umask",
    "json_default",
    "to_json_values",
    "prepare_output_folder",
    "read_mesh",
    "write_json",
    "write_mesh",
]

PathLike = Union[str, "os.PathLike[str]"]

#: Mesh file extensions read and written by this module (compared case-insensitively).
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".glb")

#: Decimal places of OBJ coordinates (trimesh's ``digits``): absolute error <= 5e-10.
OBJ_DIGITS = 9

_FORMAT_NAMES = {".obj": "Wavefront OBJ", ".ply": "PLY", ".glb": "binary glTF (GLB)"}

# What trimesh's parsers raise on corrupt or truncated content (found by fuzzing
# PLY/GLB/OBJ files): ValueError (also json/unicode errors), KeyError, IndexError;
# the rest are there because numpy/struct raise them on malformed buffers.
_PARSE_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    KeyError,
    IndexError,
    TypeError,
    AttributeError,
    struct.error,
    EOFError,
    OverflowError,
)


def _expected_suffixes(suffixes: Sequence[str]) -> str:
    return ", ".join(suffixes)


def _suffix_of(path: pathlib.Path) -> str:
    return path.suffix.lower()


# --------------------------------------------------------------------------------------
# Atomic output
# --------------------------------------------------------------------------------------


def check_output_path(
    path: PathLike,
    *,
    force: bool = False,
    suffixes: Sequence[str] | None = MESH_SUFFIXES,
) -> pathlib.Path:
    """Check that ``path`` can be written, before any heavy work starts.

    Raises :class:`InputError` for an extension not in ``suffixes`` (``None``: any),
    a path that is a directory, or a parent folder that is missing, not a folder or
    not writable; :class:`OutputExistsError` if the file exists and not ``force``.
    Returns ``path`` as a :class:`pathlib.Path`.
    """
    target = pathlib.Path(path)
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if _suffix_of(target) not in allowed:
            raise InputError(
                f"output path {target}: unsupported file extension "
                f"'{target.suffix or '(none)'}'; expected one of {_expected_suffixes(allowed)}"
            )
    if target.is_dir():
        raise InputError(f"output path {target} is a directory; expected a file path")
    if target.exists() and not force:
        raise OutputExistsError(
            f"output file {target} already exists; pass --force (force=True) to overwrite it"
        )
    parent = target.parent
    if not parent.exists():
        # Creating folders silently hides typos in paths: make the user do it.
        raise InputError(
            f"cannot write {target}: its folder {parent} does not exist "
            "(recon does not create folders; create it first)"
        )
    if not parent.is_dir():
        raise InputError(f"cannot write {target}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write {target}: folder {parent} is not writable")
    return target


def check_output_files(folder: PathLike, names: Sequence[str], *, force: bool = False) -> list[pathlib.Path]:
    """``folder/name`` for each of ``names``, checked as :func:`check_output_path` checks
    a file (an existing one is refused unless ``force``), without creating ``folder``
    (its parent must exist): a run rejected after this leaves nothing behind. Create the
    folder with :func:`prepare_output_folder` when the first output is written."""
    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"output folder {folder} exists and is not a folder")
    if not folder.exists():
        if not folder.parent.is_dir():
            raise InputError(f"output folder {folder}: its parent {folder.parent} does not exist")
        if not os.access(folder.parent, os.W_OK | os.X_OK):
            raise InputError(f"output folder {folder}: its parent {folder.parent} is not writable")
        return [folder / n for n in names]
    return [check_output_path(folder / n, force=force, suffixes=(pathlib.Path(n).suffix,)) for n in names]


def prepare_output_folder(path: PathLike) -> pathlib.Path:
    """The output folder of a long, resumable job: created if missing (its parent must
    exist, so a typo in a path is an error, not a new tree), and checked writable."""
    folder = pathlib.Path(path)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"output folder {folder} exists and is not a folder")
    if not folder.parent.is_dir():
        raise InputError(f"output folder {folder}: its parent {folder.parent} does not exist")
    folder.mkdir(exist_ok=True)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"output folder {folder} is not writable")
    return folder


#: Names :func:`atomic_output` gives its temporary files (``.<name>.<8 random>.tmp<suffix>``).
_TEMPORARY_NAME = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")


def check_set_record(folder: PathLike, name: str, wanted: dict, what: str, remedy: str) -> None:
    """Refuse to resume a generated set in ``folder`` whose record ``folder/name`` (JSON,
    the settings that decide the set's content) differs from ``wanted``: one folder must
    never mix two sets. A folder without the record (new, or from before records) passes;
    the caller writes ``wanted`` there once it starts. ``what`` names the set ("scan
    folder"), ``remedy`` says what to do instead (e.g. "pass --force to redo every scan")."""
    path = pathlib.Path(folder) / name
    if not path.is_file():
        return
    try:
        found = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(found, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable record of the {what}'s settings ({exc}); {remedy}") from None
    wanted = to_json_values(wanted)
    differ = [f"{k} {found[k]!r} (this run: {wanted[k]!r})" for k in wanted if k in found and found[k] != wanted[k]]
    if differ:
        raise InputError(f"{what} {pathlib.Path(folder)}: made with {', '.join(differ)}; expected the same settings "
                         f"to resume ({remedy})")


def remove_stale_temporaries(folder: PathLike) -> list[pathlib.Path]:
    """Remove the temporary files an interrupted :func:`atomic_output` left in ``folder``
    (a process killed mid-write cannot clean up after itself). Only names of that exact
    pattern are touched; returns what was removed."""
    folder = pathlib.Path(folder)
    removed = []
    if folder.is_dir():
        for path in folder.iterdir():
            if _TEMPORARY_NAME.match(path.name) and path.is_file():
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
                    removed.append(path)
    return removed


def current_umask() -> int:
    """The process umask, read without changing it where possible (thread-safe)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)  # fallback: set and restore (not thread-safe, but brief)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_output(
    path: PathLike,
    *,
    force: bool = False,
    suffixes: Sequence[str] | None = None,
) -> Iterator[pathlib.Path]:
    """Context manager yielding a temporary path to write; on success it becomes ``path``.

    The temporary file lives in the target's folder (so ``os.replace`` is an atomic
    rename on the same file system), is hidden and ends in ``.tmp<suffix>`` (so tools
    that infer the format from the extension still work). If the body raises anything,
    KeyboardInterrupt included, the temporary file is removed and ``path`` is untouched.
    """
    target = check_output_path(path, force=force, suffixes=suffixes)
    try:
        with tempfile.NamedTemporaryFile(
            dir=target.parent,
            prefix=f".{target.name[:64]}.",
            suffix=".tmp" + target.suffix,
            delete=False,
        ) as handle:
            tmp = pathlib.Path(handle.name)
    except OSError as exc:
        raise InputError(
            f"cannot write {target}: cannot create a file in {target.parent} ({exc})"
        ) from exc
    done = False
    try:
        yield tmp
        # Flush to disk before the rename so that a crash cannot leave a complete-
        # looking but empty target behind.
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        # NamedTemporaryFile creates 0600 files; give the usual mode of a new file.
        os.chmod(tmp, 0o666 & ~current_umask())
        if not force and target.exists():  # appeared while we were writing
            raise OutputExistsError(
                f"output file {target} already exists; pass --force (force=True) to overwrite it"
            )
        os.replace(tmp, target)
        done = True
    finally:
        if not done:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


def atomic_write(
    path: PathLike,
    writer_fn: Callable[[BinaryIO], object],
    *,
    force: bool = False,
    suffixes: Sequence[str] | None = None,
) -> pathlib.Path:
    """Write ``path`` atomically: ``writer_fn(binary_file)`` fills a temporary file.

    See :func:`atomic_output` for the guarantees. Returns the target path.
    """
    with atomic_output(path, force=force, suffixes=suffixes) as tmp:
        with open(tmp, "wb") as handle:
            writer_fn(handle)
    return pathlib.Path(path)


# --------------------------------------------------------------------------------------
# JSON
# --------------------------------------------------------------------------------------


def json_default(value: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy values and paths as JSON."""
    # numpy scalars/arrays and paths show up in metrics and metadata everywhere.
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def to_json_values(value: Any) -> Any:
    """``value`` as plain JSON values, recursively: numpy scalars and arrays as Python
    numbers and lists, tuples as lists, paths as strings, keys as strings, and the
    non-finite floats JSON lacks as None."""
    if isinstance(value, dict):
        return {str(k): to_json_values(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_values(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_json_values(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def write_json(
    obj: Any,
    path: PathLike,
    *,
    force: bool = False,
    sort_keys: bool = False,
) -> pathlib.Path:
    """Write ``obj`` as JSON (indent 2, UTF-8, trailing newline) atomically to ``path``.

    numpy scalars/arrays and paths are converted. NaN/inf are refused (they are not
    valid JSON) with :class:`InputError`, as is anything else not serialisable;
    nothing is written then. The extension must be ``.json``.
    """
    check_output_path(path, force=force, suffixes=(".json",))
    try:
        text = json.dumps(
            obj, indent=2, sort_keys=sort_keys, allow_nan=False, default=json_default
        )
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"cannot write {path} as JSON: {exc} (expected JSON-serialisable values; "
            "NaN/inf are not valid JSON)"
        ) from exc
    data = (text + "\n").encode("utf-8")
    return atomic_write(path, lambda handle: handle.write(data), force=force, suffixes=(".json",))


# --------------------------------------------------------------------------------------
# Meshes: reading
# --------------------------------------------------------------------------------------


def _check_obj_is_text(source: pathlib.Path) -> None:
    # trimesh's OBJ parser reads binary garbage as "no vertices"; a NUL byte never
    # occurs in a text file, so it tells "corrupt" apart from "empty".
    try:
        with open(source, "rb") as handle:
            head = handle.read(1 << 16)
    except OSError as exc:
        raise InputError(f"cannot read mesh file {source}: {exc.strerror or exc}") from exc
    offset = head.find(b"\x00")
    if offset >= 0:
        raise InputError(
            f"{source} is not a readable Wavefront OBJ file: expected text, "
            f"found binary data (a NUL byte at offset {offset})"
        )


def _describe_geometries(geometries: Sequence[Any]) -> str:
    import trimesh

    if not geometries:
        return "nothing (an empty file or scene)"
    parts = []
    for geometry in geometries:
        if isinstance(geometry, trimesh.PointCloud):
            parts.append(f"a point cloud of {len(geometry.vertices)} points")
        elif isinstance(geometry, trimesh.Trimesh):
            parts.append(f"a mesh with {len(geometry.vertices)} vertices and no faces")
        else:
            parts.append(f"a {type(geometry).__name__}")
    return ", ".join(parts)


def _as_single_mesh(loaded: Any, source: pathlib.Path) -> trimesh.Trimesh:
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return loaded
    if isinstance(loaded, trimesh.Scene):
        try:
            # dump() applies the scene graph's transforms (GLB nodes, OBJ groups).
            geometries = loaded.dump()
        except _PARSE_ERRORS as exc:
            raise InputError(
                f"{source}: cannot flatten its scene ({type(exc).__name__}: {exc})"
            ) from exc
        meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if len(meshes) == 1:
            return meshes[0]
        if meshes:
            # Several meshes (GLB nodes, OBJ material groups): one mesh, in order.
            return trimesh.util.concatenate(meshes)
        raise InputError(
            f"{source} holds no triangle mesh: expected triangles, found "
            f"{_describe_geometries(geometries)}"
        )
    raise InputError(
        f"{source} holds no triangle mesh: expected triangles, found "
        f"{_describe_geometries([loaded])}"
    )


def _validate_mesh(mesh: trimesh.Trimesh, what: str) -> None:
    """Raise InputError unless ``mesh`` has finite vertices and in-range triangles."""
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    if len(vertices) == 0 or len(faces) == 0:
        raise InputError(
            f"{what}: expected a triangle mesh, found {len(vertices)} vertices and "
            f"{len(faces)} faces"
        )
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"{what}: expected (N, 3) vertices, found shape {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(
            f"{what}: expected triangles ((F, 3) faces), found faces of shape {faces.shape}"
        )
    if faces.dtype.kind not in "iu":
        raise InputError(f"{what}: expected integer face indices, found {faces.dtype}")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise InputError(
            f"{what}: expected finite vertex coordinates, found NaN/inf in "
            f"{int(bad.sum())} of {len(vertices)} vertices (first at index {int(np.argmax(bad))})"
        )
    low, high = int(faces.min()), int(faces.max())
    if low < 0 or high >= len(vertices):
        raise InputError(
            f"{what}: face indices must lie in [0, {len(vertices) - 1}], "
            f"found indices from {low} to {high}"
        )


def read_mesh(path: PathLike) -> trimesh.Trimesh:
    """Read a triangle mesh from an OBJ, PLY or GLB file, with ``process=False``.

    A scene (GLB, multi-group OBJ) is flattened into one mesh with its transforms
    applied. Vertex colours, if any, are in ``mesh.visual.vertex_colors``.
    Raises :class:`InputError` for every kind of bad input (see the module docstring).
    """
    import trimesh

    source = pathlib.Path(path)
    if not source.exists():
        raise InputError(f"mesh file {source} does not exist")
    if source.is_dir():
        raise InputError(
            f"mesh path {source} is a directory; expected a mesh file "
            f"({_expected_suffixes(MESH_SUFFIXES)})"
        )
    suffix = _suffix_of(source)
    if suffix not in MESH_SUFFIXES:
        raise InputError(
            f"mesh file {source}: unsupported file extension '{source.suffix or '(none)'}'; "
            f"expected one of {_expected_suffixes(MESH_SUFFIXES)}"
        )
    options: dict[str, Any] = {}
    if suffix == ".obj":
        _check_obj_is_text(source)
        # Without it trimesh's OBJ loader drops unreferenced vertices (renumbering).
        options["maintain_order"] = True
    try:
        loaded = trimesh.load(str(source), file_type=suffix[1:], process=False, **options)
    except OSError as exc:
        raise InputError(f"cannot read mesh file {source}: {exc.strerror or exc}") from exc
    except _PARSE_ERRORS as exc:
        raise InputError(
            f"{source} is not a readable {_FORMAT_NAMES[suffix]} file (corrupt or truncated): "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    mesh = _as_single_mesh(loaded, source)
    _validate_mesh(mesh, f"{source} holds no usable triangle mesh")
    return mesh


# --------------------------------------------------------------------------------------
# Meshes: writing
# --------------------------------------------------------------------------------------


def _vertex_colours(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """Per-vertex uint8 RGBA colours of ``mesh``, or None if it has no colours."""
    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind is None:
        # Reading vertex_colors here would return trimesh's default grey: don't invent.
        return None
    if kind == "texture":
        visual = visual.to_color()
    colours = np.asarray(visual.vertex_colors, dtype=np.uint8)
    if colours.shape != (len(mesh.vertices), 4):
        raise InputError(
            f"mesh colours: expected ({len(mesh.vertices)}, 4) RGBA vertex colours, "
            f"found shape {colours.shape}"
        )
    return colours


def _export_mesh(
    mesh: trimesh.Trimesh,
    file_type: str,
    handle: BinaryIO,
    *,
    ply_encoding: str = "binary",
) -> None:
    """Serialise ``mesh`` (positions, faces, vertex colours only) into ``handle``."""
    import trimesh

    if file_type == "ply":
        data = trimesh.exchange.ply.export_ply(
            mesh, encoding=ply_encoding, vertex_normal=False, include_attributes=False
        )
    elif file_type == "obj":
        text = trimesh.exchange.obj.export_obj(
            mesh,
            include_normals=False,
            include_color=True,
            include_texture=False,
            write_texture=False,
            digits=OBJ_DIGITS,
        )
        data = text.encode("utf-8")
    elif file_type == "glb":
        data = trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh), include_normals=False)
    else:  # pragma: no cover - suffixes are checked before
        raise InputError(f"unsupported mesh format {file_type!r}")
    handle.write(data)


def write_mesh(
    mesh: trimesh.Trimesh,
    path: PathLike,
    *,
    force: bool = False,
    ply_encoding: Literal["binary", "ascii"] = "binary",
) -> pathlib.Path:
    """Write ``mesh`` atomically to ``path``; the format comes from the extension.

    ``.obj``, ``.ply`` (binary unless ``ply_encoding="ascii"``) or ``.glb``.
    Refuses (before writing anything) an unsupported extension, an existing file
    unless ``force``, a missing folder, an empty mesh, NaN/inf vertices and faces
    out of range. Returns the written path.
    """
    import trimesh

    target = check_output_path(path, force=force)
    if ply_encoding not in ("binary", "ascii"):
        raise InputError(f"ply_encoding: expected 'binary' or 'ascii', found {ply_encoding!r}")
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(
            f"cannot write {target}: expected a trimesh.Trimesh, found {type(mesh).__name__}"
        )
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise InputError(
            f"refusing to write {target}: expected a triangle mesh, found "
            f"{len(mesh.vertices)} vertices and {len(mesh.faces)} faces "
            "(recon never writes a silently empty file)"
        )
    _validate_mesh(mesh, f"refusing to write {target}")
    colours = _vertex_colours(mesh)
    file_type = _suffix_of(target)[1:]
    if file_type == "obj" and colours is not None and (colours[:, 3] != 255).any():
        warnings.warn(
            f"{target}: OBJ stores vertex colours as RGB only; their alpha channel is dropped",
            UserWarning,
            stacklevel=2,
        )
    # A clean copy holding only what we promise to write (no cached normals, UVs or
    # attributes that exporters would pick up), never processed.
    export = trimesh.Trimesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        vertex_colors=colours,
        process=False,
        validate=False,
    )
    return atomic_write(
        target,
        lambda handle: _export_mesh(export, file_type, handle, ply_encoding=ply_encoding),
        force=force,
        suffixes=MESH_SUFFIXES,
    )
