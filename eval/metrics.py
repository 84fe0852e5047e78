"""One method-independent evaluator of reconstructed meshes against ground truth.

Every definition is written out in ``docs/METRICS.md``; in short (all distances
unsquared, computed in metres, reported in cm; ``pred`` is the reconstruction):

* ``p2s_cm``: mean distance from area-weighted samples on ``pred`` to the GT
  *surface* (exact point-to-triangle, open3d), PIFuHD's direction.
  ``p2s_gt_to_pred_cm``: the reverse direction, which ICON/ECON call "P2S".
* ``chamfer_cm``: the mean of the two one-sided means.
* ``fscore_<t>cm``: harmonic mean of precision (pred samples within ``t`` of GT) and
  recall (GT samples within ``t`` of pred), from the same distances.
* ``iou``: volumetric IoU, stratified Monte Carlo (uniform points in the padded union
  box plus uniform points in a band of cells around both surfaces), inside by
  libigl's fast winding number.
* ``normal`` (legacy, PIFuHD/ICON-comparable), ``normal_angle_deg`` and
  ``silhouette_iou`` from normal maps of both meshes in 4 orthographic views
  (:mod:`recon.render`).

Use :func:`evaluate_meshes` (in memory), :func:`evaluate_files` (two mesh files,
optional JSON record and heatmaps) or :func:`evaluate_folders` (two folders matched
by file stem; Markdown, CSV and JSON tables). Bad input raises
:class:`recon.errors.InputError` before heavy work, except an *empty prediction*,
which is scored with the documented worst-case values and a warning.
"""

from __future__ import annotations

import csv
import dataclasses
import io as _stdio
import math
import os
import pathlib
import struct
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Literal, Optional, Sequence, Union

import numpy as np
import trimesh

from recon.errors import InputError, require
from recon.io import MESH_SUFFIXES, atomic_output, check_output_path, read_mesh, write_json
from recon.meshquery import MeshQuery

__all__ = [
    "DEFINITION_VERSION",
    "DEFINITIONS",
    "EvalConfig",
    "MetricsResult",
    "evaluate_meshes",
    "evaluate_files",
    "evaluate_folders",
    "folder_table",
    "match_folders",
    "sample_surface",
    "point_to_surface_distance",
    "fscore",
    "volume_iou",
    "normal_metrics",
    "align_prediction",
    "summary",
    "empty_distance_cap_m",
]

#: Changes whenever a definition changes (numbers with different versions are not comparable).
DEFINITION_VERSION = "recon-metrics/1"

#: The definition's minimum number of surface samples per mesh.
MIN_SAMPLES = 10_000

#: Largest accepted ratio of the two meshes' sizes (largest bounding-box extent).
MAX_SIZE_RATIO = 10.0

#: Faces with an area below this (m², i.e. (0.1 um)²) or a repeated vertex index are dropped.
DEGENERATE_AREA_M2 = 1e-14

#: The IoU band grid: cells of (largest extent of the padded box) / IOU_GRID.
IOU_GRID = 64

#: Foreground-only angular error when the two silhouettes never overlap (the worst).
NO_OVERLAP_ANGLE_DEG = 180.0

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}

# Random streams of one seed: every quantity has its own, so changing one count does
# not change the samples of another.
_STREAM_PRED, _STREAM_GT, _STREAM_IOU, _STREAM_ALIGN = 1, 2, 3, 4

Units = Literal["m", "cm", "mm"]
Align = Literal["none", "icp", "icp_scale"]
MeshLike = Union[trimesh.Trimesh, tuple]

DEFINITIONS: dict[str, str] = {
    "p2s_cm": "mean unsquared point-to-triangle distance from area-weighted samples on the "
    "prediction to the GT surface, cm (PIFuHD's P2S direction)",
    "p2s_gt_to_pred_cm": "mean unsquared point-to-triangle distance from area-weighted samples on "
    "the GT to the predicted surface, cm (the direction ICON/ECON call P2S)",
    "chamfer_cm": "mean of p2s_cm and p2s_gt_to_pred_cm, cm",
    "fscore": "F-score at threshold t: 2PR/(P+R), P = fraction of prediction samples with distance "
    "to GT < t, R = fraction of GT samples with distance to prediction < t",
    "iou": "volumetric IoU, stratified Monte Carlo: uniform points in the padded union box plus "
    "uniform points in a band of grid cells around both surfaces; inside = fast winding number > 0.5",
    "normal": "legacy normal error (PIFuHD/ICON): mean over views (those where either mesh covers a pixel; "
    "NaN when none does) and all pixels of ||n_pred - n_gt||^2, "
    "camera-frame smooth vertex normals (x right, y up, z towards the viewer), background n = (1,1,1) "
    "(white when shown as (n+1)/2); 4 orthographic views about +Y",
    "normal_angle_deg": "mean angle between predicted and GT normals over pixels covered by both "
    "silhouettes, pooled over the views, degrees",
    "silhouette_iou": "IoU of the two silhouettes, pixels pooled over the views (NaN when both are empty)",
}


# --------------------------------------------------------------------------------------
# Configuration and result
# --------------------------------------------------------------------------------------


@dataclass
class EvalConfig:
    """Evaluate a reconstructed mesh against a ground-truth mesh."""

    samples: int = field(
        default=100_000,
        metadata={"help": f"area-weighted surface samples per mesh (each direction), >= {MIN_SAMPLES}"},
    )
    seed: int = field(default=0, metadata={"help": "random seed of all samples (fixed: results are reproducible)"})
    fscore_cm: tuple[float, ...] = field(
        default=(0.5, 1.0, 2.0), metadata={"help": "F-score thresholds in cm", "metavar": "CM"}
    )
    iou: bool = field(default=True, metadata={"help": "compute the volumetric IoU"})
    iou_uniform: int = field(
        default=100_000, metadata={"help": "IoU: uniform points in the padded union box"}
    )
    iou_near: int = field(
        default=100_000, metadata={"help": "IoU: extra uniform points in the band of cells around both surfaces"}
    )
    iou_padding: float = field(
        default=0.05, metadata={"help": "IoU: pad the union box by this fraction of its largest extent per side"}
    )
    normal: bool = field(default=True, metadata={"help": "compute the normal-map metrics (renders both meshes)"})
    normal_views: tuple[float, ...] = field(
        default=(0.0, 90.0, 180.0, 270.0),
        metadata={"help": "normal metric: view yaws in degrees about +Y (0 = front, from +Z)", "metavar": "DEG"},
    )
    normal_resolution: int = field(default=512, metadata={"help": "normal metric: image width = height in pixels"})
    normal_frame: float = field(
        default=1.1,
        metadata={"help": "normal metric: view size = this x the largest extent of the union of both bounding boxes"},
    )
    align: Align = field(
        default="none",
        metadata={
            "help": "align the prediction to the GT first (for inputs without a known camera): "
            "none, icp (rigid, point-to-plane) or icp_scale (plus one uniform scale); reported as aligned"
        },
    )
    units: Units = field(default="m", metadata={"help": "units of the prediction's coordinates (scaled to metres)"})
    gt_units: Units = field(default="m", metadata={"help": "units of the GT's coordinates (scaled to metres)"})
    heatmap_max_cm: float = field(
        default=2.0, metadata={"help": "heatmap: distance (cm) mapped to the top of the colour scale"}
    )

    def __post_init__(self) -> None:
        def integer(name: str, low: int) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise InputError(f"{name}: expected an integer >= {low}, got {value!r}")
            setattr(self, name, int(value))

        integer("samples", MIN_SAMPLES)
        integer("seed", 0)
        integer("iou_uniform", 1)
        integer("iou_near", 0)
        integer("normal_resolution", 8)
        self.fscore_cm = tuple(float(t) for t in self.fscore_cm)
        if not self.fscore_cm or not all(math.isfinite(t) and t > 0 for t in self.fscore_cm):
            raise InputError(f"fscore_cm: expected positive thresholds in cm, got {list(self.fscore_cm)}")
        self.normal_views = tuple(float(v) for v in self.normal_views)
        if not self.normal_views or not all(math.isfinite(v) for v in self.normal_views):
            raise InputError(f"normal_views: expected finite yaw angles in degrees, got {list(self.normal_views)}")
        for name, low in (("iou_padding", 0.0), ("normal_frame", 0.0), ("heatmap_max_cm", 0.0)):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > low or (name == "iou_padding" and value == 0.0)):
                kind = "a non-negative" if name == "iou_padding" else "a positive"
                raise InputError(f"{name}: expected {kind} number, got {getattr(self, name)!r}")
            setattr(self, name, value)
        for name, choices in (("align", ("none", "icp", "icp_scale")), ("units", tuple(UNIT_SCALE)), ("gt_units", tuple(UNIT_SCALE))):
            if getattr(self, name) not in choices:
                raise InputError(f"{name}: expected one of {', '.join(choices)}, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _threshold_key(prefix: str, t_cm: float) -> str:
    return f"{prefix}_{t_cm:g}cm"


@dataclass
class MetricsResult:
    """All metrics of one prediction/GT pair (see :data:`DEFINITIONS`)."""

    chamfer_cm: float
    p2s_cm: float
    p2s_gt_to_pred_cm: float
    fscore: dict[float, float]
    precision: dict[float, float]
    recall: dict[float, float]
    iou: Optional[float]
    normal: Optional[float]
    normal_angle_deg: Optional[float]
    silhouette_iou: Optional[float]
    samples: dict[str, Any]
    empty_prediction: bool = False
    aligned: bool = False
    alignment: Optional[dict] = None
    units: dict[str, str] = field(default_factory=lambda: {"prediction": "m", "gt": "m"})
    warnings: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    normal_views: Optional[list[dict]] = None
    config: Optional[dict] = None
    definition_version: str = DEFINITION_VERSION
    #: The prediction as evaluated (units applied, aligned, degenerate faces dropped);
    #: None for an empty prediction. Not part of :meth:`to_dict`.
    evaluated_prediction: Optional[trimesh.Trimesh] = field(default=None, repr=False, compare=False)
    #: Per-vertex distance (m) of ``evaluated_prediction`` to the GT surface, when asked for.
    vertex_distances_m: Optional[np.ndarray] = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        """The JSON record: flat metric keys, then samples, provenance and definitions."""
        out: dict[str, Any] = {
            "chamfer_cm": self.chamfer_cm,
            "p2s_cm": self.p2s_cm,
            "p2s_gt_to_pred_cm": self.p2s_gt_to_pred_cm,
            "normal": self.normal,
            "normal_angle_deg": self.normal_angle_deg,
            "silhouette_iou": self.silhouette_iou,
        }
        for t, v in self.fscore.items():
            out[_threshold_key("fscore", t)] = v
        out["iou"] = self.iou
        for t in self.fscore:
            out[_threshold_key("precision", t)] = self.precision[t]
            out[_threshold_key("recall", t)] = self.recall[t]
        out.update(
            {
                "samples": dict(self.samples),
                "empty_prediction": self.empty_prediction,
                "aligned": self.aligned,
                "alignment": self.alignment,
                "units": dict(self.units),
                "warnings": list(self.warnings),
                "seconds": dict(self.seconds),
                "normal_views": self.normal_views,
                "config": self.config,
                "definition_version": self.definition_version,
                "definitions": dict(DEFINITIONS),
            }
        )
        return out


# --------------------------------------------------------------------------------------
# Input checking
# --------------------------------------------------------------------------------------


@dataclass
class _Mesh:
    """A validated mesh in metres: float64 vertices, int64 non-degenerate triangles."""

    vertices: np.ndarray
    faces: np.ndarray
    areas: np.ndarray
    lo: np.ndarray  # bounding box of the referenced vertices
    hi: np.ndarray
    source: Optional[trimesh.Trimesh] = None

    @property
    def empty(self) -> bool:
        return len(self.faces) == 0

    @property
    def extent(self) -> float:
        return float((self.hi - self.lo).max()) if not self.empty else 0.0

    def trimesh(self) -> trimesh.Trimesh:
        colours = None
        if self.source is not None and getattr(self.source.visual, "kind", None) == "vertex":
            colours = np.asarray(self.source.visual.vertex_colors)
            if len(colours) != len(self.vertices):
                colours = None
        return trimesh.Trimesh(self.vertices, self.faces, vertex_colors=colours, process=False, validate=False)


def _triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    u, v = b - a, c - a
    cx = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    cy = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    cz = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


def _referenced_box(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    if used.all():
        return vertices.min(axis=0), vertices.max(axis=0)
    return vertices[used].min(axis=0), vertices[used].max(axis=0)


def _prepare(mesh: MeshLike | None, what: str, units: str, *, allow_empty: bool, notes: list[str]) -> _Mesh:
    """Validate ``mesh`` (a Trimesh or a ``(vertices, faces)`` pair), scale it to metres
    and drop degenerate faces (with a warning). Raises InputError for anything else."""
    source = None
    if mesh is None:
        vertices, faces = np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    elif isinstance(mesh, trimesh.Trimesh):
        source = mesh
        vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    elif isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        vertices, faces = np.asarray(mesh[0]), np.asarray(mesh[1])
    else:
        raise InputError(
            f"{what}: expected a trimesh.Trimesh or a (vertices, faces) pair, found {type(mesh).__name__}"
        )
    if vertices.size == 0 and faces.size == 0:
        vertices, faces = np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"{what}: expected vertices of shape (N, 3), found {vertices.shape}")
    if faces.size == 0:
        faces = np.zeros((0, 3), np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        corners = faces.shape[1] if faces.ndim == 2 else "?"
        raise InputError(
            f"{what}: expected triangles (faces of shape (F, 3)), found faces of shape {faces.shape} "
            f"({corners} corners); triangulate the mesh first (e.g. trimesh.Trimesh(v, quads) or "
            "recon.io.read_mesh, which triangulate polygons)"
        )
    if len(faces) and faces.dtype.kind not in "iu":
        if faces.dtype.kind == "f" and np.isfinite(faces).all() and (faces == np.round(faces)).all():
            faces = faces.astype(np.int64)
        else:
            raise InputError(f"{what}: expected integer face indices, found {faces.dtype}")
    try:
        vertices = vertices.astype(np.float64) * UNIT_SCALE[units]
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected numeric vertex coordinates, found {vertices.dtype}") from exc
    faces = faces.astype(np.int64)
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise InputError(
            f"{what}: expected finite vertex coordinates, found NaN/inf in {int(bad.sum())} of "
            f"{len(vertices)} vertices (first at index {int(np.argmax(bad))}); fix or remove them first"
        )
    if len(faces):
        low, high = int(faces.min()), int(faces.max())
        if low < 0 or high >= len(vertices):
            raise InputError(
                f"{what}: face indices must lie in [0, {len(vertices) - 1}], found indices from {low} to {high}"
            )
        areas = _triangle_areas(vertices, faces)
        repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
        degenerate = repeated | ~(areas >= DEGENERATE_AREA_M2)
        if degenerate.any():
            count = int(degenerate.sum())
            message = (
                f"{what}: dropped {count} of {len(faces)} degenerate faces (area < {DEGENERATE_AREA_M2:g} m² or "
                "a repeated vertex index); they hold no area and do not change any metric"
            )
            warnings.warn(message, UserWarning, stacklevel=3)
            notes.append(message)
            faces, areas = faces[~degenerate], areas[~degenerate]
    else:
        areas = np.zeros(0)
    if len(faces) == 0:
        if not allow_empty:
            raise InputError(
                f"{what}: expected a triangle mesh with non-degenerate faces, found {len(vertices)} vertices "
                f"and no usable faces"
            )
        return _Mesh(vertices, faces, areas, np.zeros(3), np.zeros(3), source)
    lo, hi = _referenced_box(vertices, faces)
    return _Mesh(vertices, faces, areas, lo, hi, source)


def _check_sizes(pred: _Mesh, gt: _Mesh, config: EvalConfig) -> None:
    """Refuse meshes whose sizes differ by more than MAX_SIZE_RATIO (a units mistake)."""
    if pred.empty or config.align == "icp_scale":
        return
    ratio = pred.extent / gt.extent if gt.extent > 0 else math.inf
    if 1.0 / MAX_SIZE_RATIO <= ratio <= MAX_SIZE_RATIO:
        return
    if ratio > 1:
        hint = min(("cm", 100.0), ("mm", 1000.0), key=lambda u: abs(math.log(ratio / u[1])))[0]
        advice = (
            f"if the prediction is in {hint}, pass --units {hint} (units='{hint}'); "
            "for a prediction without a known camera, --align icp_scale"
        )
    else:
        hint = min(("cm", 100.0), ("mm", 1000.0), key=lambda u: abs(math.log(1 / ratio / u[1])))[0]
        advice = (
            f"if the GT is in {hint}, pass --gt-units {hint} (gt_units='{hint}'); if the prediction is in "
            f"other units, pass --units; for a prediction without a known camera, --align icp_scale"
        )
    raise InputError(
        f"prediction and GT sizes differ by {max(ratio, 1 / ratio):.0f}x (largest bounding-box extent "
        f"{pred.extent:.4g} vs {gt.extent:.4g} in metres, after --units {config.units} / "
        f"--gt-units {config.gt_units}); this looks like a units mistake: {advice}"
    )


# --------------------------------------------------------------------------------------
# Sampling and distances
# --------------------------------------------------------------------------------------


def sample_surface(
    mesh: MeshLike, count: int, seed: int = 0, stream: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniformly distributed over the surface of ``mesh`` (area-weighted).

    Deterministic for ``(seed, stream)`` (numpy ``default_rng([seed, stream])``): a face
    is drawn with probability proportional to its area (inverse CDF), then a uniform
    point in it (``sqrt`` barycentric trick). Returns float64 points (count, 3) and the
    index of each point's face."""
    prepared = mesh if isinstance(mesh, _Mesh) else _prepare(mesh, "mesh", "m", allow_empty=False, notes=[])
    return _sample(prepared, count, seed, stream)


def _sample(mesh: _Mesh, count: int, seed: int, stream: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng([seed, stream])
    cdf = np.cumsum(mesh.areas)
    face = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    np.minimum(face, len(cdf) - 1, out=face)
    u, v = rng.random((2, count))
    su = np.sqrt(u)
    corners = mesh.faces[face]
    points = (1.0 - su)[:, None] * mesh.vertices[corners[:, 0]]
    points += (su * (1.0 - v))[:, None] * mesh.vertices[corners[:, 1]]
    points += (su * v)[:, None] * mesh.vertices[corners[:, 2]]
    return points, face


def _surface(mesh: _Mesh, origin: np.ndarray, what: str = "mesh") -> MeshQuery:
    """Exact point-to-triangle distances to ``mesh`` (open3d works in float32): coordinates
    are taken relative to ``origin`` first, so that the rounding error stays ~1e-7 of the
    object's size (about 0.1 um for a person) wherever the object lies."""
    return MeshQuery(mesh.vertices, mesh.faces, origin=origin, name=what)


def _distances(query: MeshQuery, points: np.ndarray) -> np.ndarray:
    """Unsigned distances (m, float64) from ``points`` (N, 3) to the mesh of ``query``."""
    return query.distance(points).astype(np.float64)


def point_to_surface_distance(
    points: np.ndarray, mesh: MeshLike, backend: Literal["open3d", "igl"] = "open3d"
) -> np.ndarray:
    """Unsigned distance (m, float64) from each point (N, 3) to the nearest point of the
    surface of ``mesh`` (point-to-triangle). ``open3d`` is the fast backend used by the
    evaluator; ``igl`` (``point_mesh_squared_distance`` in float64) the reference."""
    prepared = mesh if isinstance(mesh, _Mesh) else _prepare(mesh, "mesh", "m", allow_empty=False, notes=[])
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if backend == "open3d":
        return _distances(_surface(prepared, (prepared.lo + prepared.hi) / 2), points)
    if backend == "igl":
        igl = require("igl", "reference point-to-surface distances")
        sq, _, _ = igl.point_mesh_squared_distance(points, prepared.vertices, prepared.faces)
        return np.sqrt(np.asarray(sq, np.float64))
    raise InputError(f"backend: expected 'open3d' or 'igl', got {backend!r}")


def fscore(pred_to_gt: np.ndarray, gt_to_pred: np.ndarray, threshold: float) -> tuple[float, float, float]:
    """``(F, precision, recall)`` at ``threshold`` (same units as the distances):
    precision = share of prediction samples closer than ``threshold`` to the GT, recall =
    share of GT samples closer than ``threshold`` to the prediction; F = 0 if both are 0."""
    p = float(np.mean(pred_to_gt < threshold)) if len(pred_to_gt) else 0.0
    r = float(np.mean(gt_to_pred < threshold)) if len(gt_to_pred) else 0.0
    return (2 * p * r / (p + r) if p + r > 0 else 0.0), p, r


# --------------------------------------------------------------------------------------
# Volumetric IoU
# --------------------------------------------------------------------------------------


def _inside(mesh: _Mesh, points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    if mesh.empty:
        return np.zeros(len(points), bool)
    return MeshQuery(mesh.vertices, mesh.faces, origin=origin, name="mesh (IoU)").inside(points)


def volume_iou(
    pred: MeshLike | _Mesh,
    gt: MeshLike | _Mesh,
    *,
    uniform: int = 100_000,
    near: int = 100_000,
    padding: float = 0.05,
    seed: int = 0,
    surface_points: Sequence[np.ndarray] = (),
) -> tuple[Optional[float], dict]:
    """Volumetric IoU of two meshes, with its sampling record.

    Stratified Monte Carlo: the union of both bounding boxes, padded by ``padding`` x its
    largest extent on every side, is divided into cubic cells (IOU_GRID along the
    largest axis, box rounded up to whole cells). The *band* is the set of cells that
    contain a surface sample of either mesh, dilated by one cell. ``uniform`` points are
    drawn uniformly in the box and ``near`` more uniformly in the band; a point is inside
    a mesh if its fast winding number exceeds 0.5. Volumes are estimated per stratum
    (band: all points in it; rest: the uniform points in it) and summed, so the estimate
    is unbiased for the volume ratio while the points concentrate near the surfaces.
    ``surface_points``: surface samples to find the band with (default: 20k per mesh).
    Returns ``(iou, record)``; iou is None when neither mesh encloses any volume.
    """
    notes: list[str] = []
    p = pred if isinstance(pred, _Mesh) else _prepare(pred, "prediction", "m", allow_empty=True, notes=notes)
    g = gt if isinstance(gt, _Mesh) else _prepare(gt, "GT", "m", allow_empty=False, notes=notes)
    rng = np.random.default_rng([seed, _STREAM_IOU])
    meshes = [m for m in (p, g) if not m.empty]
    lo = np.min([m.lo for m in meshes], axis=0)
    hi = np.max([m.hi for m in meshes], axis=0)
    pad = padding * float((hi - lo).max())
    lo, hi = lo - pad, hi + pad
    h = float((hi - lo).max()) / IOU_GRID
    shape = np.maximum(np.ceil((hi - lo) / h - 1e-9).astype(np.int64), 1)
    size = shape * h
    origin = lo + size / 2

    if not len(surface_points):
        surface_points = [_sample(m, 20_000, seed, _STREAM_IOU + 10 + k)[0] for k, m in enumerate(meshes)]
    band = np.zeros(tuple(shape), bool)
    for pts in surface_points:
        cell = np.clip(np.floor((pts - lo) / h).astype(np.int64), 0, shape - 1)
        band[cell[:, 0], cell[:, 1], cell[:, 2]] = True
    import scipy.ndimage as ndi

    band = ndi.binary_dilation(band, structure=np.ones((3, 3, 3), bool))
    band_cells = np.flatnonzero(band)
    total_cells = int(np.prod(shape))

    uni = lo + rng.random((uniform, 3)) * size
    uc = np.clip(np.floor((uni - lo) / h).astype(np.int64), 0, shape - 1)
    uni_in_band = band[uc[:, 0], uc[:, 1], uc[:, 2]]
    picked = band_cells[rng.integers(0, len(band_cells), size=near)]
    near_pts = lo + (np.stack(np.unravel_index(picked, tuple(shape)), axis=1) + rng.random((near, 3))) * h
    points = np.concatenate([uni, near_pts])
    in_pred = _inside(p, points, origin)
    in_gt = _inside(g, points, origin)
    inter, union = in_pred & in_gt, in_pred | in_gt
    in_band = np.concatenate([uni_in_band, np.ones(near, bool)])

    v_box = float(np.prod(size))
    v_band = v_box * len(band_cells) / total_cells
    v_rest = v_box - v_band

    def volume(flags: np.ndarray) -> float:
        vol = 0.0
        if in_band.any():
            vol += v_band * float(flags[in_band].mean())
        rest = ~in_band
        if rest.any():
            vol += v_rest * float(flags[rest].mean())
        return vol

    v_inter, v_union = volume(inter), volume(union)
    record = {
        "iou_uniform": int(uniform),
        "iou_near_surface": int(near),
        "iou_uniform_in_band": int(uni_in_band.sum()),
        "iou_box_m": [lo.tolist(), (lo + size).tolist()],
        "iou_cell_m": h,
        "iou_band_cells": int(len(band_cells)),
        "iou_band_volume_fraction": v_band / v_box,
        "volume_pred_m3": volume(in_pred),
        "volume_gt_m3": volume(in_gt),
    }
    if v_union <= 0:
        return None, record
    return v_inter / v_union, record


# --------------------------------------------------------------------------------------
# Normal maps
# --------------------------------------------------------------------------------------


def _renderable(mesh: _Mesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=False, validate=False)


#: OpenCV camera frame (x right, y down, z forward) -> the usual normal-map frame of
#: PIFuHD/ICON pictures (x right, y up, z towards the viewer).
_TO_VIEW = np.array([1.0, -1.0, -1.0], np.float32)


def _normal_cameras(pred: _Mesh, gt: _Mesh, config: EvalConfig):
    from recon.camera import OrthographicCamera

    meshes = [m for m in (pred, gt) if not m.empty]
    lo = np.min([m.lo for m in meshes], axis=0)
    hi = np.max([m.hi for m in meshes], axis=0)
    size = config.normal_frame * float((hi - lo).max())
    centre = (gt.lo + gt.hi) / 2
    return [
        OrthographicCamera.turntable(centre, size, yaw, config.normal_resolution) for yaw in config.normal_views
    ], size


def normal_metrics(pred: MeshLike | _Mesh, gt: MeshLike | _Mesh, config: EvalConfig | None = None) -> dict:
    """Legacy normal error, foreground angular error and silhouette IoU (see DEFINITIONS).

    One orthographic camera per yaw in ``config.normal_views``, shared by both meshes:
    centred on the GT bounding-box centre, looking horizontally, covering
    ``config.normal_frame`` x the largest extent of the union of both bounding boxes.
    Returns a dict with ``normal``, ``normal_angle_deg``, ``silhouette_iou`` and
    ``views`` (per-view values)."""
    from recon.render import Renderer

    config = config or EvalConfig()
    notes: list[str] = []
    p = pred if isinstance(pred, _Mesh) else _prepare(pred, "prediction", "m", allow_empty=True, notes=notes)
    g = gt if isinstance(gt, _Mesh) else _prepare(gt, "GT", "m", allow_empty=False, notes=notes)
    cameras, size = _normal_cameras(p, g, config)
    gt_renderer = Renderer(_renderable(g))
    pred_renderer = None if p.empty else Renderer(_renderable(p))
    background = np.ones(3, np.float32)
    err_total = 0.0
    angle_sum, overlap, inter, union, seen = 0.0, 0, 0, 0, 0
    views = []
    for yaw, cam in zip(config.normal_views, cameras):
        g_maps = gt_renderer.render(cam, passes=("mask", "normal"))
        g_mask = g_maps["mask"]
        g_n = np.where(g_mask[..., None], g_maps["normal"] * _TO_VIEW, background)
        if pred_renderer is None:
            p_mask = np.zeros_like(g_mask)
            p_n = np.broadcast_to(background, g_n.shape)
        else:
            p_maps = pred_renderer.render(cam, passes=("mask", "normal"))
            p_mask = p_maps["mask"]
            p_n = np.where(p_mask[..., None], p_maps["normal"] * _TO_VIEW, background)
        both = p_mask & g_mask
        v_inter, v_union = int(both.sum()), int((p_mask | g_mask).sum())
        # a view where neither mesh covers a pixel compares background with background:
        # it says nothing, so it scores NaN and is left out of the means (never 0 error)
        err = float(np.square(p_n - g_n, dtype=np.float64).sum(axis=-1).mean()) if v_union else float("nan")
        a, b = p_n[both].astype(np.float64), g_n[both].astype(np.float64)
        # atan2 of |a x b| and a.b: exact 0 for identical normals, accurate near 0 and 180.
        angles = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(axis=1)))
        if v_union:
            err_total += err
            seen += 1
        angle_sum += float(angles.sum())
        overlap += len(angles)
        inter += v_inter
        union += v_union
        views.append(
            {
                "yaw_deg": yaw,
                "normal": err,
                "normal_angle_deg": float(angles.mean()) if len(angles) else NO_OVERLAP_ANGLE_DEG,
                "silhouette_iou": v_inter / v_union if v_union else float("nan"),
                "pred_pixels": int(p_mask.sum()),
                "gt_pixels": int(g_mask.sum()),
            }
        )
    if not union:
        warnings.warn("normal metrics: neither mesh covers a pixel in any view; normal, normal_angle_deg and "
                      "silhouette_iou are NaN (nothing visible to compare)", stacklevel=2)
    return {
        "normal": err_total / seen if seen else float("nan"),
        "normal_angle_deg": (angle_sum / overlap if overlap else NO_OVERLAP_ANGLE_DEG) if union else float("nan"),
        "silhouette_iou": inter / union if union else float("nan"),
        "view_size_m": size,
        "views": views,
    }


# --------------------------------------------------------------------------------------
# Optional alignment
# --------------------------------------------------------------------------------------


def align_prediction(
    pred: MeshLike | _Mesh, gt: MeshLike | _Mesh, mode: Align = "icp", *, seed: int = 0, samples: int = 20_000
) -> tuple[np.ndarray, dict]:
    """A 4x4 similarity transform taking the prediction onto the GT, for inputs without
    a known camera. Not applied by default (``align="none"``): aligned numbers are not
    comparable with unaligned ones and are labelled ``aligned`` in every output.

    1. ``samples`` area-weighted points of each mesh (seeded); GT points carry their
       face normals.
    2. Initial guess: translate the prediction's sample centroid onto the GT's; for
       ``icp_scale`` also scale by the ratio of RMS sample distances to the centroids.
    3. ``icp_scale`` only: open3d point-to-point ICP with a uniform scale
       (``with_scaling=True``), correspondences within 10% of the GT's largest extent.
    4. open3d point-to-plane ICP (rigid), correspondences within 5% then 2% of the GT's
       largest extent, 50 iterations each.
    Returns ``(matrix, record)``.
    """
    if mode not in ("icp", "icp_scale"):
        raise InputError(f"align: expected 'icp' or 'icp_scale', got {mode!r}")
    o3d = require("open3d", "ICP alignment")
    notes: list[str] = []
    p = pred if isinstance(pred, _Mesh) else _prepare(pred, "prediction", "m", allow_empty=False, notes=notes)
    g = gt if isinstance(gt, _Mesh) else _prepare(gt, "GT", "m", allow_empty=False, notes=notes)
    src, _ = _sample(p, samples, seed, _STREAM_ALIGN)
    dst, dst_face = _sample(g, samples, seed, _STREAM_ALIGN + 1)
    tri = g.vertices[g.faces[dst_face]]
    dst_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    dst_normals /= np.linalg.norm(dst_normals, axis=1, keepdims=True)
    # Work relative to the GT centroid (numerical conditioning); undo at the end.
    c_src, c_dst = src.mean(0), dst.mean(0)
    scale = 1.0
    if mode == "icp_scale":
        scale = math.sqrt(np.square(dst - c_dst).sum(1).mean() / max(np.square(src - c_src).sum(1).mean(), 1e-30))
    init = np.eye(4)
    init[:3, :3] *= scale
    # x -> scale (x - c_src) + c_dst, written in coordinates relative to c_dst
    init[:3, 3] = scale * (c_dst - c_src)
    src_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src - c_dst))
    dst_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst - c_dst))
    dst_pc.normals = o3d.utility.Vector3dVector(dst_normals)
    reg = o3d.pipelines.registration
    criteria = reg.ICPConvergenceCriteria(max_iteration=50)
    extent = g.extent
    transform = init
    if mode == "icp_scale":
        result = reg.registration_icp(
            src_pc, dst_pc, 0.10 * extent, transform,
            reg.TransformationEstimationPointToPoint(with_scaling=True), criteria,
        )
        transform = np.asarray(result.transformation)
    result = None
    for fraction in (0.05, 0.02):
        result = reg.registration_icp(
            src_pc, dst_pc, fraction * extent, transform, reg.TransformationEstimationPointToPlane(), criteria
        )
        transform = np.asarray(result.transformation)
    # x_world' = T_rel (x - c_dst) + c_dst
    matrix = np.eye(4)
    matrix[:3, :3] = transform[:3, :3]
    matrix[:3, 3] = transform[:3, 3] + c_dst - transform[:3, :3] @ c_dst
    final_scale = float(np.cbrt(np.linalg.det(matrix[:3, :3])))
    record = {
        "method": mode,
        "definition": "prediction mapped by a 4x4 similarity found by open3d ICP "
        + ("(point-to-point with uniform scale, then point-to-plane)" if mode == "icp_scale" else "(point-to-plane, rigid)")
        + f" on {samples} samples per mesh; initial guess: centroid translation"
        + (" and RMS-radius scale" if mode == "icp_scale" else ""),
        "matrix": matrix.tolist(),
        "scale": final_scale,
        "translation_m": matrix[:3, 3].tolist(),
        "rotation_deg": float(
            np.degrees(np.arccos(np.clip((np.trace(matrix[:3, :3] / final_scale) - 1) / 2, -1.0, 1.0)))
        ),
        "fitness": float(result.fitness),
        "inlier_rmse_cm": 100.0 * float(result.inlier_rmse),
        "samples": samples,
    }
    return matrix, record


def _transformed(mesh: _Mesh, matrix: np.ndarray) -> _Mesh:
    vertices = mesh.vertices @ matrix[:3, :3].T + matrix[:3, 3]
    lo, hi = _referenced_box(vertices, mesh.faces)
    scale = float(np.cbrt(abs(np.linalg.det(matrix[:3, :3]))))
    return _Mesh(vertices, mesh.faces, mesh.areas * scale**2, lo, hi, mesh.source)


# --------------------------------------------------------------------------------------
# The evaluator
# --------------------------------------------------------------------------------------


def evaluate_meshes(
    pred: MeshLike | None,
    gt: MeshLike,
    config: EvalConfig | None = None,
    *,
    vertex_errors: bool = False,
) -> MetricsResult:
    """Evaluate the reconstruction ``pred`` against ``gt`` (Trimesh or ``(V, F)``).

    ``pred`` may be empty (None, no faces, only degenerate faces): it is then scored
    with the worst-case values of docs/METRICS.md and a warning. ``vertex_errors``:
    also compute the distance of every prediction vertex to the GT surface (for the
    heatmap), kept in ``result.vertex_distances_m``."""
    config = config or EvalConfig()
    if not isinstance(config, EvalConfig):
        raise InputError(f"config: expected an EvalConfig, found {type(config).__name__}")
    t_start = time.perf_counter()
    seconds: dict[str, float] = {}
    notes: list[str] = []
    g = _prepare(gt, "GT mesh", config.gt_units, allow_empty=False, notes=notes)
    p = _prepare(pred, "prediction", config.units, allow_empty=True, notes=notes)
    _check_sizes(p, g, config)
    units = {"prediction": config.units, "gt": config.gt_units}
    thresholds = config.fscore_cm
    if p.empty:
        return _empty_result(p, g, config, notes, units, t_start)

    alignment = None
    if config.align != "none":
        t = time.perf_counter()
        matrix, alignment = align_prediction(p, g, config.align, seed=config.seed)
        p = _transformed(p, matrix)
        seconds["align"] = time.perf_counter() - t

    t = time.perf_counter()
    origin = (g.lo + g.hi) / 2
    pred_pts, _ = _sample(p, config.samples, config.seed, _STREAM_PRED)
    gt_pts, _ = _sample(g, config.samples, config.seed, _STREAM_GT)
    seconds["sample"] = time.perf_counter() - t
    t = time.perf_counter()
    to_gt = _surface(g, origin, "GT mesh")
    to_pred = _surface(p, origin, "prediction")
    d_pred_gt = _distances(to_gt, pred_pts)
    d_gt_pred = _distances(to_pred, gt_pts)
    seconds["distance"] = time.perf_counter() - t
    p2s = 100.0 * float(d_pred_gt.mean())
    p2s_rev = 100.0 * float(d_gt_pred.mean())
    f, prec, rec = {}, {}, {}
    for tau in thresholds:
        f[tau], prec[tau], rec[tau] = fscore(d_pred_gt, d_gt_pred, tau / 100.0)

    samples: dict[str, Any] = {"surface_pred": config.samples, "surface_gt": config.samples}
    iou = None
    if config.iou:
        t = time.perf_counter()
        iou, record = volume_iou(
            p, g, uniform=config.iou_uniform, near=config.iou_near, padding=config.iou_padding,
            seed=config.seed, surface_points=(pred_pts, gt_pts),
        )
        samples.update(record)
        seconds["iou"] = time.perf_counter() - t
        if iou is None:
            message = "IoU undefined: neither mesh encloses any volume (open surfaces?); reported as null"
            warnings.warn(message, UserWarning, stacklevel=2)
            notes.append(message)

    normal = angle = sil = None
    views = None
    if config.normal:
        t = time.perf_counter()
        nm = normal_metrics(p, g, config)
        normal, angle, sil, views = nm["normal"], nm["normal_angle_deg"], nm["silhouette_iou"], nm["views"]
        samples["normal_views"] = len(config.normal_views)
        samples["normal_resolution"] = config.normal_resolution
        samples["normal_view_size_mm"] = round(1000 * nm["view_size_m"], 3)
        seconds["normal"] = time.perf_counter() - t

    vertex_distances = None
    if vertex_errors:
        t = time.perf_counter()
        vertex_distances = _distances(to_gt, p.vertices)
        seconds["vertex_errors"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start
    return MetricsResult(
        chamfer_cm=0.5 * (p2s + p2s_rev),
        p2s_cm=p2s,
        p2s_gt_to_pred_cm=p2s_rev,
        fscore=f,
        precision=prec,
        recall=rec,
        iou=iou,
        normal=normal,
        normal_angle_deg=angle,
        silhouette_iou=sil,
        samples=samples,
        aligned=alignment is not None,
        alignment=alignment,
        units=units,
        warnings=notes,
        seconds=seconds,
        normal_views=views,
        config=config.to_dict(),
        evaluated_prediction=p.trimesh(),
        vertex_distances_m=vertex_distances,
    )


def empty_distance_cap_m(gt: MeshLike | _Mesh) -> float:
    """The distance an empty prediction is charged: the diagonal of the GT's bounding box."""
    g = gt if isinstance(gt, _Mesh) else _prepare(gt, "GT mesh", "m", allow_empty=False, notes=[])
    return float(np.linalg.norm(g.hi - g.lo))


def _empty_result(p: _Mesh, g: _Mesh, config: EvalConfig, notes: list[str], units: dict, t_start: float) -> MetricsResult:
    cap_cm = 100.0 * empty_distance_cap_m(g)
    message = (
        f"empty prediction (no usable triangles): scored with worst-case values: distances = the GT "
        f"bounding-box diagonal ({cap_cm:.2f} cm), F-scores 0, IoU 0, silhouette IoU 0, "
        f"angular error {NO_OVERLAP_ANGLE_DEG:g} deg, normal error of an empty picture"
    )
    warnings.warn(message, UserWarning, stacklevel=3)
    notes.append(message)
    zero = {tau: 0.0 for tau in config.fscore_cm}
    samples: dict[str, Any] = {"surface_pred": 0, "surface_gt": 0}
    normal = angle = sil = None
    views = None
    seconds: dict[str, float] = {}
    if config.normal:
        t = time.perf_counter()
        nm = normal_metrics(p, g, config)
        normal, angle, sil, views = nm["normal"], nm["normal_angle_deg"], nm["silhouette_iou"], nm["views"]
        samples["normal_views"] = len(config.normal_views)
        samples["normal_resolution"] = config.normal_resolution
        seconds["normal"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start
    return MetricsResult(
        chamfer_cm=cap_cm,
        p2s_cm=cap_cm,
        p2s_gt_to_pred_cm=cap_cm,
        fscore=dict(zero),
        precision=dict(zero),
        recall=dict(zero),
        iou=0.0 if config.iou else None,
        normal=normal,
        normal_angle_deg=angle,
        silhouette_iou=sil,
        samples=samples,
        empty_prediction=True,
        units=units,
        warnings=notes,
        seconds=seconds,
        normal_views=views,
        config=config.to_dict(),
    )


def summary(result: MetricsResult) -> str:
    """A one-line human summary of ``result`` (for the CLI)."""
    def num(value: Optional[float], fmt: str) -> str:
        return "n/a" if value is None else format(value, fmt)

    parts = [
        f"Chamfer {result.chamfer_cm:.4f} cm",
        f"P2S {result.p2s_cm:.4f} cm (GT->pred {result.p2s_gt_to_pred_cm:.4f} cm)",
        "F " + " ".join(f"{v:.3f}@{t:g}cm" for t, v in result.fscore.items()),
        f"IoU {num(result.iou, '.4f')}",
        f"normal {num(result.normal, '.4f')}",
        f"angle {num(result.normal_angle_deg, '.2f')} deg",
        f"silhouette IoU {num(result.silhouette_iou, '.4f')}",
    ]
    tags = [result.definition_version]
    if result.aligned:
        tags.append(f"ALIGNED ({result.alignment['method']})")
    if result.empty_prediction:
        tags.append("EMPTY PREDICTION (worst case)")
    return "; ".join(parts) + f" [{', '.join(tags)}]"


# --------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------

# What trimesh's loaders raise on malformed content (as in recon.io).
_LOAD_ERRORS = (ValueError, KeyError, IndexError, TypeError, AttributeError, struct.error, EOFError, OverflowError)


def _holds_no_triangles(path: pathlib.Path) -> bool:
    """True if ``path`` is a readable mesh file that holds no triangles (an empty prediction)."""
    if path.stat().st_size == 0:
        return True
    suffix = path.suffix.lower()
    options: dict[str, Any] = {}
    if suffix == ".obj":
        with open(path, "rb") as handle:
            if b"\x00" in handle.read(1 << 16):
                return False  # binary garbage, not an empty OBJ
        options["maintain_order"] = True
    try:
        loaded = trimesh.load(str(path), file_type=suffix[1:], process=False, **options)
    except (OSError, *_LOAD_ERRORS):
        return False
    if isinstance(loaded, trimesh.Scene):
        try:
            geometries = loaded.dump()
        except _LOAD_ERRORS:
            return False
    else:
        geometries = [loaded]
    for geometry in geometries:
        if isinstance(geometry, trimesh.Trimesh):
            faces = np.asarray(geometry.faces)
            vertices = np.asarray(geometry.vertices)
            if len(faces) and len(vertices) and np.isfinite(vertices).all():
                return False
            if len(faces) and not np.isfinite(vertices).all():
                return False  # NaN vertices: a real error, not emptiness
        elif not isinstance(geometry, trimesh.PointCloud):
            return False
    return True


def _read_prediction(path: pathlib.Path) -> Optional[trimesh.Trimesh]:
    """read_mesh, except that a readable file without triangles is an empty prediction (None)."""
    try:
        return read_mesh(path)
    except InputError:
        if path.is_file() and path.suffix.lower() in MESH_SUFFIXES and _holds_no_triangles(path):
            return None
        raise


def _heatmap_targets(paths: Sequence[Any], force: bool) -> list[pathlib.Path]:
    out = []
    for path in paths:
        target = pathlib.Path(path)
        check_output_path(target, force=force, suffixes=(*MESH_SUFFIXES, ".png"))
        out.append(target)
    return out


def evaluate_files(
    pred_path: Any,
    gt_path: Any,
    config: EvalConfig | None = None,
    *,
    json_path: Any = None,
    heatmap: Any = None,
    force: bool = False,
) -> MetricsResult:
    """Evaluate the mesh file ``pred_path`` against ``gt_path`` (OBJ, PLY, GLB).

    ``json_path``: write ``result.to_dict()`` there (plus the input paths).
    ``heatmap``: a path or a list of paths; ``.ply``/``.glb``/``.obj`` get the evaluated
    prediction coloured by its per-vertex distance to the GT, ``.png`` a picture of it
    from the normal-metric views with a colour bar. Every output is checked before any
    work and written atomically; existing files are refused unless ``force``.
    An unreadable file raises InputError; a prediction file that holds no triangles is
    an empty prediction (worst-case values, warning)."""
    config = config or EvalConfig()
    heatmaps = [] if heatmap is None else ([heatmap] if isinstance(heatmap, (str, os.PathLike)) else list(heatmap))
    if json_path is not None:
        check_output_path(json_path, force=force, suffixes=(".json",))
    targets = _heatmap_targets(heatmaps, force)
    gt = read_mesh(gt_path)
    pred = _read_prediction(pathlib.Path(pred_path))
    result = evaluate_meshes(pred, gt, config, vertex_errors=bool(targets))
    if targets:
        from eval.heatmap import write_heatmap

        if result.empty_prediction:
            message = f"{pred_path}: empty prediction, no heatmap written"
            warnings.warn(message, UserWarning, stacklevel=2)
            result.warnings.append(message)
        else:
            for target in targets:
                write_heatmap(
                    result.evaluated_prediction, result.vertex_distances_m, target,
                    max_cm=config.heatmap_max_cm, views=config.normal_views, force=force,
                    resolution=config.normal_resolution,
                    title=f"{pathlib.Path(pred_path).name}: distance to GT (P2S {result.p2s_cm:.3f} cm)",
                )
    if json_path is not None:
        record = result.to_dict()
        record["prediction"] = str(pred_path)
        record["gt"] = str(gt_path)
        write_json(record, json_path, force=force)
    return result


# --------------------------------------------------------------------------------------
# Folders
# --------------------------------------------------------------------------------------

def _columns(config: EvalConfig) -> list[str]:
    cols = ["chamfer_cm", "p2s_cm", "p2s_gt_to_pred_cm", "normal", "normal_angle_deg", "silhouette_iou"]
    cols += [_threshold_key("fscore", t) for t in config.fscore_cm]
    cols.append("iou")
    return cols


def _mesh_files(folder: pathlib.Path, what: str) -> dict[str, pathlib.Path]:
    if not folder.exists():
        raise InputError(f"{what} folder {folder} does not exist")
    if not folder.is_dir():
        raise InputError(f"{what} folder {folder} is not a folder")
    found: dict[str, pathlib.Path] = {}
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") or not path.is_file() or path.suffix.lower() not in MESH_SUFFIXES:
            continue
        if path.stem in found:
            raise InputError(
                f"{what} folder {folder}: two mesh files share the stem '{path.stem}' "
                f"({found[path.stem].name} and {path.name}); expected one mesh per name"
            )
        found[path.stem] = path
    return found


def match_folders(pred_dir: Any, gt_dir: Any) -> tuple[dict[str, tuple[pathlib.Path, pathlib.Path]], dict[str, list[str]]]:
    """Pairs of ``(prediction, GT)`` files by stem, and the stems found on one side only
    (``prediction_only``, ``gt_only``)."""
    pred_dir, gt_dir = pathlib.Path(pred_dir), pathlib.Path(gt_dir)
    preds, gts = _mesh_files(pred_dir, "prediction"), _mesh_files(gt_dir, "GT")
    pairs = {s: (preds[s], gts[s]) for s in gts if s in preds}
    return pairs, {"prediction_only": sorted(s for s in preds if s not in gts),
                   "gt_only": sorted(s for s in gts if s not in preds)}


def evaluate_folders(
    pred_dir: Any,
    gt_dir: Any,
    config: EvalConfig | None = None,
    *,
    output_dir: Any = None,
    name: str = "metrics",
    heatmap_dir: Any = None,
    force: bool = False,
    progress: bool = True,
) -> list[dict]:
    """Evaluate every prediction in ``pred_dir`` against the GT file of the same stem in
    ``gt_dir`` (OBJ/PLY/GLB, not recursive, hidden files ignored).

    Returns one row per GT stem with a matching prediction (``name``, the metric
    columns, ``status`` "ok" or the error message, ``empty_prediction``, ``aligned``),
    then a row ``name="mean"`` over the "ok" rows. Pairs whose input is unreadable are
    kept as error rows (their metrics empty) and left out of the mean; stems found on
    one side only are listed as unmatched. With ``output_dir``, writes
    ``<name>.md``, ``<name>.csv`` and ``<name>.json`` there (atomically; existing files
    refused unless ``force``). With ``heatmap_dir``, writes ``<stem>.heatmap.ply`` and
    ``<stem>.heatmap.png`` per pair."""
    config = config or EvalConfig()
    pred_dir, gt_dir = pathlib.Path(pred_dir), pathlib.Path(gt_dir)
    pairs, unmatched = match_folders(pred_dir, gt_dir)
    stems = list(pairs)
    if not stems:
        raise InputError(
            f"no prediction in {pred_dir} matches a GT file in {gt_dir} by file stem "
            f"(found {len(unmatched['prediction_only'])} prediction and {len(unmatched['gt_only'])} GT meshes); "
            "expected e.g. "
            f"{pred_dir}/NAME.ply beside {gt_dir}/NAME.ply"
        )
    outputs = []
    if output_dir is not None:
        out = pathlib.Path(output_dir)
        outputs = [out / f"{name}{suffix}" for suffix in (".md", ".csv", ".json")]
        for target, suffix in zip(outputs, (".md", ".csv", ".json")):
            check_output_path(target, force=force, suffixes=(suffix,))
    if heatmap_dir is not None:
        hdir = pathlib.Path(heatmap_dir)
        for stem in stems:
            _heatmap_targets([hdir / f"{stem}.heatmap.ply", hdir / f"{stem}.heatmap.png"], force)

    columns = _columns(config)
    rows: list[dict] = []
    records: dict[str, Any] = {}
    iterator: Any = stems
    if progress:
        from tqdm import tqdm

        iterator = tqdm(stems, desc="evaluating", unit="mesh")
    for stem in iterator:
        row: dict[str, Any] = {"name": stem}
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                heat = None
                if heatmap_dir is not None:
                    hdir = pathlib.Path(heatmap_dir)
                    heat = [hdir / f"{stem}.heatmap.ply", hdir / f"{stem}.heatmap.png"]
                result = evaluate_files(*pairs[stem], config, heatmap=heat, force=force)
            record = result.to_dict()
            row.update({c: record.get(c) for c in columns})
            row.update(status="ok", empty_prediction=result.empty_prediction, aligned=result.aligned)
            records[stem] = record
            for w in caught:
                if not issubclass(w.category, DeprecationWarning):
                    warnings.warn(f"{stem}: {w.message}", w.category, stacklevel=2)
        except InputError as exc:
            row.update({c: None for c in columns})
            row.update(status=f"error: {exc}", empty_prediction=None, aligned=None)
        rows.append(row)
    ok = [r for r in rows if r["status"] == "ok"]
    mean: dict[str, Any] = {"name": "mean"}
    for c in columns:
        values = [r[c] for r in ok if r[c] is not None and not math.isnan(r[c])]  # NaN: nothing to score
        mean[c] = float(np.mean(values)) if values else None
    mean.update(status=f"mean over {len(ok)} of {len(rows)} pairs", empty_prediction=None, aligned=None)
    rows.append(mean)
    if unmatched["gt_only"]:
        warnings.warn(
            f"{len(unmatched['gt_only'])} GT meshes have no prediction (not scored, not in the mean): "
            + ", ".join(unmatched["gt_only"][:10]),
            UserWarning,
            stacklevel=2,
        )
    if outputs:
        md, csv_path, js = outputs
        _write_text(md, _markdown(rows, columns, config, pred_dir, gt_dir, unmatched), force)
        _write_text(csv_path, _csv(rows, columns), force)
        write_json(
            {
                "definition_version": DEFINITION_VERSION,
                "definitions": DEFINITIONS,
                "prediction_dir": str(pred_dir),
                "gt_dir": str(gt_dir),
                "config": config.to_dict(),
                "rows": rows,
                "unmatched": unmatched,
                "results": records,
            },
            js,
            force=force,
        )
    return rows


def _write_text(path: pathlib.Path, text: str, force: bool) -> None:
    with atomic_output(path, force=force, suffixes=(path.suffix,)) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _format(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4f}"
    return str(value)


def folder_table(rows: list[dict], config: EvalConfig) -> str:
    """The rows of :func:`evaluate_folders` as a Markdown table (the mean row last)."""
    columns = _columns(config)
    lines = ["| name | " + " | ".join(columns) + " | status |", "|---|" + "---:|" * len(columns) + "---|"]
    for row in rows:
        status = str(row["status"]).replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {row['name']} | " + " | ".join(_format(row[c]) for c in columns) + f" | {status} |")
    return "\n".join(lines) + "\n"


def _markdown(rows, columns, config, pred_dir, gt_dir, unmatched) -> str:
    aligned = "" if config.align == "none" else f", ALIGNED ({config.align})"
    lines = [
        f"# Metrics: {pred_dir} vs {gt_dir}",
        "",
        f"Definitions {DEFINITION_VERSION} (docs/METRICS.md): distances in cm, {config.samples} surface samples "
        f"per mesh, seed {config.seed}, IoU from {config.iou_uniform} uniform + {config.iou_near} near-surface "
        f"points, normals from {len(config.normal_views)} views at {config.normal_resolution}²{aligned}.",
        "",
    ] + folder_table(rows, config).splitlines()
    if unmatched["prediction_only"] or unmatched["gt_only"]:
        lines += ["", f"Unmatched: predictions without GT: {', '.join(unmatched['prediction_only']) or '-'}; "
                  f"GT without prediction: {', '.join(unmatched['gt_only']) or '-'}."]
    return "\n".join(lines) + "\n"


def _csv(rows, columns) -> str:
    buffer = _stdio.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["name", *columns, "status", "empty_prediction", "aligned"])
    for row in rows:
        writer.writerow(
            [row["name"], *("" if row[c] is None else repr(float(row[c])) for c in columns), row["status"],
             "" if row["empty_prediction"] is None else row["empty_prediction"],
             "" if row["aligned"] is None else row["aligned"]]
        )
    return buffer.getvalue()
