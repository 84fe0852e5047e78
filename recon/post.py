"""Mesh post-processing applied after marching cubes.

A marching-cubes mesh of a person usually needs a little cleanup before export:
degenerate triangles, floating specks of noise, small holes where the field was
thin, staircase artefacts, far more triangles than the shape needs, and an
orientation that depends on the sign convention of the field. This module holds
one function per step and :func:`postprocess`, which runs the enabled steps in a
fixed, sensible order::

    remove_duplicates -> remove_small_components -> close_holes
      -> smooth -> decimate -> reorient -> compute_normals

Conventions
-----------
* Meshes are ``trimesh.Trimesh`` built with ``process=False`` (trimesh would
  otherwise merge and reorder vertices behind our back). Vertices ``(V, 3)``
  float64 metres, faces ``(F, 3)`` int64 indices into the vertices.
* Every step has the signature ``step(mesh, ...) -> (mesh, StepReport)``, never
  modifies its input and returns a new mesh (or the input itself when it had
  nothing to do).
* Per-vertex colours (``mesh.visual.vertex_colors``, ``(V, 4)`` uint8 RGBA) are
  carried through every step. Steps that remove vertices keep the colours of the
  surviving vertices; no step interpolates colours (which the report says where it
  matters). Face colours and textures are not carried: the report notes it.
* Most steps are pymeshlab (MeshLab/VCG) filters, which are robust and fast on
  meshes of a few million faces. Connected components, hole counting and the
  final orientation sign use numpy/scipy directly, because those need a per-face
  labelling that the MeshLab filters do not expose; HC smoothing too, because
  MeshLab's HC filter shrinks (see :func:`smooth`).
* Parameters are validated up front and rejected with
  :class:`recon.errors.InputError` naming the parameter, the expected range and the
  value found. An empty mesh is returned unchanged with a note.
"""

import dataclasses
import json
import time
from typing import TYPE_CHECKING, Any, Literal, Optional, get_args

import numpy as np

from recon.checks import check_bool, check_int, check_interval
from recon.errors import InputError, require
from recon.io import to_json_values
from recon.meshquery import MeshQuery, face_components
from recon.meshquery import edge_keys as _edge_keys

if TYPE_CHECKING:  # pragma: no cover - for type checkers only
    import trimesh

__all__ = [
    "SMOOTHING_METHODS",
    "PostConfig",
    "StepReport",
    "PostReport",
    "remove_duplicates",
    "remove_small_components",
    "close_holes",
    "smooth",
    "decimate",
    "reorient",
    "compute_normals",
    "postprocess",
    "digitize_post",
    "SPECK_AREA_FRACTION",
]

SmoothingMethod = Literal["none", "taubin", "hc"]
SMOOTHING_METHODS: tuple[str, ...] = get_args(SmoothingMethod)

# Nesting analysis in `reorient` evaluates winding numbers of one point per
# component against the faces of each enclosing candidate; above this many
# point-face evaluations it is skipped (every closed component is then oriented
# outward on its own), so that a mesh with thousands of specks stays fast.
_MAX_NESTING_WORK = 20_000_000


# --------------------------------------------------------------------------- #
# Parameter validation (shared by PostConfig and the step functions)
# --------------------------------------------------------------------------- #


def _flag(name: str) -> str:
    return f"{name} (--{name.replace('_', '-')})"


def _check_smoothing(
    method: Any, iterations: Any, lam: Any, mu: Any, alpha: Any = 0.1, beta: Any = 0.5
) -> None:
    if not isinstance(method, str) or method not in SMOOTHING_METHODS:
        raise InputError(f"{_flag('smooth')} must be one of {', '.join(SMOOTHING_METHODS)}; got {method!r}")
    check_int(_flag("smooth_iterations"), iterations, 1)
    check_interval(_flag("taubin_lambda"), lam, 0.0, 1.0, lo_open=True, hi_open=True)
    check_interval(_flag("taubin_mu"), mu, -1.0, 0.0, lo_open=True, hi_open=True)
    # Taubin's condition for a low-pass filter that does not shrink: 0 < lambda < -mu.
    if not -mu > lam:
        raise InputError(
            f"{_flag('taubin_mu')} must be more negative than -taubin_lambda "
            f"(Taubin smoothing needs 0 < lambda < -mu, else it shrinks); got lambda={lam!r}, mu={mu!r}"
        )
    # alpha = 1 or beta = 0 would undo the smoothing entirely.
    check_interval(_flag("hc_alpha"), alpha, 0.0, 1.0, lo_open=False, hi_open=True)
    check_interval(_flag("hc_beta"), beta, 0.0, 1.0, lo_open=True, hi_open=False)


# --------------------------------------------------------------------------- #
# Configuration and reports
# --------------------------------------------------------------------------- #


def _opt(default: Any, help: str) -> Any:
    return dataclasses.field(default=default, metadata={"help": help})


@dataclasses.dataclass
class PostConfig:
    """What :func:`postprocess` does. Defaults suit a marching-cubes mesh of a person.

    Every field carries its command-line help in ``metadata["help"]``; the CLI
    derives a flag from each (``keep_largest`` -> ``--keep-largest``).
    """

    remove_duplicates: bool = _opt(
        True,
        "Merge coincident vertices and remove duplicate faces, zero-area faces and "
        "unreferenced vertices (a no-op on a clean marching-cubes mesh).",
    )
    min_component_faces: Optional[int] = _opt(
        None, "Remove connected components with fewer than this many faces (unset: off)."
    )
    min_component_area_fraction: Optional[float] = _opt(
        None,
        "Remove connected components whose area is below this fraction of the total "
        "surface area, in (0, 1) (unset: off).",
    )
    keep_largest: bool = _opt(False, "Keep only the connected component with the largest surface area.")
    close_holes_max_edges: Optional[int] = _opt(
        None, "Close holes whose boundary has at most this many edges, >= 3 (unset: off)."
    )
    smooth: SmoothingMethod = _opt(
        "none",
        "Volume-preserving smoothing: 'none', 'taubin' (lambda/mu low-pass) or 'hc' "
        "(HC Laplacian).",
    )
    smooth_iterations: int = _opt(10, "Smoothing iterations (Taubin lambda+mu steps or HC passes), >= 1.")
    taubin_lambda: float = _opt(0.5, "Taubin smoothing lambda (shrinking step), in (0, 1).")
    taubin_mu: float = _opt(-0.53, "Taubin smoothing mu (inflating step), in (-1, 0) with mu < -lambda.")
    hc_alpha: float = _opt(
        0.1, "HC smoothing alpha: pull towards the original positions, in [0, 1) (higher = less smoothing)."
    )
    hc_beta: float = _opt(
        0.5, "HC smoothing beta: weight of a vertex's own correction vs its neighbours', in (0, 1]."
    )
    decimate_faces: Optional[int] = _opt(
        None,
        "Decimate to this many faces by quadric edge collapse, keeping topology, "
        "boundaries and face orientation, >= 4 (unset: off).",
    )
    reorient: bool = _opt(
        True,
        "Orient faces coherently and outward (positive signed volume for closed "
        "components; enclosed cavities face inward).",
    )

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> "PostConfig":
        """Raise :class:`InputError` naming the first bad field; return ``self``."""
        check_bool(_flag("remove_duplicates"), self.remove_duplicates)
        check_int(_flag("min_component_faces"), self.min_component_faces, 1, optional=True)
        check_interval(_flag("min_component_area_fraction"), self.min_component_area_fraction, 0.0, 1.0,
                       lo_open=True, hi_open=True, optional=True)
        check_bool(_flag("keep_largest"), self.keep_largest)
        check_int(_flag("close_holes_max_edges"), self.close_holes_max_edges, 3, optional=True)
        _check_smoothing(
            self.smooth, self.smooth_iterations, self.taubin_lambda, self.taubin_mu, self.hc_alpha, self.hc_beta
        )
        check_int(_flag("decimate_faces"), self.decimate_faces, 4, optional=True)
        check_bool(_flag("reorient"), self.reorient)
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class StepReport:
    """What one step did. ``details`` holds step-specific numbers (JSON-friendly);
    ``notes`` holds human sentences (skipped work, colours not carried, ...)."""

    name: str
    vertices_before: int
    vertices_after: int
    faces_before: int
    faces_after: int
    seconds: float
    details: dict[str, Any] = dataclasses.field(default_factory=dict)
    notes: list[str] = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return to_json_values(dataclasses.asdict(self))

    def summary(self) -> str:
        line = (
            f"{self.name}: {self.vertices_before:,} V / {self.faces_before:,} F -> "
            f"{self.vertices_after:,} V / {self.faces_after:,} F ({self.seconds:.2f} s)"
        )
        brief = _BRIEF.get(self.name)
        if brief is not None:
            try:
                line += f"; {brief(self.details)}"
            except (KeyError, TypeError, ValueError):
                pass  # a no-op step (empty mesh, nothing to do) lacks the numbers
        return line + "".join(f"\n    note: {n}" for n in self.notes)


def _pct(x: Optional[float]) -> str:
    return "n/a" if x is None else f"{100.0 * x:+.2f}%"


# One short phrase per step for StepReport.summary(), from its details.
_BRIEF: dict[str, Any] = {
    "remove_duplicates": lambda d: (
        f"merged {d['duplicate_vertices_merged']} vertices, removed {d['degenerate_faces_removed']} "
        f"degenerate and {d['duplicate_faces_removed']} duplicate faces"
    ),
    "remove_small_components": lambda d: (
        f"removed {d['components_removed']} of {d['components_before']} components ({d['faces_removed']:,} faces)"
    ),
    "close_holes": lambda d: f"closed {d['holes_closed']} of {d['holes_before']} holes",
    "smooth": lambda d: f"{d['method']} x{d['iterations']}, volume {_pct(d['volume_rel_change'])}",
    "decimate": lambda d: f"target {d['target_faces']:,} faces, volume {_pct(d['volume_rel_change'])}",
    "reorient": lambda d: (
        f"flipped {d['faces_flipped']:,} faces, volume {d['volume_before']:.4g} -> {d['volume_after']:.4g}"
    ),
}


@dataclasses.dataclass
class PostReport:
    """The reports of all steps :func:`postprocess` ran, in order."""

    steps: list[StepReport] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)
    config: Optional[dict[str, Any]] = None

    @property
    def seconds(self) -> float:
        return float(sum(s.seconds for s in self.steps))

    def step(self, name: str) -> Optional[StepReport]:
        """The report of the step called ``name``, or None if it did not run."""
        return next((s for s in self.steps if s.name == name), None)

    def to_dict(self) -> dict[str, Any]:
        return to_json_values(
            {
                "seconds": self.seconds,
                "notes": list(self.notes),
                "config": self.config,
                "steps": [s.to_dict() for s in self.steps],
            }
        )

    def to_json(self, **kwargs: Any) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    def summary(self) -> str:
        if not self.steps:
            head = "post-processing: nothing done"
        else:
            a, b = self.steps[0], self.steps[-1]
            head = (
                f"post-processing: {a.vertices_before:,} V / {a.faces_before:,} F -> "
                f"{b.vertices_after:,} V / {b.faces_after:,} F in {self.seconds:.2f} s"
            )
        lines = [head] + [f"  {s.summary()}" for s in self.steps] + [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# --------------------------------------------------------------------------- #
# Mesh helpers
# --------------------------------------------------------------------------- #


def _trimesh():
    return require("trimesh", "mesh post-processing")


def _pymeshlab():
    return require("pymeshlab", "mesh post-processing")


def _check_mesh(mesh: Any, step: str) -> None:
    tm = _trimesh()
    if not isinstance(mesh, tm.Trimesh):
        raise InputError(f"{step}: mesh must be a trimesh.Trimesh; got {type(mesh).__name__}")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if len(v) and not np.isfinite(v).all():
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise InputError(f"{step}: mesh vertices must be finite; found {bad} vertices with NaN/inf")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise InputError(
            f"{step}: mesh faces must index vertices 0..{len(v) - 1}; found indices "
            f"{int(f.min())}..{int(f.max())}"
        )


def _is_empty(mesh: "trimesh.Trimesh") -> bool:
    return len(mesh.faces) == 0 or len(mesh.vertices) == 0


def _vertex_colors(mesh: "trimesh.Trimesh") -> Optional[np.ndarray]:
    """``(V, 4)`` uint8 RGBA if the mesh has per-vertex colours, else None.

    trimesh makes up a default grey for ``visual.vertex_colors`` when there are
    none; ``visual.kind`` tells real colours from that default."""
    visual = getattr(mesh, "visual", None)
    if visual is None or getattr(visual, "kind", None) != "vertex":
        return None
    colors = np.asarray(visual.vertex_colors)
    if colors.shape != (len(mesh.vertices), 4):
        return None
    return colors.astype(np.uint8)


def _visual_notes(mesh: "trimesh.Trimesh") -> list[str]:
    kind = getattr(getattr(mesh, "visual", None), "kind", None)
    if kind in (None, "vertex"):
        return []
    return [f"the input's {kind} colours/texture are not carried by post-processing (only vertex colours are)"]


def _make_mesh(
    vertices: np.ndarray, faces: np.ndarray, colors: Optional[np.ndarray], like: "trimesh.Trimesh"
) -> "trimesh.Trimesh":
    tm = _trimesh()
    out = tm.Trimesh(
        vertices=np.asarray(vertices, dtype=np.float64),
        faces=np.asarray(faces, dtype=np.int64).reshape(-1, 3),
        vertex_colors=colors,
        process=False,
    )
    out.metadata.update(getattr(like, "metadata", {}) or {})
    return out


def _to_meshset(mesh: "trimesh.Trimesh"):
    """A pymeshlab MeshSet holding ``mesh`` (and its vertex colours, as float RGBA)."""
    pml = _pymeshlab()
    kwargs = {}
    colors = _vertex_colors(mesh)
    if colors is not None:
        kwargs["v_color_matrix"] = colors.astype(np.float64) / 255.0
    ms = pml.MeshSet()
    ms.add_mesh(
        pml.Mesh(
            vertex_matrix=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            face_matrix=np.ascontiguousarray(mesh.faces, dtype=np.int32),
            **kwargs,
        )
    )
    return ms, colors is not None


def _from_meshset(ms, with_colors: bool, like: "trimesh.Trimesh") -> "trimesh.Trimesh":
    # pymeshlab compacts deleted elements on export, keeping the order of survivors.
    m = ms.current_mesh()
    colors = None
    if with_colors:
        colors = np.clip(np.rint(m.vertex_color_matrix() * 255.0), 0, 255).astype(np.uint8)
    return _make_mesh(m.vertex_matrix(), m.face_matrix(), colors, like)


def _face_components(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Edge-connected components of the faces: ``(count, labels (F,))``
    (:func:`recon.meshquery.face_components`: non-manifold edges link their faces too)."""
    return face_components(faces, n_vertices, by="edge")


def _boundary_loops(faces: np.ndarray, n_vertices: int) -> int:
    """Number of boundary loops (holes): connected sets of edges used by one face."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(faces) == 0:
        return 0
    keys = _edge_keys(faces, n_vertices)
    uniq, counts = np.unique(keys, return_counts=True)
    boundary = uniq[counts == 1]
    if len(boundary) == 0:
        return 0
    n = np.int64(max(n_vertices, 1))
    a, b = boundary // n, boundary % n
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    return int(len(np.unique(labels[np.concatenate([a, b])])))


def _is_watertight(mesh: "trimesh.Trimesh") -> bool:
    # Every edge shared by exactly two faces (same rule as trimesh.is_watertight,
    # without trimesh's winding requirement, which `reorient` reports separately).
    if _is_empty(mesh):
        return False
    _, counts = np.unique(_edge_keys(np.asarray(mesh.faces), len(mesh.vertices)), return_counts=True)
    return bool((counts == 2).all())


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of the triangles ``faces`` (exact for closed surfaces)."""
    if len(faces) == 0:
        return 0.0
    # Relative to the centroid: the same result for a closed surface, far less
    # cancellation error for a mesh far from the origin.
    v = vertices - vertices[np.unique(faces)].mean(axis=0)
    t = v[faces]
    return float(np.einsum("ij,ij->", t[:, 0], np.cross(t[:, 1], t[:, 2])) / 6.0)


def _rel_change(before: float, after: float) -> Optional[float]:
    return None if before == 0 else (after - before) / abs(before)


class _Timer:
    """Collects the common fields of a StepReport."""

    def __init__(self, name: str, mesh: "trimesh.Trimesh"):
        self.name = name
        self.v0, self.f0 = len(mesh.vertices), len(mesh.faces)
        self.t0 = time.perf_counter()
        self.details: dict[str, Any] = {}
        self.notes: list[str] = []

    def done(self, out: "trimesh.Trimesh") -> tuple["trimesh.Trimesh", StepReport]:
        report = StepReport(
            name=self.name,
            vertices_before=self.v0,
            vertices_after=len(out.vertices),
            faces_before=self.f0,
            faces_after=len(out.faces),
            seconds=time.perf_counter() - self.t0,
            details=to_json_values(self.details),
            notes=self.notes,
        )
        return out, report


def _empty_noop(timer: _Timer, mesh: "trimesh.Trimesh") -> tuple["trimesh.Trimesh", StepReport]:
    timer.notes.append("empty mesh: nothing to do, returned unchanged")
    return timer.done(mesh)


# --------------------------------------------------------------------------- #
# Steps
# --------------------------------------------------------------------------- #


def remove_duplicates(mesh: "trimesh.Trimesh") -> tuple["trimesh.Trimesh", StepReport]:
    """Merge coincident vertices; remove zero-area, duplicate faces and unreferenced vertices.

    Order matters: vertices are merged first, so that a sliver between two
    coincident vertices becomes a face with a repeated index, whose removal keeps
    the surface closed. Degenerate faces are those with a repeated vertex index or
    exactly zero area; duplicate faces are the same vertex triple in any order or
    orientation. Colours: a merged vertex keeps the colour of one of the vertices
    it replaces. A watertight mesh is never made non-watertight: if the clean-up
    would open or pinch it, the mesh is returned as it was, with a note. Details:
    ``duplicate_vertices_merged``, ``degenerate_faces_removed``,
    ``duplicate_faces_removed``, ``unreferenced_vertices_removed``, ``reverted``.
    """
    _check_mesh(mesh, "remove_duplicates")
    timer = _Timer("remove_duplicates", mesh)
    if _is_empty(mesh):
        return _empty_noop(timer, mesh)
    ms, with_colors = _to_meshset(mesh)

    def counts() -> tuple[int, int]:
        m = ms.current_mesh()
        return m.vertex_number(), m.face_number()

    # (filter, key for the vertices it removes, key for the faces it removes). Merging
    # vertices also deletes the faces it makes degenerate (repeated index), so both
    # deltas are counted for every filter.
    filters = [
        ("meshing_remove_duplicate_vertices", "duplicate_vertices_merged", "degenerate_faces_removed"),
        ("meshing_remove_null_faces", "unreferenced_vertices_removed", "degenerate_faces_removed"),
        ("meshing_remove_duplicate_faces", "unreferenced_vertices_removed", "duplicate_faces_removed"),
        ("meshing_remove_unreferenced_vertices", "unreferenced_vertices_removed", "degenerate_faces_removed"),
    ]
    for key in ("duplicate_vertices_merged", "degenerate_faces_removed", "duplicate_faces_removed",
                "unreferenced_vertices_removed"):
        timer.details[key] = 0
    for filt, v_key, f_key in filters:
        v0, f0 = counts()
        ms.apply_filter(filt)
        v1, f1 = counts()
        timer.details[v_key] += v0 - v1
        timer.details[f_key] += f0 - f1
    out = _from_meshset(ms, with_colors, mesh)
    timer.details["watertight_before"] = _is_watertight(mesh)
    timer.details["watertight_after"] = _is_watertight(out)
    timer.details["reverted"] = False
    if timer.details["watertight_before"] and not timer.details["watertight_after"]:
        # On a closed surface nothing here is a duplicate: coincident vertices are
        # distinct vertices that float rounding put at one point (marching cubes near
        # a grid point), and merging them, or dropping a zero-area face between them,
        # pinches or opens the surface. Keep the closed one.
        merged, removed = timer.details["duplicate_vertices_merged"], timer.details["degenerate_faces_removed"]
        timer.notes.append(
            f"kept the surface as it was: merging {merged} coincident vertices and removing {removed} zero-area "
            f"faces would have opened the closed surface"
        )
        for key in ("duplicate_vertices_merged", "degenerate_faces_removed", "duplicate_faces_removed",
                    "unreferenced_vertices_removed"):
            timer.details[key] = 0
        timer.details["watertight_after"], timer.details["reverted"] = True, True
        out = mesh.copy()
    return timer.done(out)


def _submesh(mesh: "trimesh.Trimesh", face_mask: np.ndarray) -> "trimesh.Trimesh":
    """The faces where ``face_mask`` is True and only the vertices they use (order kept)."""
    faces = np.asarray(mesh.faces)[face_mask]
    used = np.zeros(len(mesh.vertices), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    colors = _vertex_colors(mesh)
    return _make_mesh(
        np.asarray(mesh.vertices)[used],
        remap[faces],
        None if colors is None else colors[used],
        mesh,
    )


def remove_small_components(
    mesh: "trimesh.Trimesh",
    min_faces: Optional[int] = None,
    min_area_fraction: Optional[float] = None,
    keep_largest: bool = False,
) -> tuple["trimesh.Trimesh", StepReport]:
    """Remove edge-connected components that are small by any of the given criteria.

    ``min_faces``: fewer faces than this; ``min_area_fraction``: area below this
    fraction of the total area, in (0, 1); ``keep_largest``: all but the component
    with the largest area. The largest component is always kept, so the result is
    never empty (a note says when a criterion would have removed it).
    Unreferenced vertices are dropped; the others keep their order and colours.
    Details: ``components_before/after``, ``components_removed``, ``faces_removed``,
    ``area_removed_fraction``.
    """
    check_int(_flag("min_component_faces"), min_faces, 1, optional=True)
    check_interval(_flag("min_component_area_fraction"), min_area_fraction, 0.0, 1.0, lo_open=True,
                   hi_open=True, optional=True)
    check_bool(_flag("keep_largest"), keep_largest)
    _check_mesh(mesh, "remove_small_components")
    timer = _Timer("remove_small_components", mesh)
    timer.details.update(min_faces=min_faces, min_area_fraction=min_area_fraction, keep_largest=keep_largest)
    if _is_empty(mesh):
        return _empty_noop(timer, mesh)
    faces = np.asarray(mesh.faces)
    count, labels = _face_components(faces, len(mesh.vertices))
    face_counts = np.bincount(labels, minlength=count)
    areas = np.bincount(labels, weights=np.asarray(mesh.area_faces), minlength=count)
    total = float(areas.sum())
    largest = int(np.argmax(areas))

    remove = np.zeros(count, dtype=bool)
    if min_faces is not None:
        remove |= face_counts < min_faces
    if min_area_fraction is not None:
        remove |= areas < min_area_fraction * total
    if keep_largest:
        remove |= np.arange(count) != largest
    if not (min_faces is not None or min_area_fraction is not None or keep_largest):
        timer.notes.append("no criterion given: nothing removed")
    if remove[largest]:
        remove[largest] = False
        timer.notes.append("every component matched the removal criteria; the largest was kept")

    timer.details.update(
        components_before=count,
        components_after=int(count - remove.sum()),
        components_removed=int(remove.sum()),
        faces_removed=int(face_counts[remove].sum()),
        area_removed_fraction=float(areas[remove].sum() / total) if total > 0 else 0.0,
    )
    out = mesh if not remove.any() else _submesh(mesh, ~remove[labels])
    return timer.done(out)


def close_holes(mesh: "trimesh.Trimesh", max_edges: int = 30) -> tuple["trimesh.Trimesh", StepReport]:
    """Close holes whose boundary has at most ``max_edges`` edges (MeshLab's hole filler).

    Fills are triangulated without new vertices (so colours are kept) and without
    self-intersections. The filter needs an edge-manifold mesh; on a non-manifold
    one the step is skipped with a note. Details: ``holes_before/after`` (boundary
    loops), ``holes_closed``, ``faces_added``.
    """
    check_int(_flag("close_holes_max_edges"), max_edges, 3)
    _check_mesh(mesh, "close_holes")
    timer = _Timer("close_holes", mesh)
    timer.details["max_edges"] = max_edges
    if _is_empty(mesh):
        return _empty_noop(timer, mesh)
    faces = np.asarray(mesh.faces)
    holes_before = _boundary_loops(faces, len(mesh.vertices))
    timer.details["holes_before"] = holes_before
    if holes_before == 0:
        timer.details.update(holes_after=0, holes_closed=0, faces_added=0)
        return timer.done(mesh)
    pml = _pymeshlab()
    ms, with_colors = _to_meshset(mesh)
    try:
        result = ms.meshing_close_holes(
            maxholesize=int(max_edges),
            selected=False,
            newfaceselected=False,
            selfintersection=True,  # reject fills that would cut through the surface
            refinehole=False,  # no new vertices: colours stay exact
        )
    except pml.PyMeshLabException as exc:
        # MeshLab refuses non-manifold meshes; the rest of the pipeline still works.
        timer.notes.append(f"holes not closed: {str(exc).strip().splitlines()[-1]}")
        timer.details.update(holes_after=holes_before, holes_closed=0, faces_added=0)
        return timer.done(mesh)
    out = _from_meshset(ms, with_colors, mesh)
    holes_after = _boundary_loops(np.asarray(out.faces), len(out.vertices))
    timer.details.update(
        holes_after=holes_after,
        holes_closed=int((result or {}).get("closed_holes", holes_before - holes_after)),
        faces_added=len(out.faces) - len(faces),
    )
    if holes_after:
        timer.notes.append(f"{holes_after} hole(s) left open (larger than {max_edges} edges or not fillable)")
    return timer.done(out)


def _umbrella_operator(faces: np.ndarray, n_vertices: int):
    """Uniform Laplacian averaging operator ``(V, V)`` (CSR): row i averages i's
    neighbours over unique edges; a vertex without neighbours maps to itself."""
    from scipy.sparse import coo_matrix, diags

    keys = np.unique(_edge_keys(faces, n_vertices))
    n = np.int64(max(n_vertices, 1))
    a, b = keys // n, keys % n
    adj = coo_matrix(
        (np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(n_vertices, n_vertices)
    ).tocsr()
    degree = np.asarray(adj.sum(axis=1)).ravel()
    isolated = degree == 0
    return (diags(1.0 / np.where(isolated, 1.0, degree)) @ adj + diags(isolated.astype(float))).tocsr()


def _hc_laplacian(vertices: np.ndarray, faces: np.ndarray, iterations: int, alpha: float, beta: float) -> np.ndarray:
    """Vollmer, Mencl & Müller's HC ("Humphrey's Classes") Laplacian smoothing.

    Each pass: ``p = L q`` (umbrella step), ``b = p - (alpha o + (1-alpha) q)``,
    ``p -= beta b + (1-beta) L b``: the Laplacian step, then each vertex pushed back
    by a blend of its own and its neighbours' displacement, which cancels the
    low-frequency shrinkage. ``o`` are the input positions (kept for all passes)."""
    lap = _umbrella_operator(faces, len(vertices))
    original = np.asarray(vertices, dtype=np.float64)
    p = original.copy()
    for _ in range(int(iterations)):
        q = p
        p = lap @ q
        b = p - (alpha * original + (1.0 - alpha) * q)
        p = p - (beta * b + (1.0 - beta) * (lap @ b))
    return p


def smooth(
    mesh: "trimesh.Trimesh",
    method: str = "taubin",
    iterations: int = 10,
    taubin_lambda: float = 0.5,
    taubin_mu: float = -0.53,
    hc_alpha: float = 0.1,
    hc_beta: float = 0.5,
) -> tuple["trimesh.Trimesh", StepReport]:
    """Volume-preserving smoothing of the vertex positions (connectivity unchanged).

    ``method``: ``"taubin"`` (Taubin's lambda|mu low-pass filter, MeshLab's filter,
    ``iterations`` lambda+mu steps) or ``"hc"`` (Vollmer's HC Laplacian with
    ``hc_alpha``/``hc_beta``, ``iterations`` passes, numpy/scipy); ``"none"``
    returns the mesh unchanged. Plain Laplacian smoothing is not offered because
    it shrinks thin parts (fingers, ears). Vertex colours and order are kept.
    Details: ``volume_before/after`` and ``volume_rel_change`` (meaningful for
    closed meshes, flagged by ``watertight``), ``max_displacement``.

    Why HC is not MeshLab's ``apply_coord_hc_laplacian_smoothing``: that filter
    takes no parameters, forgets the original positions between passes and adds
    the neighbours' correction instead of subtracting it, so it shrinks about as
    fast as a plain Laplacian (-0.85 % volume per pass on a unit icosphere of
    2,562 vertices, against < 0.01 % for 10 passes here).
    """
    _check_smoothing(method, iterations, taubin_lambda, taubin_mu, hc_alpha, hc_beta)
    _check_mesh(mesh, "smooth")
    timer = _Timer("smooth", mesh)
    timer.details.update(method=method, iterations=iterations)
    if method == "taubin":
        timer.details.update(taubin_lambda=taubin_lambda, taubin_mu=taubin_mu)
    elif method == "hc":
        timer.details.update(hc_alpha=hc_alpha, hc_beta=hc_beta)
    if _is_empty(mesh):
        return _empty_noop(timer, mesh)
    if method == "none":
        timer.notes.append("smoothing method 'none': nothing to do")
        return timer.done(mesh)
    faces = np.asarray(mesh.faces)
    if method == "taubin":
        ms, with_colors = _to_meshset(mesh)
        ms.apply_coord_taubin_smoothing(
            lambda_=float(taubin_lambda), mu=float(taubin_mu), stepsmoothnum=int(iterations), selected=False
        )
        out = _from_meshset(ms, with_colors, mesh)
    else:
        smoothed = _hc_laplacian(np.asarray(mesh.vertices), faces, iterations, float(hc_alpha), float(hc_beta))
        out = _make_mesh(smoothed, faces, _vertex_colors(mesh), mesh)
    vol0 = _signed_volume(np.asarray(mesh.vertices), faces)
    vol1 = _signed_volume(np.asarray(out.vertices), faces)
    timer.details.update(
        volume_before=vol0,
        volume_after=vol1,
        volume_rel_change=_rel_change(vol0, vol1),
        watertight=_is_watertight(mesh),
        max_displacement=float(np.linalg.norm(out.vertices - mesh.vertices, axis=1).max()),
    )
    return timer.done(out)


def decimate(mesh: "trimesh.Trimesh", target_faces: int) -> tuple["trimesh.Trimesh", StepReport]:
    """Reduce to about ``target_faces`` faces by quadric edge collapse (Garland–Heckbert).

    Collapses that would change the topology (genus, closedness), move a boundary
    or flip a face normal are refused, so a watertight mesh stays watertight and
    coherently oriented. When the target cannot be reached without breaking those
    rules the result has somewhat more faces (noted). A target >= the current face
    count is a no-op with a note. Colours: each surviving vertex keeps its own
    colour (colours are not interpolated along collapsed edges); vertices are
    moved to the quadric optimum. Details: ``target_faces``, ``volume_rel_change``,
    ``watertight_before/after``.
    """
    check_int(_flag("decimate_faces"), target_faces, 4)
    _check_mesh(mesh, "decimate")
    timer = _Timer("decimate", mesh)
    timer.details["target_faces"] = int(target_faces)
    if _is_empty(mesh):
        return _empty_noop(timer, mesh)
    if target_faces >= len(mesh.faces):
        timer.notes.append(
            f"target of {target_faces:,} faces >= the mesh's {len(mesh.faces):,} faces: nothing to do"
        )
        return timer.done(mesh)
    ms, with_colors = _to_meshset(mesh)
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(target_faces),
        targetperc=0.0,  # 0: use targetfacenum
        qualitythr=0.3,  # penalise collapses that create needle triangles
        preserveboundary=True,
        boundaryweight=1.0,
        preservenormal=True,  # refuse collapses that flip a face
        preservetopology=True,  # refuse collapses that change genus or open the surface
        optimalplacement=True,
        planarquadric=False,
        qualityweight=False,
        autoclean=True,  # drop unreferenced vertices and null faces afterwards
        selected=False,
    )
    out = _from_meshset(ms, with_colors, mesh)
    faces0 = np.asarray(mesh.faces)
    vol0 = _signed_volume(np.asarray(mesh.vertices), faces0)
    vol1 = _signed_volume(np.asarray(out.vertices), np.asarray(out.faces))
    timer.details.update(
        volume_rel_change=_rel_change(vol0, vol1),
        watertight_before=_is_watertight(mesh),
        watertight_after=_is_watertight(out),
    )
    if len(out.faces) > 1.05 * target_faces:
        timer.notes.append(
            f"stopped at {len(out.faces):,} faces (target {target_faces:,}): further collapses "
            "would have changed topology, boundaries or face orientation"
        )
    if with_colors:
        timer.notes.append("vertex colours kept on surviving vertices, not interpolated")
    return timer.done(out)


def _component_query(vertices: np.ndarray, faces: np.ndarray) -> MeshQuery:
    """The query object of one component, on its own vertices (O(its faces), not O(V))."""
    used, local = np.unique(faces, return_inverse=True)
    return MeshQuery(vertices[used], local.reshape(faces.shape), name="component")


def _nesting_depth(
    vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, count: int, closed: np.ndarray
) -> Optional[np.ndarray]:
    """For each component, how many *closed* other components enclose it (None if too costly)."""
    depth = np.zeros(count, dtype=np.int64)
    closed_ids = np.flatnonzero(closed)
    if count < 2 or len(closed_ids) == 0:
        return depth
    tri = vertices[faces]  # (F, 3, 3)
    lo = np.full((count, 3), np.inf)
    hi = np.full((count, 3), -np.inf)
    np.minimum.at(lo, labels, tri.min(axis=1))
    np.maximum.at(hi, labels, tri.max(axis=1))
    # One query point per component: a vertex of its first face. Components do not
    # intersect (a marching-cubes surface never does), so one point decides.
    first_face = np.full(count, -1)
    first_face[labels[::-1]] = np.arange(len(faces))[::-1]
    query = tri[first_face, 0]  # (count, 3)
    face_counts = np.bincount(labels, minlength=count)
    candidates = []
    work = 0
    for d in closed_ids:
        inside_box = np.all((query > lo[d]) & (query < hi[d]), axis=1)
        inside_box[d] = False
        idx = np.flatnonzero(inside_box)
        if len(idx):
            candidates.append((d, idx))
            work += len(idx) * int(face_counts[d])
    if work > _MAX_NESTING_WORK:
        return None
    for d, idx in candidates:
        w = _component_query(vertices, faces[labels == d]).winding_number(query[idx])
        depth[idx[np.abs(w) > 0.5]] += 1
    return depth


def reorient(mesh: "trimesh.Trimesh") -> tuple["trimesh.Trimesh", StepReport]:
    """Orient faces coherently per component, then outward.

    Coherence comes from MeshLab's orientation filter (trimesh's ``fix_winding`` on
    non-manifold meshes, which MeshLab refuses). Then each component is flipped as a
    whole where needed so that its signed volume is positive, except components
    enclosed by an odd number of other closed components (cavities, inner shells),
    which face inward, so that the total signed volume is the enclosed volume. For
    an open component the signed volume about its centroid is used as a heuristic
    (noted). Vertices and their colours are unchanged; only face winding changes.
    Details: ``faces_flipped``, ``components_flipped``, ``volume_before/after``,
    ``winding_consistent``, ``watertight``.
    """
    _check_mesh(mesh, "reorient")
    timer = _Timer("reorient", mesh)
    if _is_empty(mesh):
        return _empty_noop(timer, mesh)
    pml = _pymeshlab()
    tm = _trimesh()
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces0 = np.asarray(mesh.faces, dtype=np.int64)
    ms, _ = _to_meshset(mesh)
    try:
        ms.meshing_re_orient_faces_coherently()
        faces = ms.current_mesh().face_matrix().astype(np.int64)
        # The filter only swaps indices within faces; check, since we rely on it.
        if faces.shape != faces0.shape or not np.array_equal(np.sort(faces, 1), np.sort(faces0, 1)):
            raise RuntimeError("meshing_re_orient_faces_coherently changed the faces")  # pragma: no cover
        timer.details["method"] = "pymeshlab"
    except pml.PyMeshLabException as exc:
        fixed = tm.Trimesh(vertices=vertices, faces=faces0.copy(), process=False)
        tm.repair.fix_winding(fixed)
        faces = np.asarray(fixed.faces, dtype=np.int64)
        timer.details["method"] = "trimesh.fix_winding"
        timer.notes.append(
            f"MeshLab could not orient ({str(exc).strip().splitlines()[-1]}); used trimesh.repair.fix_winding"
        )

    count, labels = _face_components(faces, len(vertices))
    # Closed component: every one of its edges is shared by exactly two faces.
    keys = _edge_keys(faces, len(vertices))
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    open_edges = np.bincount(np.repeat(labels, 3), weights=(counts[inverse] != 2), minlength=count)
    closed = open_edges == 0
    depth = _nesting_depth(vertices, faces, labels, count, closed)
    if depth is None:
        timer.notes.append("too many components to test nesting: every component oriented outward")
        depth = np.zeros(count, dtype=np.int64)
    want_sign = np.where(depth % 2 == 0, 1.0, -1.0)

    flip_component = _component_volumes(vertices, faces, labels, count) * want_sign < 0
    flip = flip_component[labels]
    faces[flip] = faces[flip][:, ::-1]
    if not closed.all():
        timer.notes.append(
            f"{int((~closed).sum())} open component(s): outward side guessed from the signed volume"
        )

    out = _make_mesh(vertices, faces, _vertex_colors(mesh), mesh)
    # A face is flipped if its cyclic order differs from the input's (faces kept in order).
    timer.details.update(
        faces_flipped=int((~_same_cyclic_order(faces0, faces)).sum()),
        components=count,
        components_flipped=int(flip_component.sum()),
        closed_components=int(closed.sum()),
        volume_before=_signed_volume(vertices, faces0),
        volume_after=_signed_volume(vertices, faces),
        winding_consistent=bool(out.is_winding_consistent),
        watertight=_is_watertight(out),
    )
    return timer.done(out)


def _component_volumes(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, count: int) -> np.ndarray:
    """Signed volume ``(count,)`` of each component, about the component's centroid
    (exact for closed components; for open ones the centroid makes it a usable guess)."""
    tri = vertices[faces]  # (F, 3, 3)
    face_counts = np.maximum(np.bincount(labels, minlength=count), 1)
    centroid = np.stack(
        [np.bincount(labels, weights=tri[:, :, k].mean(axis=1), minlength=count) for k in range(3)], axis=1
    ) / face_counts[:, None]
    t = tri - centroid[labels][:, None, :]
    triple = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])) / 6.0
    return np.bincount(labels, weights=triple, minlength=count)


def _same_cyclic_order(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row: do faces ``a`` and ``b`` (same vertex triples) have the same winding?"""
    return (b == a).all(1) | (b == np.roll(a, 1, axis=1)).all(1) | (b == np.roll(a, 2, axis=1)).all(1)


def compute_normals(mesh: "trimesh.Trimesh") -> tuple["trimesh.Trimesh", StepReport]:
    """Recompute vertex normals ``(V, 3)`` from the faces (trimesh's angle-weighted normals).

    The normals are stored in the returned mesh, so exporters write them. Run last:
    any change of vertices or faces makes trimesh drop them."""
    _check_mesh(mesh, "compute_normals")
    timer = _Timer("compute_normals", mesh)
    if _is_empty(mesh):
        return _empty_noop(timer, mesh)
    out = _make_mesh(np.array(mesh.vertices), np.array(mesh.faces), _vertex_colors(mesh), mesh)
    normals = np.asarray(out.vertex_normals)  # computed from the current faces
    out.vertex_normals = normals
    timer.details["unreferenced_vertices"] = int(len(out.vertices) - len(np.unique(out.faces)))
    return timer.done(out)


# --------------------------------------------------------------------------- #
# Pipeline
# --------------------------------------------------------------------------- #


def postprocess(
    mesh: "trimesh.Trimesh", config: Optional[PostConfig] = None
) -> tuple["trimesh.Trimesh", PostReport]:
    """Run the steps enabled in ``config`` (defaults: :class:`PostConfig`) in order.

    Order and why: clean duplicates first (later steps need valid connectivity);
    drop specks before closing holes (no effort on them); close holes before
    smoothing (the fills get smoothed with the rest); smooth before decimating (the
    quadric error then follows the smooth surface, not the staircase); reorient
    last (fills and collapses may leave local inconsistencies); then normals.
    The input is not modified. An empty mesh is returned unchanged with a note.
    """
    if config is None:
        config = PostConfig()
    if not isinstance(config, PostConfig):
        raise InputError(f"postprocess: config must be a PostConfig; got {type(config).__name__}")
    config.validate()  # fields may have been changed after construction
    _check_mesh(mesh, "postprocess")
    report = PostReport(config=config.to_dict())
    if _is_empty(mesh):
        report.notes.append(
            f"empty mesh ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces): returned unchanged"
        )
        return mesh, report
    report.notes.extend(_visual_notes(mesh))

    def run(result: tuple["trimesh.Trimesh", StepReport]) -> "trimesh.Trimesh":
        out, step_report = result
        report.steps.append(step_report)
        return out

    if config.remove_duplicates:
        mesh = run(remove_duplicates(mesh))
    if config.min_component_faces is not None or config.min_component_area_fraction is not None or config.keep_largest:
        mesh = run(
            remove_small_components(
                mesh,
                min_faces=config.min_component_faces,
                min_area_fraction=config.min_component_area_fraction,
                keep_largest=config.keep_largest,
            )
        )
    if config.close_holes_max_edges is not None:
        mesh = run(close_holes(mesh, config.close_holes_max_edges))
    if config.smooth != "none":
        mesh = run(
            smooth(
                mesh,
                config.smooth,
                config.smooth_iterations,
                config.taubin_lambda,
                config.taubin_mu,
                config.hc_alpha,
                config.hc_beta,
            )
        )
    if config.decimate_faces is not None:
        mesh = run(decimate(mesh, config.decimate_faces))
    if config.reorient:
        mesh = run(reorient(mesh))
    mesh = run(compute_normals(mesh))
    return mesh, report


#: Digitization drops connected components below this share of the mesh's area: specks.
#: Measured on 40 held-out views (docs/PIFU.md, "Specks"): every component it drops is
#: under 7.3 cm across and 268 faces; every limb-sized one (15 cm across and more, 1 %
#: of the area and more) stays, as a detached hand or forearm should.
SPECK_AREA_FRACTION = 0.001


def digitize_post() -> PostConfig:
    """Single-image digitization's default post-processing (``recon digitize``, ``recon
    bench digitize``, a method's ``digitize``): specks dropped
    (:data:`SPECK_AREA_FRACTION`), every larger part kept."""
    return PostConfig(min_component_area_fraction=SPECK_AREA_FRACTION)
