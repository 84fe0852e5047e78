"""The one field → mesh pipeline every method ends in.

A method's job ends when it hands over a :class:`MethodField`: the :class:`~recon.field.Field`,
the transform from the field's frame to the world (PIFu's field lives in a view
frame), optionally a way to colour the mesh's vertices, and its own record of how the
field was made. :func:`field_to_mesh` does the rest, the same way for ``recon
extract``, ``recon digitize`` and every later method:

    extract (dense or adaptive marching cubes) → to the world frame → post-process
    (``recon.post``) → vertex colours → mesh + one stats record

so an improvement here lifts every method at once.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field as dc_field
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from .errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

    from .extract import ExtractConfig
    from .field import Field
    from .post import PostConfig

__all__ = ["MethodField", "MeshResult", "field_to_mesh", "rigid_transform"]


@dataclass
class MethodField:
    """What a method hands the shared pipeline.

    ``to_world`` (4, 4) maps homogeneous field-frame points to the world frame
    (None: the field is in the world already); it must be affine and invertible, and a
    reflection (negative determinant) turns faces around so meshes stay
    outward-oriented. ``colors`` maps world vertices (V, 3) to RGBA uint8 (V, 4).
    ``frame`` names the output frame for the record. ``record`` is the method's own
    account (mask source, settings used, ...), merged into the stats record; ``seconds``
    times the method's own stages (e.g. ``prepare``, ``encode``); ``notes`` are
    messages for the user."""

    field: "Field"
    to_world: Optional[np.ndarray] = None
    colors: Optional[Callable[[np.ndarray], np.ndarray]] = None
    frame: str = "world"
    record: dict = dc_field(default_factory=dict)
    seconds: dict = dc_field(default_factory=dict)
    notes: list = dc_field(default_factory=list)

    def __post_init__(self) -> None:
        if self.to_world is not None:
            m = np.asarray(self.to_world, np.float64)
            if m.shape != (4, 4) or not np.all(np.isfinite(m)) or not np.allclose(m[3], (0, 0, 0, 1)):
                raise ValueError(f"to_world: expected a finite affine (4, 4) matrix with last row 0 0 0 1, got {m}")
            if abs(np.linalg.det(m[:3, :3])) < 1e-12:
                raise ValueError("to_world: expected an invertible transform (its 3x3 part is singular)")
            self.to_world = m


@dataclass
class MeshResult:
    """The pipeline's output: the mesh in the world frame and its stats record."""

    mesh: "trimesh.Trimesh"
    record: dict


def rigid_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) matrix of ``X -> R @ X + t`` for R (3, 3), t (3,)."""
    m = np.eye(4)
    m[:3, :3] = np.asarray(R, np.float64)
    m[:3, 3] = np.asarray(t, np.float64)
    return m


def _apply(matrix: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    return np.asarray(vertices, np.float64) @ matrix[:3, :3].T + matrix[:3, 3]


def field_to_mesh(source: "MethodField | Field", extract: "Optional[ExtractConfig]" = None,
                  post: "Optional[PostConfig]" = None, *, colors: bool = True) -> MeshResult:
    """Extract, move to the world, post-process and colour ``source`` (a
    :class:`MethodField`, or a bare field that lives in the world frame).

    The record: the method's own keys, then ``frame``, ``field`` (the field's
    description), ``extraction`` (:class:`recon.extract.ExtractStats`; with a target error, also
    ``target_error``: the resolutions tried, :mod:`recon.target`), ``post``
    (:class:`recon.post.PostReport`), ``notes``, ``seconds`` (the method's stages, then
    ``extract``, ``post``, ``colors`` and ``total``), ``vertices``, ``faces``,
    ``watertight``."""
    from .extract import ExtractConfig, Extractor
    from .field import Field
    from .post import PostConfig, postprocess

    if isinstance(source, Field):
        source = MethodField(source)
    elif not isinstance(source, MethodField):
        raise InputError(f"field_to_mesh: expected a MethodField or a Field, got {type(source).__name__}")
    t0 = time.perf_counter()
    extract = extract or ExtractConfig()
    target = None
    if extract.target_error_cm is not None:
        from .target import extract_to_target

        extract.validate()
        # field units to world metres: the cube root of the transform's volume scale
        scale = 1.0 if source.to_world is None else float(abs(np.linalg.det(source.to_world[:3, :3]))) ** (1 / 3)
        result, target = extract_to_target(source.field, extract, scale)
    else:
        result = Extractor(extract).extract(source.field)
    t_ext = time.perf_counter()
    mesh = result.mesh
    if source.to_world is not None and len(mesh.vertices):
        mesh.vertices = _apply(source.to_world, mesh.vertices)
        if np.linalg.det(source.to_world[:3, :3]) < 0:  # a reflection turns the faces inside out
            mesh.faces = mesh.faces[:, ::-1].copy()
    mesh, report = postprocess(mesh, post or PostConfig())
    t_post = time.perf_counter()
    if colors and source.colors is not None and len(mesh.vertices):
        mesh.visual.vertex_colors = source.colors(np.asarray(mesh.vertices))
    t_end = time.perf_counter()
    seconds = {**source.seconds, "extract": t_ext - t0, "post": t_post - t_ext, "colors": t_end - t_post}
    seconds["total"] = sum(seconds.values())
    record = {
        "frame": source.frame,
        "field": source.field.describe(),
        "extraction": result.stats.to_dict(),
        **({"target_error": target} if target is not None else {}),
        "post": report.to_dict(),
        "notes": list(source.notes) + ([target["note"]] if target and "note" in target else []) + list(report.notes),
        "seconds": seconds,
        "vertices": len(mesh.vertices),
        "faces": len(mesh.faces),
        "watertight": bool(mesh.is_watertight) if len(mesh.faces) else False,
    }
    clash = sorted(set(source.record) & set(record))
    if clash:  # a method's naming bug: its keys would be lost
        raise ValueError(f"MethodField.record: the keys {clash} are the pipeline's own ({sorted(record)})")
    return MeshResult(mesh, {**source.record, **record})
