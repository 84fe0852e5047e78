"""Headless CPU renderer: ray casting with open3d's ``RaycastingScene`` (no OpenGL).

One ray per pixel centre (see :mod:`recon.camera`), first hit only. Passes:

* ``mask``: (H, W) bool, True where a ray hits the mesh;
* ``depth``: (H, W) float32 camera-frame ``z`` of the hit in metres, 0 on background;
* ``normal``: (H, W, 3) float32 camera-frame unit normals interpolated from smooth
  (area-weighted) vertex normals, zeros on background (show as ``(n + 1) / 2``);
* ``albedo``: (H, W, 3) float32 in [0, 1], vertex colours interpolated (grey if none);
* ``rgb``: (H, W, 3) float32 in [0, 1], Lambertian shading of the albedo under a
  :class:`Lighting` (ambient + directional lights, or 2nd-order spherical harmonics),
  over a background (plain colour or an image).

Build a :class:`Renderer` once per mesh to render many views; :func:`render` is
the one-shot form.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import trimesh

from .camera import Camera
from .errors import InputError, require

__all__ = ["PASSES", "Lighting", "Renderer", "render", "normal_to_image", "area_weighted_vertex_normals"]

PASSES = ("mask", "depth", "normal", "albedo", "rgb")


@dataclass
class Lighting:
    """Lambertian lighting in world coordinates.

    ``ambient`` (3,) RGB; ``directions`` (K, 3) unit vectors *towards* the lights with
    ``colors`` (K, 3); or ``sh`` (9, 3): 2nd-order real spherical-harmonics irradiance
    coefficients (Ramamoorthi & Hanrahan), used instead of the lights when given."""

    ambient: np.ndarray = field(default_factory=lambda: np.full(3, 0.35))
    directions: np.ndarray = field(default_factory=lambda: np.array([[0.3, 0.6, 0.75]]))
    colors: np.ndarray = field(default_factory=lambda: np.full((1, 3), 0.75))
    sh: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        self.ambient = np.asarray(self.ambient, np.float64).reshape(3)
        self.directions = np.asarray(self.directions, np.float64).reshape(-1, 3)
        self.colors = np.asarray(self.colors, np.float64).reshape(-1, 3)
        if len(self.directions) != len(self.colors):
            raise InputError(
                f"lighting: {len(self.directions)} light directions but {len(self.colors)} colours"
            )
        norms = np.linalg.norm(self.directions, axis=1, keepdims=True)
        if (norms < 1e-12).any():
            raise InputError("lighting: light directions must be non-zero vectors")
        self.directions = self.directions / norms
        if self.sh is not None:
            self.sh = np.asarray(self.sh, np.float64).reshape(9, 3)

    @classmethod
    def random(cls, rng: np.random.Generator, *, use_sh: bool = False) -> "Lighting":
        """A plausible random light: one or two directional lights from the upper front
        hemisphere plus ambient, or random low-frequency SH."""
        if use_sh:
            sh = np.zeros((9, 3))
            sh[0] = rng.uniform(0.7, 1.1)
            sh[1:4] = rng.normal(0, 0.25, (3, 1)) * np.ones(3)
            sh[4:] = rng.normal(0, 0.08, (5, 1)) * np.ones(3)
            return cls(sh=sh)
        k = int(rng.integers(1, 3))
        az = rng.uniform(-np.pi, np.pi, k)
        el = rng.uniform(0.1, 1.2, k)
        dirs = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], 1)
        warm = rng.uniform(0.9, 1.1, (k, 3))
        return cls(
            ambient=np.full(3, rng.uniform(0.2, 0.45)),
            directions=dirs,
            colors=warm * rng.uniform(0.5, 0.9, (k, 1)) / k,
        )

    def irradiance(self, normals: np.ndarray) -> np.ndarray:
        """World normals (N, 3) → RGB irradiance (N, 3)."""
        if self.sh is not None:
            x, y, z = normals[:, 0], normals[:, 1], normals[:, 2]
            basis = np.stack(
                [np.ones_like(x), y, z, x, x * y, y * z, 3 * z**2 - 1, x * z, x**2 - y**2], 1
            )
            return np.clip(basis @ self.sh, 0, None)
        lam = np.clip(normals @ self.directions.T, 0, None)  # (N, K)
        return self.ambient + lam @ self.colors


def area_weighted_vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Smooth vertex normals (V, 3): the normalised sum of the adjacent faces' cross
    products (each face weighted by its area); unreferenced vertices get (0, 0, 1)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |cross| = 2 * area
    normals = np.zeros((len(vertices), 3))
    for k in range(3):
        for c in range(3):
            normals[:, c] += np.bincount(faces[:, k], weights=cross[:, c], minlength=len(vertices))
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, norm, out=np.tile([0.0, 0.0, 1.0], (len(vertices), 1)), where=norm > 0)


def normal_to_image(normal: np.ndarray, mask: np.ndarray, background: float = 1.0) -> np.ndarray:
    """Camera-frame normals (H, W, 3) → the usual ``(n + 1) / 2`` picture, float32 in
    [0, 1], ``background`` (white by default) where ``mask`` is False."""
    img = (normal + 1.0) / 2.0
    img[~mask] = background
    return img.astype(np.float32)


_RAY_CACHE: dict[bytes, np.ndarray] = {}


def _pixel_rays(camera: Camera) -> np.ndarray:
    """(H·W, 6) float32 rays of every pixel centre, cached per camera parameters (the
    same views are rendered for many meshes, e.g. prediction and GT in the metrics)."""
    key = json.dumps(camera.to_dict(), sort_keys=True).encode()
    rays = _RAY_CACHE.get(key)
    if rays is None:
        origins, dirs = camera.rays()
        rays = np.empty((len(origins), 6), np.float32)
        rays[:, :3], rays[:, 3:] = origins, dirs
        if len(_RAY_CACHE) >= 8:
            _RAY_CACHE.pop(next(iter(_RAY_CACHE)))
        _RAY_CACHE[key] = rays
        rays.setflags(write=False)
    return rays


class Renderer:
    """Ray-casting renderer for one triangle mesh (world metres)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise InputError("render: expected a non-empty triangle mesh (trimesh.Trimesh with faces)")
        v = np.asarray(mesh.vertices, np.float64)
        if not np.isfinite(v).all():
            raise InputError("render: mesh vertices contain NaN or inf")
        o3d = require("open3d", "rendering")
        self._o3d = o3d
        self.vertices = v
        self.faces = np.asarray(mesh.faces, np.int64)
        self.vertex_normals = area_weighted_vertex_normals(v, self.faces).astype(np.float32)
        colors = getattr(mesh.visual, "vertex_colors", None) if mesh.visual.kind == "vertex" else None
        self.vertex_albedo = (
            (np.asarray(colors, np.float32)[:, :3] / 255.0 if colors is not None else np.full((len(v), 3), 0.7, np.float32))
        )
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(self.faces.astype(np.uint32))
        )

    def render(
        self,
        camera: Camera,
        passes: Sequence[str] = ("mask", "depth", "normal"),
        *,
        lighting: Lighting | None = None,
        background: np.ndarray | Sequence[float] | None = None,
    ) -> dict[str, np.ndarray]:
        """Render ``passes`` (a subset of :data:`PASSES`) seen by ``camera``.

        ``background`` for ``rgb``: an RGB triple in [0, 1] or an (H, W, 3) image
        (default white)."""
        unknown = [p for p in passes if p not in PASSES]
        if unknown:
            raise InputError(f"render: unknown pass {unknown[0]!r}; expected some of {', '.join(PASSES)}")
        H, W = camera.height, camera.width
        rays = _pixel_rays(camera)
        hit = self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))
        t = hit["t_hit"].numpy()
        mask = np.isfinite(t)
        fg = np.flatnonzero(mask)
        out: dict[str, np.ndarray] = {}
        if "mask" in passes:
            out["mask"] = mask.reshape(H, W)
        if "depth" in passes:
            # camera z of origin + t·direction (origins lie on the camera's z = 0 plane
            # for orthographic cameras, at its centre for pinhole ones)
            zc = camera.R[2].astype(np.float32)
            depth = np.zeros(H * W, np.float32)
            depth[fg] = rays[fg, :3] @ zc + np.float32(camera.t[2]) + t[fg] * (rays[fg, 3:] @ zc)
            out["depth"] = depth.reshape(H, W)
        if any(p in passes for p in ("normal", "albedo", "rgb")):
            tri = self.faces[hit["primitive_ids"].numpy()[fg].astype(np.int64)]  # (M, 3)
            uv = hit["primitive_uvs"].numpy()[fg]
            # open3d's barycentrics: hit = (1 - u - v)·v0 + u·v1 + v·v2
            w0, w1, w2 = (1.0 - uv[:, 0] - uv[:, 1])[:, None], uv[:, :1], uv[:, 1:]

            def interp(attr: np.ndarray) -> np.ndarray:
                return w0 * attr[tri[:, 0]] + w1 * attr[tri[:, 1]] + w2 * attr[tri[:, 2]]

        world_n = None
        if "normal" in passes or "rgb" in passes:
            world_n = interp(self.vertex_normals)
            world_n /= np.clip(np.linalg.norm(world_n, axis=1, keepdims=True), 1e-12, None)
        if "normal" in passes:
            normal = np.zeros((H * W, 3), np.float32)
            normal[fg] = world_n @ camera.R.T.astype(np.float32)
            out["normal"] = normal.reshape(H, W, 3)
        albedo_fg = interp(self.vertex_albedo) if ("albedo" in passes or "rgb" in passes) else None
        if "albedo" in passes:
            albedo = np.zeros((H * W, 3), np.float32)
            albedo[fg] = albedo_fg
            out["albedo"] = albedo.reshape(H, W, 3)
        if "rgb" in passes:
            light = lighting or Lighting()
            bg = np.ones(3) if background is None else np.asarray(background, np.float64)
            if bg.shape == (3,):
                rgb = np.broadcast_to(bg, (H * W, 3)).astype(np.float32).copy()
            elif bg.shape == (H, W, 3):
                rgb = bg.reshape(H * W, 3).astype(np.float32).copy()
            else:
                raise InputError(f"render: background must be an RGB triple or an ({H}, {W}, 3) image, got {bg.shape}")
            rgb[fg] = np.clip(albedo_fg * light.irradiance(world_n.astype(np.float64)), 0, 1)
            out["rgb"] = rgb.reshape(H, W, 3)
        return out

    def back_normals(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """Normals (H, W, 3) of the *farthest* surface along each of ``camera``'s pixel
        rays, in the camera's frame, and its mask (H, W): PIFuHD's back normal map, for any
        camera (each ray is cast backwards from beyond the mesh)."""
        H, W = camera.height, camera.width
        rays = _pixel_rays(camera).copy()
        far = float(np.linalg.norm(self.vertices - rays[:1, :3], axis=1).max() + np.linalg.norm(
            self.vertices.max(0) - self.vertices.min(0)) + 1.0)
        rays[:, :3] += far * rays[:, 3:]
        rays[:, 3:] *= -1
        hit = self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))
        mask = np.isfinite(hit["t_hit"].numpy())
        fg = np.flatnonzero(mask)
        tri = self.faces[hit["primitive_ids"].numpy()[fg].astype(np.int64)]
        uv = hit["primitive_uvs"].numpy()[fg]
        n = ((1.0 - uv[:, 0] - uv[:, 1])[:, None] * self.vertex_normals[tri[:, 0]]
             + uv[:, :1] * self.vertex_normals[tri[:, 1]] + uv[:, 1:] * self.vertex_normals[tri[:, 2]])
        n /= np.clip(np.linalg.norm(n, axis=1, keepdims=True), 1e-12, None)
        normal = np.zeros((H * W, 3), np.float32)
        normal[fg] = n @ camera.R.T.astype(np.float32)
        return normal.reshape(H, W, 3), mask.reshape(H, W)


def render(mesh: trimesh.Trimesh, camera: Camera, passes: Sequence[str] = ("mask", "depth", "normal"), **kw):
    """One-shot :meth:`Renderer.render`."""
    return Renderer(mesh).render(camera, passes, **kw)
