"""Local features of a body model at query points: what a body-guided field reads
beside the image (ICON, Xiu et al. 2022: a body estimated from the image gives the
implicit function the depth one image cannot).

At each query point :class:`BodyFeatures` gives :data:`BODY_FEATURE_DIM` numbers, in
this order:

* ``sdf``: the signed distance to the body's surface (negative inside), in units of
  :data:`BODY_UNIT_M`, clamped to ``±BODY_CLAMP`` (beyond that the body says only "far");
* ``normal`` (3): the body's outward unit normal at the closest surface point, in the
  image's axes (x right, y down, z away from the viewer; x negated in a mirrored image,
  as :func:`pifu.data.front_back_maps` gives the scan's normals);
* ``front gap``, ``back gap``: along the point's pixel ray, how far the point lies
  behind the body's first surface and in front of its last one (the body's own depth
  maps), in the same units and clamp: both positive between the body's front and back,
  one negative in front of or behind it. A ray that misses the body gives
  ``-BODY_CLAMP`` for both: no body in this column.

Features are local, so they carry over to poses the image encoder never saw. Only the
body's largest connected component is used (anny's eyeballs and tongue are separate
closed shells inside the head).
"""

from __future__ import annotations

import numpy as np

from recon.errors import InputError
from recon.meshquery import MeshQuery, face_components

from .frame import ViewFrame

__all__ = ["BODY_FEATURE_DIM", "BODY_UNIT_M", "BODY_CLAMP", "BODY_MAP_SIZE", "BodyFeatures", "main_component",
           "main_component_indices"]

#: Features per query point (module doc).
BODY_FEATURE_DIM = 6
#: Metres of one unit of the distance features: 5 cm, about a limb's radius.
BODY_UNIT_M = 0.05
#: Distance features are clamped to ±this many units (±20 cm).
BODY_CLAMP = 4.0
#: Side of the body's depth maps over the network's crop (pixels): the gaps are read at
#: the nearest of these pixels (a 256-px crop of a 2 m view: 1.6 cm per pixel).
BODY_MAP_SIZE = 128


def main_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The largest edge-connected component of a mesh: ``(vertices (V', 3), faces (F', 3))``."""
    used, sub_faces = main_component_indices(faces, len(vertices))
    return np.asarray(vertices, np.float64)[used], sub_faces


def main_component_indices(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """``(used (V',) vertex indices, faces (F', 3) renumbered over them)`` of the largest
    edge-connected component of a mesh with ``faces`` (F, 3) over ``n_vertices``."""
    faces = np.asarray(faces, np.int64)
    n, label = face_components(faces, n_vertices)
    if n > 1:
        faces = faces[label == np.bincount(label).argmax()]
    used = np.unique(faces)
    remap = np.full(n_vertices, -1, np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[faces]


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted outward unit vertex normals (V, 3)."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length: twice the area
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


class BodyFeatures:
    """The body features (module doc) of one body (``vertices`` (V, 3) world metres,
    ``faces`` (F, 3)) seen in one view ``frame``; :meth:`at` evaluates them at
    normalised view points."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, frame: ViewFrame, *,
                 map_size: int = BODY_MAP_SIZE, name: str = "body") -> None:
        from .data import front_back_maps

        v = np.asarray(vertices, np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.isfinite(v).all():
            raise InputError(f"{name}: expected finite body vertices of shape (V, 3), got {v.shape}")
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise InputError(f"{name}: expected body faces of shape (F, 3), got {f.shape}")
        self.vertices, self.faces = main_component(v, f)
        self.frame, self.name = frame, name
        self.query = MeshQuery(self.vertices, self.faces, origin=self.vertices.mean(0), name=name)
        self.vertex_normals = _vertex_normals(self.vertices, self.faces)
        depth, _ = front_back_maps(self.query, frame, int(map_size))
        self.depth = depth  # (2, D, D) normalised z of the body's first and last surface, NaN: missed
        self.unit = BODY_UNIT_M * float(frame.normalization()[0][2])  # BODY_UNIT_M in normalised depth

    def at(self, points: np.ndarray) -> np.ndarray:
        """(N, BODY_FEATURE_DIM) float32 features at normalised view points (N, 3)."""
        n = np.asarray(points, np.float64)
        if n.ndim != 2 or n.shape[1] != 3:
            raise InputError(f"points: expected normalised view points of shape (N, 3), got {n.shape}")
        out = np.empty((len(n), BODY_FEATURE_DIM), np.float32)
        if not len(n):
            return out
        world = self.frame.camera_to_world(self.frame.normalized_to_camera(n))
        cp = self.query.closest_points(world)
        inside = self.query.inside(world)
        out[:, 0] = np.clip(np.where(inside, -cp.distance, cp.distance) / BODY_UNIT_M, -BODY_CLAMP, BODY_CLAMP)
        corners = self.faces[cp.triangle]  # (N, 3) vertex ids
        normal = np.einsum("nk,nkd->nd", cp.barycentric, self.vertex_normals[corners]) @ self.frame.R.T
        if self.frame.mirror:
            normal[:, 0] *= -1
        out[:, 1:4] = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        size = self.depth.shape[-1]
        px = np.clip(np.floor((n[:, :2] + 1) * (size / 2)).astype(np.int64), 0, size - 1)
        front, back = self.depth[0][px[:, 1], px[:, 0]], self.depth[1][px[:, 1], px[:, 0]]
        hit = np.isfinite(front)
        gaps = np.full((len(n), 2), -BODY_CLAMP, np.float64)
        gaps[hit, 0] = (n[hit, 2] - front[hit]) / self.unit
        gaps[hit, 1] = (back[hit] - n[hit, 2]) / self.unit
        out[:, 4:6] = np.clip(gaps, -BODY_CLAMP, BODY_CLAMP)
        return out
