"""Training rays from a multi-view video (:class:`recon.video_set.VideoSet`).

One item is one video frame: rays from every training view of it, so that a step
runs the sparse CNN once for the frame and supervises it from all sides. Per view,
``inside_fraction`` of the rays start at pixels inside the subject's mask, eroded by
``edge_px`` (Neural Body leaves a band around the mask edge out: masks are least
reliable there), the rest at pixels outside the mask, dilated by ``edge_px``, within
the projection of the body's box (rays elsewhere see nothing). Targets are the image
with the background set to black and the mask. A view whose mask is empty in a frame
(the subject left it) is left out of that frame and listed in ``skipped``; a frame
the subject left in every view is refused. Every draw comes from ``(seed, epoch,
index)``, so a resumed run sees the same rays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from recon.errors import InputError

__all__ = ["RayConfig", "VideoRays", "camera_rays", "body_box"]


@dataclass
class RayConfig:
    """How training rays are drawn."""

    rays_per_step: int = field(default=1024, metadata={"help": "rays per step, over all training views of one frame"})
    inside_fraction: float = field(default=0.5, metadata={"help": "share of rays from pixels inside the mask"})
    edge_px: int = field(default=5, metadata={"help": "leave out pixels within this many of the mask's edge"})
    box_margin_m: float = field(default=0.1, metadata={"help": "padding (m) of the body's box where rays are sampled"})

    def validate(self) -> None:
        if self.rays_per_step < 2:
            raise InputError(f"rays_per_step: expected at least 2, got {self.rays_per_step}")
        if not 0 < self.inside_fraction < 1:
            raise InputError(f"inside_fraction: expected a share in (0, 1), got {self.inside_fraction}")
        if self.edge_px < 0 or not self.box_margin_m >= 0:
            raise InputError(f"edge_px and box_margin_m: expected values >= 0, got {self.edge_px}, {self.box_margin_m}")


def body_box(vertices: np.ndarray, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned box (lo, hi) of world vertices (V, 3), padded by ``margin_m``."""
    return vertices.min(0) - margin_m, vertices.max(0) + margin_m


def camera_rays(camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rays (origins (N, 3), unit directions (N, 3)) through pixel coordinates
    (N, 2) of an undistorted image (pixel centres at integer + 0.5)."""
    K = np.asarray(camera.K, np.float64)
    xn = (pixels - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    d_cam = np.concatenate([xn, np.ones((len(xn), 1))], 1)
    R = np.asarray(camera.R, np.float64)
    d = d_cam @ R  # R^T d_cam
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(-R.T @ np.asarray(camera.t, np.float64), d.shape)
    return np.ascontiguousarray(o), d


class VideoRays:
    """Frames ``frames`` of ``video`` seen by its ``views``, as training items
    (``item(i, epoch)``; see the module doc): ``frame`` (the item's index, its
    appearance latent), ``vertices`` (V, 3) world, ``Rh``, ``Th`` (3,), and per ray
    ``origins``, ``directions`` (N, 3), ``rgb`` (N, 3), ``mask`` (N,), ``near``,
    ``far`` (N,) (the body box along the ray)."""

    def __init__(self, video, cfg: RayConfig, seed: int = 0) -> None:
        import cv2

        from neuralbody.render import ray_box

        cfg.validate()
        self.video, self.cfg, self.seed = video, cfg, int(seed)
        self._ray_box = ray_box
        self.frames = []
        self.skipped: list[dict] = []  # (frame, camera) pairs left out: the subject is not in that view
        k = np.ones((2 * cfg.edge_px + 1,) * 2, np.uint8)
        for f in video.frames:
            verts = video.vertices(f)
            Rh, Th = video.pose(f)
            lo, hi = body_box(verts, cfg.box_margin_m)
            views = []
            for v in video.views:
                cam = video.cameras[v]
                mask = video.mask(f, v)
                if not mask.any():  # the subject left this view: the frame trains on the others
                    self.skipped.append({"frame": f, "camera": v, "reason": "empty mask"})
                    continue
                rgb = video.image(f, v) * mask[..., None]
                inner = cv2.erode(mask.astype(np.uint8), k) > 0 if cfg.edge_px else mask
                outer = cv2.dilate(mask.astype(np.uint8), k) > 0 if cfg.edge_px else mask
                corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
                uv, depth = cam.project(corners)
                if (depth <= 0).any():
                    raise InputError(f"camera {v}: the body's box of frame {f} reaches behind it")
                (u0, v0), (u1, v1) = np.floor(uv.min(0)).astype(int), np.ceil(uv.max(0)).astype(int)
                in_box = np.zeros_like(mask)
                in_box[max(v0, 0):max(v1, 0), max(u0, 0):max(u1, 0)] = True
                views.append({"camera": cam, "rgb": rgb.astype(np.float32), "inside": np.flatnonzero(inner),
                              "outside": np.flatnonzero(in_box & ~outer), "width": mask.shape[1],
                              "mask": mask.ravel(), "silhouette": mask})
            if not views:
                raise InputError(f"frame {f}: the subject is outside every training camera ({video.views}: their masks "
                                 f"are empty); leave the frame out with --frames")
            self.frames.append({"vertices": verts, "Rh": Rh, "Th": Th, "lo": lo, "hi": hi, "views": views})

    def __len__(self) -> int:
        return len(self.frames)

    def hull(self, index: int, dilate_px: int):
        """The visual hull of item ``index``'s training masks (:class:`recon.visual_hull.MaskHull`),
        grown by ``dilate_px``; built once per item and size."""
        from recon.visual_hull import MaskHull

        cache = self.__dict__.setdefault("_hulls", {})
        if (index, dilate_px) not in cache:
            views = self.frames[index]["views"]
            cache[index, dilate_px] = MaskHull([v["camera"] for v in views], [v["silhouette"] for v in views],
                                               dilate_px)
        return cache[index, dilate_px]

    def item(self, index: int, epoch: int) -> dict:
        rng = np.random.default_rng([self.seed, epoch, index])
        fr = self.frames[index]
        per_view = max(2, self.cfg.rays_per_step // len(fr["views"]))
        n_in = int(round(per_view * self.cfg.inside_fraction))
        parts = []
        for view in fr["views"]:
            pick = [rng.choice(pool, size=n, replace=len(pool) < n) for pool, n in
                    ((view["inside"], n_in), (view["outside"], per_view - n_in)) if len(pool)]
            idx = np.concatenate(pick)
            px = np.stack([idx % view["width"], idx // view["width"]], 1) + 0.5
            o, d = camera_rays(view["camera"], px)
            rgb = view["rgb"].reshape(-1, 3)[idx]
            parts.append((o, d, rgb, view["mask"][idx].astype(np.float32)))
        o, d, rgb, mask = (torch.from_numpy(np.concatenate(p).astype(np.float32)) for p in zip(*parts))
        lo, hi = (torch.from_numpy(b.astype(np.float32)) for b in (fr["lo"], fr["hi"]))
        near, far, hit = self._ray_box(o, d, lo, hi)
        return {"frame": index, "vertices": torch.from_numpy(fr["vertices"]),
                "Rh": torch.from_numpy(fr["Rh"].astype(np.float32)), "Th": torch.from_numpy(fr["Th"].astype(np.float32)),
                "origins": o[hit], "directions": d[hit], "rgb": rgb[hit], "mask": mask[hit], "near": near[hit],
                "far": far[hit]}
