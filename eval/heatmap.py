"""Per-vertex error heatmaps: a reconstruction coloured by its distance to the GT.

* :func:`heatmap_colours`: distances (m) -> uint8 RGBA through a matplotlib colour
  map, 0 cm at the bottom, ``max_cm`` (and above: clipped) at the top.
* :func:`heatmap_mesh` / :func:`write_heatmap`: the coloured mesh as PLY/GLB/OBJ (vertex
  colours, written by :func:`recon.io.write_mesh`), or a PNG: the coloured mesh rendered
  by :mod:`recon.render` from the normal-metric views (orthographic, yaw about +Y),
  shaded by a head light, with a colour bar in cm (matplotlib, Agg backend).

The distances are those of ``eval.metrics`` (unsigned point-to-triangle distance of
each prediction vertex to the GT surface), in the frame in which the prediction was
evaluated (units applied, aligned if alignment was asked for).
"""

from __future__ import annotations

import pathlib
from typing import Any, Sequence

import numpy as np
import trimesh

from recon.errors import InputError
from recon.io import MESH_SUFFIXES, atomic_output, check_output_path, write_mesh

__all__ = ["CMAP", "heatmap_colours", "heatmap_mesh", "write_heatmap", "render_heatmap"]

#: Colour map of every heatmap (perceptually uniform, colour-blind safe).
CMAP = "viridis"


def _distances(mesh: trimesh.Trimesh, distances_m: Any) -> np.ndarray:
    d = np.asarray(distances_m, np.float64).reshape(-1)
    if len(d) != len(mesh.vertices):
        raise InputError(
            f"heatmap: expected one distance per vertex ({len(mesh.vertices)}), found {len(d)}"
        )
    if not np.isfinite(d).all() or (d < 0).any():
        raise InputError("heatmap: expected finite, non-negative distances")
    return d


def heatmap_colours(distances_m: Any, max_cm: float = 2.0, cmap: str = CMAP) -> np.ndarray:
    """uint8 RGBA colours (N, 4) for distances in metres; ``max_cm`` maps to the top."""
    import matplotlib

    if not (max_cm > 0):
        raise InputError(f"heatmap max_cm: expected a positive number, got {max_cm}")
    x = np.clip(100.0 * np.asarray(distances_m, np.float64) / max_cm, 0.0, 1.0)
    rgba = matplotlib.colormaps[cmap](x)
    return np.round(255 * rgba).astype(np.uint8)


def heatmap_mesh(mesh: trimesh.Trimesh, distances_m: Any, max_cm: float = 2.0) -> trimesh.Trimesh:
    """A copy of ``mesh`` with vertex colours showing ``distances_m`` (one per vertex)."""
    d = _distances(mesh, distances_m)
    return trimesh.Trimesh(
        np.asarray(mesh.vertices, np.float64),
        np.asarray(mesh.faces, np.int64),
        vertex_colors=heatmap_colours(d, max_cm),
        process=False,
        validate=False,
    )


def render_heatmap(
    mesh: trimesh.Trimesh,
    distances_m: Any,
    *,
    max_cm: float = 2.0,
    views: Sequence[float] = (0.0, 90.0, 180.0, 270.0),
    resolution: int = 512,
) -> list[np.ndarray]:
    """(H, W, 3) float images of the coloured mesh, one per yaw in ``views``: framed on
    the mesh's bounding box (1.1 x its largest extent), white background, colours
    shaded by ``0.35 + 0.65 max(0, n . view direction)``."""
    from recon.camera import OrthographicCamera
    from recon.render import Renderer

    coloured = heatmap_mesh(mesh, distances_m, max_cm)
    used = np.zeros(len(coloured.vertices), bool)
    used[np.asarray(coloured.faces).ravel()] = True
    lo, hi = coloured.vertices[used].min(0), coloured.vertices[used].max(0)
    size = 1.1 * float((hi - lo).max())
    renderer = Renderer(coloured)
    images = []
    for yaw in views:
        cam = OrthographicCamera.turntable((lo + hi) / 2, size, yaw, resolution)
        maps = renderer.render(cam, passes=("mask", "normal", "albedo"))
        shade = 0.35 + 0.65 * np.clip(-maps["normal"][..., 2:3], 0.0, 1.0)  # camera looks along +z
        img = np.where(maps["mask"][..., None], maps["albedo"] * shade, 1.0)
        images.append(np.clip(img, 0.0, 1.0))
    return images


def _write_png(
    mesh: trimesh.Trimesh,
    distances_m: np.ndarray,
    path: pathlib.Path,
    *,
    max_cm: float,
    views: Sequence[float],
    force: bool,
    title: str | None,
    resolution: int,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    images = render_heatmap(mesh, distances_m, max_cm=max_cm, views=views, resolution=resolution)
    # crop all views to the same box around the foreground (plus a small margin)
    fg = np.any([(img < 0.999).any(axis=-1) for img in images], axis=0)
    if fg.any():
        rows, cols = np.flatnonzero(fg.any(axis=1)), np.flatnonzero(fg.any(axis=0))
        m = max(2, resolution // 50)
        r0, r1 = max(rows[0] - m, 0), min(rows[-1] + m + 1, fg.shape[0])
        c0, c1 = max(cols[0] - m, 0), min(cols[-1] + m + 1, fg.shape[1])
        images = [img[r0:r1, c0:c1] for img in images]
    aspect = images[0].shape[1] / images[0].shape[0]
    fig, axes = plt.subplots(
        1, len(images), figsize=(3.6 * max(aspect, 0.25) * len(images) + 1.4, 4.2), squeeze=False
    )
    for ax, img, yaw in zip(axes[0], images, views):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(f"yaw {yaw:g}°", fontsize=9)
        ax.axis("off")
    mappable = ScalarMappable(norm=Normalize(0.0, max_cm), cmap=CMAP)
    bar = fig.colorbar(mappable, ax=list(axes[0]), fraction=0.025, pad=0.02, extend="max")
    bar.set_label("distance to GT surface [cm]")
    d_cm = 100.0 * distances_m
    fig.suptitle(
        (title + "\n" if title else "")
        + f"per-vertex distance: mean {d_cm.mean():.3f} cm, max {d_cm.max():.3f} cm (scale clipped at {max_cm:g} cm)",
        fontsize=9,
    )
    with atomic_output(path, force=force, suffixes=(".png",)) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def write_heatmap(
    mesh: trimesh.Trimesh,
    distances_m: Any,
    path: Any,
    *,
    max_cm: float = 2.0,
    views: Sequence[float] = (0.0, 90.0, 180.0, 270.0),
    force: bool = False,
    title: str | None = None,
    resolution: int = 512,
) -> pathlib.Path:
    """Write the heatmap of ``mesh`` to ``path``: a coloured mesh (.ply/.glb/.obj) or a
    picture with a colour bar (.png). Atomic; refuses an existing file unless ``force``."""
    target = check_output_path(path, force=force, suffixes=(*MESH_SUFFIXES, ".png"))
    d = _distances(mesh, distances_m)
    if target.suffix.lower() == ".png":
        _write_png(mesh, d, target, max_cm=max_cm, views=views, force=force, title=title, resolution=resolution)
    else:
        write_mesh(heatmap_mesh(mesh, d, max_cm), target, force=force)
    return target
