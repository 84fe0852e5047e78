"""A trained Neural Body model, ready to make one mesh per video frame.

``neuralbody.load(RUN/model.safetensors)`` gives a :class:`VideoReconstructor`; its
``field(video, frame)`` is a :class:`recon.pipeline.MethodField` in world metres (the
video's camera frame), so :func:`recon.pipeline.field_to_mesh` makes the mesh as for
every method. The density level of the surface is never a hand-picked constant:
:meth:`VideoReconstructor.calibrate_level` chooses, among candidate levels, the one
whose meshes' silhouettes best match the training masks (mean IoU), and the model
file carries it. An SDF model's surface is its zero level; calibration may move it by
a few millimetres the same way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from recon.errors import FieldError, InputError
from recon.pipeline import MethodField

from .field import NeuralBodyField
from .model import NeuralBody, rotation_matrix, to_body_frame

__all__ = ["VideoReconstructor", "load"]

#: Candidate density levels (per metre) tried by :meth:`VideoReconstructor.calibrate_level`.
CANDIDATE_LEVELS = (2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
#: Candidate signed-distance levels (m) for SDF models.
CANDIDATE_SDF_LEVELS = (-0.01, -0.005, 0.0, 0.005, 0.01)


@dataclass
class VideoReconstructor:
    model: NeuralBody
    info: dict

    @property
    def is_sdf(self) -> bool:
        return self.model.is_sdf

    @property
    def level_key(self) -> str:
        """Where ``info`` keeps the level: ``density_level`` or ``sdf_level``."""
        return "sdf_level" if self.is_sdf else "density_level"

    @property
    def level(self) -> float | None:
        """The calibrated density level (None until :meth:`calibrate_level` has run); for
        an SDF model the calibrated distance level, else 0 (its zero level set)."""
        v = self.info.get(self.level_key, 0.0 if self.is_sdf else None)
        return None if v is None else float(v)

    @property
    def band_m(self) -> float:
        return float(self.info.get("band_m", 0.1))

    @property
    def box_margin_m(self) -> float:
        """Padding of the body's box the model was trained in (rays are sampled there)."""
        return float(self.info.get("box_margin_m", self.band_m))

    def region(self, video, frame: int, body: torch.Tensor):
        """The frame's :class:`neuralbody.region.SampleRegion`, as in training: its kind
        (models from before the hull know only the band), the band around ``body``
        (V, 3) and the visual hull of the training cameras' masks of the frame."""
        from recon.visual_hull import MaskHull

        from .region import frame_region

        kind = self.info.get("region", "band")
        hull = None
        if kind == "band+hull":
            views = list(self.info.get("video_views", video.views))
            masks = [(video.cameras[v], video.mask(frame, v)) for v in views]
            masks = [(c, m) for c, m in masks if m.any()]  # views the subject left carve nothing
            if not masks:
                raise InputError(f"frame {frame}: the subject is outside every training camera ({views})")
            hull = MaskHull([c for c, _ in masks], [m for _, m in masks], int(self.info.get("hull_dilate_px", 0)))
        return frame_region(kind, body, self.band_m, hull)

    def frame_index(self, video, frame: int) -> int:
        """The model's latent index of video frame ``frame`` (its position in ``ims``)."""
        trained = list(self.info.get("video_frames", []))
        if frame not in trained:
            raise InputError(f"frame {frame}: the model was trained on frames {trained}; a frame it has not seen "
                             f"has no appearance latent")
        return trained.index(frame)

    def _latent(self, video, frame: int, latent_frame: int | None) -> tuple[int, int | None]:
        """``(latent index, cache key)``: a trained frame's own latent, its voxel sites
        kept; or, for a frame the model has not seen (a novel pose), trained frame
        ``latent_frame``'s latent over that frame's body, whose sites are not kept."""
        if latent_frame is None:
            index = self.frame_index(video, frame)
            return index, index
        return self.frame_index(video, latent_frame), None

    @torch.no_grad()
    def field(self, video, frame: int, level: float | None = None, *, latent_frame: int | None = None) -> MethodField:
        """Frame ``frame`` of ``video`` (a :class:`recon.video_set.VideoSet`) as a density
        field in world metres, with vertex colours seen from the training cameras.
        ``latent_frame``: mesh ``frame``'s body with that trained frame's appearance
        latent (Neural Body's novel-pose protocol; ``frame`` need not be trained)."""
        level = self.level if level is None else float(level)
        if self.is_sdf:
            if not abs(level) < self.band_m:
                raise InputError(f"level: expected a signed distance (m) within the band, |level| < {self.band_m}, "
                                 f"got {level}")
        elif level is None or not level > 0:
            raise InputError(f"level: expected a positive density level, got {level} (calibrate the model first: "
                             f"recon video calibrate)")
        t0 = time.perf_counter()
        index, key = self._latent(video, frame, latent_frame)
        verts = torch.from_numpy(video.vertices(frame))
        Rh, Th = (torch.from_numpy(a.astype(np.float32)) for a in video.pose(frame))
        R = rotation_matrix(Rh)
        body = (verts - Th) @ R
        volumes = self.model.encode(body, key)
        region = self.region(video, frame, body)
        reach = max(self.band_m, self.box_margin_m)
        lo, hi = verts.numpy().min(0) - reach, verts.numpy().max(0) + reach
        fld = NeuralBodyField(self.model, volumes, lambda p: to_body_frame(p, Rh, Th), region, lo, hi, level,
                              outside_m=self.band_m)
        centres = [-(np.asarray(c.R).T @ np.asarray(c.t)) for c in (video.cameras[v] for v in video.views)]

        def colours(vertices: np.ndarray) -> np.ndarray:
            """The mean of the colours seen from each training camera (RGBA uint8)."""
            pts = torch.from_numpy(np.asarray(vertices, np.float32))
            pb = to_body_frame(pts, Rh, Th)
            rgb = torch.zeros(len(pts), 3)
            with torch.no_grad():
                for c in centres:
                    d = torch.nn.functional.normalize(pts - torch.from_numpy(c.astype(np.float32)), dim=1) @ R
                    rgb += self.model.decode(volumes, pb, d, index)[1]
            rgb = (rgb / len(centres)).clamp(0, 1).numpy()
            return np.concatenate([(rgb * 255 + 0.5).astype(np.uint8), np.full((len(rgb), 1), 255, np.uint8)], 1)

        record = {"video": str(video.root), "video_frame": frame, self.level_key: level, "region": region.kind,
                  "band_m": self.band_m, "geometry": self.model.cfg.geometry}
        return MethodField(fld, colors=colours, frame="world (the video's cameras), metres", record=record,
                           seconds={"encode": time.perf_counter() - t0})

    @torch.no_grad()
    def render(self, video, frame: int, view: int, *, samples: int = 64, chunk: int = 4096,
               latent_frame: int | None = None) -> dict:
        """Render frame ``frame`` into camera ``view`` (any camera of ``video``, held out or
        not): ``rgb`` (H, W, 3) float32 over black, ``opacity`` (H, W), ``box`` (the pixel
        box (u0, v0, u1, v1) of the body's projected box; rays outside it see nothing).
        ``latent_frame`` as in :meth:`field`."""
        from .data import body_box, camera_rays
        from .render import composite, ray_box, sample_depths

        if not 0 <= view < len(video.cameras):
            raise InputError(f"view: expected a camera index in 0..{len(video.cameras) - 1}, got {view}")
        index, key = self._latent(video, frame, latent_frame)
        cam = video.cameras[view]
        verts = video.vertices(frame)
        Rh, Th = (torch.from_numpy(a.astype(np.float32)) for a in video.pose(frame))
        R = rotation_matrix(Rh)
        body = (torch.from_numpy(verts) - Th) @ R
        volumes = self.model.encode(body, key)
        region = self.region(video, frame, body)
        lo, hi = body_box(verts, self.box_margin_m)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        uv, _ = cam.project(corners)
        u0, v0 = np.clip(np.floor(uv.min(0)).astype(int), 0, [cam.width, cam.height])
        u1, v1 = np.clip(np.ceil(uv.max(0)).astype(int), 0, [cam.width, cam.height])
        rgb = np.zeros((cam.height, cam.width, 3), np.float32)
        opacity = np.zeros((cam.height, cam.width), np.float32)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        pix = np.stack([uu.ravel(), vv.ravel()], 1)
        lo_t, hi_t = torch.from_numpy(lo.astype(np.float32)), torch.from_numpy(hi.astype(np.float32))
        for s in range(0, len(pix), chunk):
            p = pix[s:s + chunk]
            o, d = (torch.from_numpy(a.astype(np.float32)) for a in camera_rays(cam, p + 0.5))
            near, far, hit = ray_box(o, d, lo_t, hi_t)
            if not hit.any():
                continue
            o, d, near, far, p = o[hit], d[hit], near[hit], far[hit], p[hit.numpy()]
            t = sample_depths(near, far, samples, stratified=False)
            world = (o[:, None] + t[..., None] * d[:, None]).reshape(-1, 3)
            pts = (world - Th) @ R
            dirs = (d @ R)[:, None].expand(-1, samples, -1).reshape(-1, 3)
            keep = region.contains(world, pts)
            sigma, colour = pts.new_zeros(len(pts)), pts.new_zeros(len(pts), 3)
            if keep.any():
                sigma[keep], colour[keep] = self.model.decode(volumes, pts[keep], dirs[keep], index)
            out = composite(sigma.reshape(t.shape), colour.reshape(*t.shape, 3), t, far)
            rgb[p[:, 1], p[:, 0]] = out.rgb.numpy()
            opacity[p[:, 1], p[:, 0]] = out.opacity.numpy()
        return {"rgb": rgb, "opacity": opacity, "box": (int(u0), int(v0), int(u1), int(v1))}

    def calibrate_level(self, video, frames: list[int], *, levels=None, resolution: int = 96) -> dict:
        """Choose the level whose meshes' silhouettes, rendered into the training cameras,
        best match the training masks (mean IoU over ``frames`` and views); sets
        :attr:`level` and returns the record (levels, IoUs, the choice). ``levels``
        default to :data:`CANDIDATE_LEVELS` (densities) or :data:`CANDIDATE_SDF_LEVELS`."""
        if levels is None:
            levels = CANDIDATE_SDF_LEVELS if self.is_sdf else CANDIDATE_LEVELS
        from recon.extract import ExtractConfig
        from recon.pipeline import field_to_mesh
        from recon.post import PostConfig
        from recon.render import Renderer

        rows = []
        for level in levels:
            ious = []
            for f in frames:
                try:
                    mesh = field_to_mesh(self.field(video, f, level), ExtractConfig(resolution=resolution, progress=False),
                                         PostConfig(keep_largest=True), colors=False).mesh
                except FieldError:  # no surface at this level (all inside or all outside)
                    mesh = None
                for v in video.views:
                    truth = video.mask(f, v)
                    if mesh is None or not len(mesh.faces):
                        ious.append(0.0)
                        continue
                    drawn = Renderer(mesh).render(video.cameras[v], ("mask",))["mask"]
                    union = (drawn | truth).sum()
                    ious.append(float((drawn & truth).sum() / union) if union else 0.0)
            rows.append({"level": float(level), "silhouette_iou": float(np.mean(ious))})
        best = max(rows, key=lambda r: r["silhouette_iou"])
        self.info[self.level_key] = best["level"]
        self.info["level_calibration"] = {"frames": list(frames), "views": list(video.views),
                                          "resolution": resolution, "rows": rows}
        return {"rows": rows, "best": best}

    def save(self, path: Path) -> Path:
        """Write the model file with its current info (the calibrated level with it)."""
        from .checkpoint import save_model

        return save_model(path, self.model, self.model.cfg, vertices=self.model.codes.num_embeddings,
                          frames=self.model.frame_latents.num_embeddings, info=self.info)


def load(checkpoint: str | Path, device: str | torch.device = "cpu") -> VideoReconstructor:
    from .checkpoint import load_model

    model, info = load_model(Path(checkpoint), device)
    return VideoReconstructor(model, info)
