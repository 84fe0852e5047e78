"""Geometry queries against one triangle mesh: distance, sign, closest points, rays,
connected components.

:class:`MeshQuery` is the one place where recon asks a triangle mesh questions::

    q = MeshQuery(vertices, faces)          # or MeshQuery.from_trimesh(mesh)
    q.distance(points)                      # (N,) unsigned point-to-triangle distance
    q.closest_points(points)                # ClosestPoints: points, triangle, uv, distance
    q.winding_number(points)                # (N,) generalised winding number
    q.inside(points)                        # (N,) bool, winding number > 0.5
    q.signed_distance(points)               # (N,) negative inside
    q.cast_rays(origins, directions)        # RayHits: t, triangle, uv, normal
    q.components()                          # (F,) component label of each face

Backends and precision (what every caller relied on before this module):

* distances, closest points and rays: open3d's ``RaycastingScene``, which works in
  **float32**: vertices, query points and rays are rounded to float32 and the results
  (distances, hit distances, uvs, normals) come back in float32. Pass ``origin`` (for
  example the mesh's bounding-box centre) to take coordinates relative to it first, in
  float64, so that the rounding error stays ~1e-7 of the object's size wherever the
  object lies (returned closest points are in the caller's frame again).
* winding numbers: libigl's ``fast_winding_number`` in **float64** (robust to small
  holes and self-intersections; signed: ~+1 inside an outward surface, ~-1 inside an
  inward one, ~0 outside; a tree approximation, within ~1e-3 of the exact value, which
  is what the inside test at 0.5 needs).
* components: scipy's sparse graph components on the faces (topology only).

The structures (the open3d scene, the contiguous arrays for libigl) are built on the
first query that needs them, once. open3d and libigl are optional dependencies: a
missing one raises :class:`~recon.errors.MissingDependencyError` at that first query.
Bad input raises :class:`~recon.errors.InputError` (a ``ValueError``) naming the mesh,
the input, the shape expected and the shape found.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .errors import InputError, require

__all__ = ["MeshQuery", "ClosestPoints", "RayHits", "face_components", "edge_keys"]

Connectivity = Literal["edge", "vertex"]


@dataclass(frozen=True)
class ClosestPoints:
    """Closest surface points of ``N`` query points (see :meth:`MeshQuery.closest_points`).

    ``points`` (N, 3) float64 in the caller's frame (float32-accurate); ``triangle`` (N,)
    int64 face index; ``uv`` (N, 2) float32, open3d's barycentrics of the point in its
    triangle: ``point = (1 - u - v) * v0 + u * v1 + v * v2``; ``distance`` (N,) float32,
    the unsigned distance from the query point."""

    points: np.ndarray
    triangle: np.ndarray
    uv: np.ndarray
    distance: np.ndarray

    @property
    def barycentric(self) -> np.ndarray:
        """(N, 3) float64 weights of the triangle's corners ``(1 - u - v, u, v)``."""
        uv = self.uv.astype(np.float64)
        return np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1)


@dataclass(frozen=True)
class RayHits:
    """First hits of ``N`` rays (see :meth:`MeshQuery.cast_rays`).

    ``t`` (N,) float32: hit distance in units of the direction's length (inf: no hit);
    ``triangle`` (N,) int64 face index (-1: no hit); ``uv`` (N, 2) float32 barycentrics
    as in :class:`ClosestPoints`; ``normal`` (N, 3) float32 unit normal of the hit
    triangle (by its winding: outward for an outward mesh)."""

    t: np.ndarray
    triangle: np.ndarray
    uv: np.ndarray
    normal: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(N,) bool: which rays hit the mesh."""
        return np.isfinite(self.t)

    @property
    def barycentric(self) -> np.ndarray:
        """(N, 3) float64 weights of the hit triangle's corners ``(1 - u - v, u, v)``."""
        uv = self.uv.astype(np.float64)
        return np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1)


def edge_keys(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Undirected edge key per face corner, ``(3F,)`` int64: row ``3f + k`` is edge k of
    face f (k = 0: v0-v1, 1: v1-v2, 2: v2-v0), keyed ``min * n_vertices + max``."""
    e = np.asarray(faces, dtype=np.int64)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    e.sort(axis=1)
    return e[:, 0] * np.int64(max(n_vertices, 1)) + e[:, 1]


def face_components(faces: np.ndarray, n_vertices: int, by: Connectivity = "edge") -> tuple[int, np.ndarray]:
    """Connected components of the faces: ``(count, labels (F,) int64 in 0..count-1)``.

    ``by="edge"``: faces sharing an edge are linked whatever the number of faces on that
    edge (trimesh's ``face_adjacency`` ignores non-manifold edges, which would cut a body
    into pieces at any non-manifold edge). ``by="vertex"``: faces sharing a vertex are
    linked (two cones touching at a tip are one component)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if by not in ("edge", "vertex"):
        raise InputError(f"components: by must be 'edge' or 'vertex', got {by!r}")
    faces = np.asarray(faces, dtype=np.int64)
    n_faces = len(faces)
    if n_faces == 0:
        return 0, np.zeros(0, dtype=np.int64)
    if by == "vertex":
        n = max(int(n_vertices), 1)
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
        graph = coo_matrix((np.ones(len(e), dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
        _, vertex_labels = connected_components(graph, directed=False)
        uniq, labels = np.unique(vertex_labels[faces[:, 0]], return_inverse=True)
        return int(len(uniq)), labels.astype(np.int64).reshape(-1)
    keys = edge_keys(faces, n_vertices)
    order = np.argsort(keys, kind="stable")
    same = keys[order[1:]] == keys[order[:-1]]
    # Chain the faces around each edge: consecutive corners with equal keys.
    a = order[:-1][same] // 3
    b = order[1:][same] // 3
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n_faces, n_faces))
    count, labels = connected_components(graph, directed=False)
    return int(count), labels.astype(np.int64)


class MeshQuery:
    """Queries against one triangle mesh: ``vertices`` (V, 3) and ``faces`` (F, 3) of
    vertex indices, V > 0 and F > 0 (see the module docstring for backends and precision).

    ``origin`` (3,): coordinates are taken relative to it (in float64) before open3d's
    float32 and libigl see them; ``None`` uses them as they are. ``name`` names the mesh
    in error messages. The mesh is validated here (shapes, finite vertices, face indices
    in range); the open3d scene and libigl's arrays are built on first use."""

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, *, origin: np.ndarray | None = None, name: str = "mesh"
    ) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise InputError(f"{name}: expected vertices of shape (V, 3) with V > 0, got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise InputError(f"{name}: expected triangle faces of shape (F, 3) with F > 0, got {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            raise InputError(f"{name}: expected integer face indices, got {f.dtype}")
        if not np.isfinite(v).all():
            raise InputError(f"{name}: vertices contain NaN or inf")
        if f.min() < 0 or f.max() >= len(v):
            raise InputError(f"{name}: face indices must lie in [0, {len(v) - 1}], found [{f.min()}, {f.max()}]")
        if origin is not None:
            origin = np.asarray(origin, dtype=np.float64)
            if origin.shape != (3,) or not np.isfinite(origin).all():
                raise InputError(f"{name}: origin: expected 3 finite numbers, got {origin.tolist()}")
        self.name = name
        self.vertices = v
        self.faces = np.ascontiguousarray(f, dtype=np.int64)
        self.origin = origin
        self._o3d = None
        self._scene = None
        self._igl = None
        self._igl_arrays: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_trimesh(cls, mesh, *, origin: np.ndarray | None = None, name: str = "mesh") -> "MeshQuery":
        """The query object of a ``trimesh.Trimesh`` (its vertices and faces as they are)."""
        if not hasattr(mesh, "vertices") or not hasattr(mesh, "faces"):
            raise InputError(f"{name}: expected a trimesh.Trimesh, got {type(mesh).__name__}")
        return cls(mesh.vertices, mesh.faces, origin=origin, name=name)

    def __repr__(self) -> str:
        return f"MeshQuery({self.name!r}, {len(self.vertices)} vertices, {len(self.faces)} faces)"

    # -- lazily built structures -----------------------------------------------------
    @property
    def scene(self):
        """The open3d ``RaycastingScene`` of the mesh (float32, relative to ``origin``)."""
        if self._scene is None:
            o3d = require("open3d", f"distance and ray queries on {self.name}")
            v = self.vertices if self.origin is None else self.vertices - self.origin
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                o3d.core.Tensor(np.ascontiguousarray(self.faces, dtype=np.uint32)),
            )
            self._o3d, self._scene = o3d, scene
        return self._scene

    def _igl_mesh(self):
        if self._igl_arrays is None:
            self._igl = require("igl", f"winding numbers of {self.name}")
            v = self.vertices if self.origin is None else self.vertices - self.origin
            self._igl_arrays = (np.ascontiguousarray(v, dtype=np.float64), self.faces)
        return self._igl, self._igl_arrays

    # -- input checks ----------------------------------------------------------------
    def _points(self, points, what: str = "points") -> np.ndarray:
        p = np.asarray(points)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"{self.name}: {what}: expected an array of shape (N, 3), got shape {p.shape}")
        if not (np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)):
            raise InputError(f"{self.name}: {what}: expected real numbers, got dtype {p.dtype}")
        bad = ~np.isfinite(p).all(axis=1)
        if bad.any():
            raise InputError(
                f"{self.name}: {what}: expected finite coordinates, found NaN/inf in {int(bad.sum())} of {len(p)}"
            )
        return p

    def _local(self, p: np.ndarray, dtype) -> np.ndarray:
        """``p`` relative to ``origin`` (in float64 when there is one), as ``dtype``."""
        if self.origin is not None:
            p = np.asarray(p, dtype=np.float64) - self.origin
        return np.ascontiguousarray(p, dtype=dtype)

    # -- queries ---------------------------------------------------------------------
    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 unsigned distance from each of ``points`` (N, 3) to the nearest
        point of the surface (exact point-to-triangle, open3d)."""
        p = self._points(points)
        if len(p) == 0:
            return np.zeros(0, np.float32)
        scene = self.scene
        return scene.compute_distance(self._o3d.core.Tensor(self._local(p, np.float32))).numpy()

    def closest_points(self, points: np.ndarray) -> ClosestPoints:
        """The closest surface point of each of ``points`` (N, 3), its triangle and
        barycentrics, and its distance (float32, computed from the float32 points)."""
        p = self._points(points)
        if len(p) == 0:
            f32 = np.float32
            return ClosestPoints(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 2), f32), np.zeros(0, f32))
        scene = self.scene
        q = self._local(p, np.float32)
        r = scene.compute_closest_points(self._o3d.core.Tensor(q))
        cp = r["points"].numpy()
        distance = np.linalg.norm(q - cp, axis=1)
        world = cp.astype(np.float64) if self.origin is None else cp + self.origin
        return ClosestPoints(world, r["primitive_ids"].numpy().astype(np.int64), r["primitive_uvs"].numpy(), distance)

    def winding_number(self, points: np.ndarray) -> np.ndarray:
        """(N,) float64 generalised winding number of each of ``points`` (N, 3) (libigl's
        fast winding number): ~1 inside an outward closed surface, ~0 outside."""
        p = self._points(points)
        if len(p) == 0:
            return np.zeros(0)
        igl, (v, f) = self._igl_mesh()
        return np.asarray(igl.fast_winding_number(v, f, self._local(p, np.float64)), dtype=np.float64)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: winding number above 0.5."""
        return self.winding_number(points) > 0.5

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 distance to the surface, negative inside (winding number > 0.5)."""
        p = self._points(points)
        dist = self.distance(p)
        return np.where(self.winding_number(p) > 0.5, -dist, dist).astype(np.float32)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """First hits of the rays ``origins + t * directions``, ``t >= 0``: ``origins``
        (N, 3), ``directions`` (N, 3) or one (3,) for all (need not be unit: ``t`` is in
        units of their length). Rays are cast in float32 (open3d)."""
        o = self._points(origins, "ray origins")
        d = np.asarray(directions)
        if d.shape == (3,):
            d = np.broadcast_to(d, o.shape)
        d = self._points(d, "ray directions")
        if d.shape != o.shape:
            raise InputError(
                f"{self.name}: ray directions: expected shape {o.shape} like the origins (or (3,)), got {d.shape}"
            )
        if len(o) == 0:
            f32 = np.float32
            return RayHits(np.zeros(0, f32), np.zeros(0, np.int64), np.zeros((0, 2), f32), np.zeros((0, 3), f32))
        scene = self.scene
        rays = np.empty((len(o), 6), np.float32)
        rays[:, :3] = self._local(o, np.float32)
        rays[:, 3:] = d
        r = scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))
        t = r["t_hit"].numpy()
        triangle = r["primitive_ids"].numpy().astype(np.int64)
        triangle[~np.isfinite(t)] = -1
        return RayHits(t, triangle, r["primitive_uvs"].numpy(), r["primitive_normals"].numpy())

    def components(self, by: Connectivity = "edge") -> np.ndarray:
        """(F,) int64 label of each face's connected component, in 0..count-1 (see
        :func:`face_components` for ``by``; count = ``labels.max() + 1``)."""
        return face_components(self.faces, len(self.vertices), by)[1]
