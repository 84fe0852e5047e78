"""Single-image inference: image (+ mask, + camera) → :class:`recon.field.Field` → mesh.

Frames. The field lives in the camera frame of the input image (x right, y down,
z forward, metres), on a grid aligned with the image's pixels. The mesh is then
taken to a world frame:

* with a camera (``recon.camera`` JSON, e.g. the ``camera_<R>.json`` that
  ``recon synth single-image`` writes beside each render): that camera's world frame,
  so the mesh can be compared with the GT scan as it is. The subject's centre plane
  is taken at camera depth ``width / scale`` (where
  :meth:`~recon.camera.OrthographicCamera.turntable` puts its look-at point) unless
  ``subject_depth_m`` says otherwise;
* without one, by default (``frame="upright"``): a Y-up, right-handed frame in
  metres, so that any viewer shows the person standing: x to the image's right, y up,
  z towards the viewer (the subject faces +Z, as the synthetic scans do); the mask
  box's centre column at x = 0, its bottom edge (the feet) at y = 0, the subject's
  centre plane at z = 0. The scale makes the mask box ``subject_size_m`` tall or wide
  (its larger side; default 1.7 m);
* without one, with ``frame="image"``: the image's own orthographic camera frame:
  origin at the image centre on the subject's centre plane, x right, y down (image
  axes), z away from the viewer, metres at the same scale.

Depth carving. A model with depth maps (``PifuConfig.depth_maps``) predicts where
the subject begins and ends along each pixel's ray. With a depth margin, occupancy
is zero in front of the predicted front depth and behind the predicted back depth,
each widened by the margin (a soft edge, :data:`CARVE_EDGE_M` wide: a hard cut through
a sloping carve surface puts every vertex near a grid edge's middle and draws a
staircase of terraces): a single image leaves depth open, and a hedging network
grows thin sheets far in front of and behind the body (feet, hands), beyond what its
own depth maps allow. The margin is calibrated with the level (``recon calibrate``)
and carried by the model file's :class:`~pifu.config.InferenceConfig`.

Silhouette fill. The subject covers every pixel of its mask, so every ray through the
mask must cross the surface. A hedging network leaves some of those rays below the
level everywhere (a limb whose depth it cannot decide): the mesh then misses part of
the mask, and those parts carry a large share of the GT-to-reconstruction error. With
a fill fraction ``f``, each such ray's occupancy is scaled so that its surface lies
where the occupancy is at least ``f`` times the ray's maximum, i.e. at the depth the
network finds most likely. Rays that reach ``level / f`` are left as they are; points
outside the mask are never changed. The fraction is calibrated with the level and the
margin.

The fill trusts the mask. A sloppy matte (GrabCut taking in background, a dilated
mask) has rays beside the body where the network finds little occupancy, and the fill
would grow surface on all of them. With a floor, a ray whose maximum does not exceed it
is not filled: the mask is taken to be wrong there. The floor is chosen on exact and
grown masks together (``recon calibrate --mask-offset-px``).
"""

from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from recon.camera import OrthographicCamera
from recon.errors import InputError
from recon.field import Bounds, Field, FieldKind
from recon.image import MAX_IMAGE_PIXELS, LoadedImage, load_subject, write_mask
from recon.pipeline import MeshResult, MethodField, field_to_mesh, rigid_transform

from .body_features import BodyFeatures
from .config import InferenceConfig, PifuConfig
from .frame import ViewFrame
from .image import crop_square, subject_box, to_network_input
from .model import PixelAlignedIF

__all__ = ["PifuField", "PreparedImage", "Reconstructor", "prepare_image", "image_camera", "segmenter_of",
           "output_transform",
           "SEGMENTERS", "AUTO_AGREEMENT_IOU", "DEFAULT_SUBJECT_SIZE_M",
           "FILL_GRID", "FILL_DEPTHS", "CARVE_EDGE_M"]

#: Width (m) of the carve's soft edge: occupancy is multiplied by ``sigmoid(c / CARVE_EDGE_M)``
#: of the signed depth ``c`` into the carving interval (zero beyond ``-10`` widths), so
#: that extraction places the carved surface between grid samples (a few millimetres:
#: well below a 256³ voxel of a 2 m view, ~8 mm, and the calibrated margins, ~5 cm).
CARVE_EDGE_M = 0.002

#: The assumed larger side of the subject's box (m) when no camera is given.
DEFAULT_SUBJECT_SIZE_M = 1.7

#: Silhouette fill: the ray maxima are taken on a FILL_GRID x FILL_GRID grid of pixel
#: centres over the network's crop (half its pixels for the small config: the fill is a
#: smooth gain, interpolated between them) ...
FILL_GRID = 128
#: ... at FILL_DEPTHS depths across the view cube (one sample per two cells of a 256^3
#: extraction; a peak between samples is underestimated, which only fills more).
FILL_DEPTHS = 128


class PifuField(Field):
    """Occupancy from a PIFu model for one encoded image, over the view cube in the
    image's camera frame (metres). Points outside the cube are outside; with a depth
    margin (a model with depth maps), so are points more than that margin in front of
    the predicted front depth or behind the predicted back depth. With a silhouette
    fill and ``mask`` (the subject's (S, S) mask over the network's crop), rays through
    the mask that stay below the level are filled, unless their maximum is at most the
    fill floor (module doc)."""

    def __init__(self, model: PixelAlignedIF, maps: list[torch.Tensor], frame: ViewFrame,
                 inference: InferenceConfig | None = None, *, mask: np.ndarray | None = None,
                 body: BodyFeatures | None = None) -> None:
        inference = inference or InferenceConfig()
        inference.validate()
        reads_body = getattr(model.cfg, "body_features", False)  # a PIFuHD model's config has none
        if reads_body and body is None:
            raise InputError(f"body: this model ({model.cfg.name!r}) reads a body's features; expected a body fitted "
                             f"to the image (pifu.body_features.BodyFeatures)")
        if body is not None and not reads_body:
            raise InputError(f"body: this model ({model.cfg.name!r}) reads no body features (expected none)")
        self.body = body
        if inference.depth_margin_m is not None and model.depth_head is None:
            raise InputError(f"depth_margin_m {inference.depth_margin_m}: this model ({model.cfg.name!r}) predicts no "
                             f"depth maps to carve with (expected no margin)")
        if inference.silhouette_fill is not None and mask is None:
            raise InputError(f"silhouette_fill {inference.silhouette_fill}: the fill needs the subject's mask "
                             f"(expected mask=, an (S, S) array over the network's crop)")
        if model.batch_size(maps) != 1:
            raise ValueError(f"maps: expected the maps of one encoded image, got a batch of {model.batch_size(maps)}")
        lo, hi = frame.camera_bounds()
        super().__init__(Bounds(tuple(lo), tuple(hi)), FieldKind.OCCUPANCY, level=inference.level)
        self.model, self.maps, self.frame, self.inference = model, maps, frame, inference
        self.device = next(model.parameters()).device
        a, b = frame.normalization()
        self._a = torch.tensor(a, dtype=torch.float32, device=self.device)
        self._b = torch.tensor(b, dtype=torch.float32, device=self.device)
        # normalised z is camera z times a[2] (> 0) plus an offset: the margin in those units
        margin = inference.depth_margin_m
        self._margin = None if margin is None else margin * float(a[2])
        self._edge = CARVE_EDGE_M * float(a[2])
        self.fill_stats: dict | None = None
        self._gain = None
        if inference.silhouette_fill is not None:
            self._gain = self._fill_gain(mask, inference.silhouette_fill, inference.silhouette_fill_floor)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        n = points.to(self.device, torch.float32) * self._a + self._b
        occ = self.normalized_occupancy(n)
        if self._gain is None:
            return occ
        gain = torch.nn.functional.grid_sample(self._gain, n[None, None, :, :2], mode="bilinear",
                                               padding_mode="border", align_corners=False)[0, 0, 0]
        return (occ * gain).clamp(max=1.0)

    def normalized_occupancy(self, n: torch.Tensor) -> torch.Tensor:
        """Occupancy (N,) at normalised view points (N, 3), carved, before any fill."""
        keep = (n.abs() <= 1).all(1)
        body = {}  # a PIFuHD model's levels take no body argument
        if self.body is not None:
            body["body"] = torch.from_numpy(self.body.at(n.detach().cpu().numpy()))[None].to(n.device)
        if self._margin is None:
            occ = self.model.query(self.maps, n[None], **body).float()[0]
        else:
            # the last stack's depths, looked up with the features the occupancy comes from
            occ, front, back = (t.float()[0] for t in self.model.query_with_depth(self.maps, n[None], **body))
            c = self._carve_depth(n[:, 2], front, back)
            keep &= c > -10 * self._edge
            occ = occ * torch.sigmoid(c / self._edge)
        return torch.where(keep, occ, torch.zeros_like(occ))

    def _carve_depth(self, z: torch.Tensor, front: torch.Tensor, back: torch.Tensor) -> torch.Tensor:
        """Signed normalised depth of ``z`` into the carving interval of the predicted
        ``front`` and ``back`` depths (broadcast against ``z``): positive inside."""
        return torch.minimum(z - (front - self._margin), (back + self._margin) - z)

    def _uncarved(self, z: torch.Tensor, front: torch.Tensor, back: torch.Tensor) -> torch.Tensor:
        """Whether normalised depths ``z`` are not carved away entirely (inside the
        carving interval or its soft edge)."""
        return self._carve_depth(z, front, back) > -10 * self._edge

    @staticmethod
    def fill_grid() -> tuple[torch.Tensor, torch.Tensor]:
        """The normalised x, y (FILL_GRID,) of the fill grid's pixel centres and the
        depths z (FILL_DEPTHS,) its rays are sampled at."""
        xy = (torch.arange(FILL_GRID, dtype=torch.float32) + 0.5) * (2.0 / FILL_GRID) - 1.0
        return xy, torch.linspace(-1.0, 1.0, FILL_DEPTHS)

    @torch.no_grad()
    def ray_maxima(self, mask: np.ndarray, skip_carved: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """``(inside, ray_max)``, both (FILL_GRID, FILL_GRID): which rays of the fill grid
        pass through ``mask`` (S, S) bool over the network's crop, and the largest
        normalised occupancy along each (0 for the rays outside). With carving, the
        network is queried only at the samples inside each ray's carving interval (the
        rest are zero anyway: ``skip_carved=False``, the reference, queries them all)."""
        mask = np.asarray(mask)
        if mask.ndim != 2 or mask.shape[0] != mask.shape[1]:
            raise InputError(f"mask: expected a square (S, S) mask over the network's crop, got shape {mask.shape}")
        xy, zs = self.fill_grid()
        gy, gx = torch.meshgrid(xy, xy, indexing="ij")
        m = torch.from_numpy(mask.astype(np.float32))[None, None].to(self.device)
        grid = torch.stack([gx, gy], -1)[None].to(self.device)
        inside = torch.nn.functional.grid_sample(m, grid, mode="bilinear", align_corners=False)[0, 0].cpu() > 0.5
        iy, ix = torch.nonzero(inside, as_tuple=True)
        ray_max = torch.zeros(FILL_GRID, FILL_GRID)
        chunk = (1 << 18) // FILL_DEPTHS  # rays per batch: the extractor's default batch of points
        carve = skip_carved and self._margin is not None
        if carve:  # each ray's carving interval, from the depths the carve itself reads (normalized_occupancy)
            xy_rays = torch.stack([gx[iy, ix], gy[iy, ix]], -1).to(self.device)[None]
            front, back = (t.float()[0].cpu() for t in self.model.depth_bounds_of(self.maps, xy_rays))
        for s in range(0, len(iy), chunk):
            sy, sx = iy[s:s + chunk], ix[s:s + chunk]
            k = len(sy)
            n = torch.stack([gx[sy, sx][:, None].expand(k, FILL_DEPTHS), gy[sy, sx][:, None].expand(k, FILL_DEPTHS),
                             zs[None].expand(k, FILL_DEPTHS)], -1)
            occ = torch.zeros(k, FILL_DEPTHS)
            live = torch.ones(k, FILL_DEPTHS, dtype=torch.bool)
            if carve:
                live = self._uncarved(n[..., 2], front[s:s + chunk, None], back[s:s + chunk, None])
            if live.any():
                occ[live] = self.normalized_occupancy(n[live].to(self.device)).cpu()
            ray_max[sy, sx] = occ.max(1).values
        return inside, ray_max

    def _fill_gain(self, mask: np.ndarray, fill: float, floor: float = 0.0, skip_carved: bool = True) -> torch.Tensor:
        """The gain (1, 1, FILL_GRID, FILL_GRID) that fills the mask's rays (module doc):
        those whose maximum lies above ``floor`` and below ``level / fill``."""
        t0 = time.perf_counter()
        inside, ray_max = self.ray_maxima(mask, skip_carved)
        # a ray with no occupancy at all (carved away, or nothing there) has no depth to fill at;
        # one below the floor is taken for a mask that is wrong there
        low = inside & (ray_max < self.level / fill) & (ray_max > floor)
        gain = torch.ones(FILL_GRID, FILL_GRID)
        gain[low] = self.level / (fill * ray_max[low])
        self.fill_stats = {"mask_rays": int(inside.sum()), "filled_rays": int(low.sum()),
                           "empty_rays": int((inside & (ray_max <= 0)).sum()),
                           "below_floor_rays": int((inside & (ray_max > 0) & (ray_max <= floor)).sum()),
                           "seconds": time.perf_counter() - t0}
        return gain[None, None].to(self.device)


@dataclass
class PreparedImage:
    """What the network sees and how it relates to the input: ``image`` (3, S, S) in
    [-1, 1], ``frame`` (the cropped view frame), ``full_frame`` (the whole loaded image),
    ``camera`` (the world camera, or None for the image's own frame), the loaded input
    and ``mask`` (S, S) bool, the subject's mask over the crop."""

    image: torch.Tensor
    frame: ViewFrame
    full_frame: ViewFrame
    camera: object | None
    loaded: LoadedImage
    mask: np.ndarray

def image_camera(loaded: LoadedImage, subject_size_m: float) -> OrthographicCamera:
    """The image's own orthographic camera (see the module doc)."""
    if not subject_size_m > 0:
        raise InputError(f"subject_size_m: expected a positive size in metres, got {subject_size_m}")
    h, w = loaded.mask.shape
    _, _, side = subject_box(loaded.mask, 1.0)
    return OrthographicCamera(np.eye(3), np.zeros(3), side / subject_size_m, w / 2, h / 2, w, h)


#: Output frames without a camera (the module doc).
OUTPUT_FRAMES = ("upright", "image")


def upright_transform(loaded: LoadedImage, full_frame: ViewFrame) -> np.ndarray:
    """(4, 4): the image camera's frame (x right, y down, z away) → the upright frame:
    a half turn about x (y up, z towards the viewer), then the mask box's centre column
    to x = 0 and its bottom edge to y = 0."""
    rows, cols = np.flatnonzero(loaded.mask.any(1)), np.flatnonzero(loaded.mask.any(0))
    x_mid = ((cols[0] + cols[-1] + 1) / 2 - full_frame.cx) / full_frame.scale
    y_feet = (rows[-1] + 1 - full_frame.cy) / full_frame.scale
    return rigid_transform(np.diag([1.0, -1.0, -1.0]), np.array([-x_mid, y_feet, 0.0]))


def output_transform(prepared: PreparedImage, output_frame: str = "upright") -> tuple[np.ndarray, str]:
    """``(to_world (4, 4), frame name)``: the crop's camera metres → the output frame of
    a mesh (the module doc): the camera's world with a camera, else ``output_frame``."""
    if output_frame not in OUTPUT_FRAMES:
        raise InputError(f"output_frame: expected one of {list(OUTPUT_FRAMES)}, got {output_frame!r}")
    frame = prepared.frame
    # camera metres -> world: X = R^T (Xc - t)
    base = rigid_transform(frame.R.T, -frame.R.T @ frame.t)
    if prepared.camera is not None:
        return base, "camera world frame"
    if output_frame == "upright":
        return upright_transform(prepared.loaded, prepared.full_frame) @ base, \
            "upright (x right, y up, feet at y = 0, facing +Z; m)"
    return base, "image orthographic camera frame (x right, y down, z away; m)"


def prepare_image(loaded: LoadedImage, cfg: PifuConfig, camera=None, *, subject_depth_m: float | None = None,
                  subject_size_m: float = DEFAULT_SUBJECT_SIZE_M) -> PreparedImage:
    """Crop and scale the subject as in training (:func:`pifu.image.subject_box`)."""
    h, w = loaded.mask.shape
    if camera is None:
        cam = image_camera(loaded, subject_size_m)
        full = ViewFrame.from_camera(cam, z_center=0.0)
    else:
        ow, oh = loaded.original_size
        if (camera.width, camera.height) != (ow, oh):
            raise InputError(f"camera: made for a {camera.width}x{camera.height} image, but the image is {ow}x{oh}")
        if (w, h) != (ow, oh):  # the image was downscaled on loading: the camera follows
            camera = _scaled_camera(camera, w / ow)
        if not isinstance(camera, OrthographicCamera):
            # A perspective photo is taken as weak perspective: one scale, f / depth, for the
            # whole subject at its depth (pifu.frame). PIFu-style models assume a near-
            # orthographic view; at 2-4 m the depth extent of a body (~0.3 m) makes the
            # true scale vary by ~10 % front to back, which the mesh then carries.
            if getattr(camera, "distorted", False):
                raise InputError("camera: a distorted pinhole camera (D != 0); undistort the image first")
            if subject_depth_m is None:
                raise InputError("camera: a perspective (pinhole) camera needs the subject's depth: pass "
                                 "--subject-depth-m (its distance along the camera's axis, m)")
        full = ViewFrame.from_camera(camera, z_center=subject_depth_m)
    x0, y0, side = subject_box(loaded.mask, cfg.margin)
    S = cfg.image_size
    rgb = crop_square(loaded.rgb, x0, y0, side, S)
    mask = crop_square(loaded.mask.astype(np.float32), x0, y0, side, S) > 0.5
    return PreparedImage(to_network_input(rgb, mask), full.crop(x0, y0, side, S), full, camera, loaded, mask)


def _scaled_camera(camera, f: float):
    from dataclasses import replace

    if isinstance(camera, OrthographicCamera):
        return replace(camera, scale=camera.scale * f, cx=camera.cx * f, cy=camera.cy * f,
                       width=round(camera.width * f), height=round(camera.height * f))
    K = np.array(camera.K, np.float64)
    K[:2] *= f
    return replace(camera, K=K, width=round(camera.width * f), height=round(camera.height * f))


#: ``segmenter`` choices of :meth:`Reconstructor.field` (``recon digitize --segmenter``)
SEGMENTERS = ("auto", "learned", "grabcut")
#: ``auto`` keeps GrabCut's mask when the learned segmenter's agrees with it this well.
#: Chosen on the held-out views (docs/BENCHMARKS.md, "Masks"): from 0.7 to 0.9 it never
#: keeps GrabCut on a photo-like view (0.6 kept one, a worse one); 0.7 keeps it on 77 of
#: the 80 clean views (mean IoU 0.985, GrabCut alone 0.993).
AUTO_AGREEMENT_IOU = 0.7


def segmenter_of(name: str, weights: str | Path | None = None):
    """The ``segment`` callable :func:`recon.image.load_subject` runs on an image that
    comes without a mask. ``learned``: :mod:`pifu.segmenter` (loaded on first use, once
    per process); ``grabcut``: :func:`recon.segment.segment_person`; ``auto``: both,
    and GrabCut's mask where the learned one agrees with it (IoU at least
    :data:`AUTO_AGREEMENT_IOU`: its edges follow the image more closely), else the
    learned one (GrabCut has taken clutter for the person)."""
    from recon.segment import segment_person

    if name not in SEGMENTERS:
        raise InputError(f"segmenter: expected one of {list(SEGMENTERS)}, got {name!r}")
    if weights is not None and name == "grabcut":
        raise InputError(f"segmenter_weights: GrabCut has no weights, got {weights} with --segmenter grabcut")
    if name == "grabcut":
        return segment_person

    def learned(rgb: np.ndarray):
        from .segmenter import segment_with, shipped_segmenter

        return segment_with(shipped_segmenter(None if weights is None else Path(weights)), rgb)

    if name == "learned":
        return learned

    def auto(rgb: np.ndarray):
        from .segmenter import mask_iou

        net, cut = learned(rgb), segment_person(rgb)
        agreement = mask_iou(net.mask, cut.mask)
        if agreement >= AUTO_AGREEMENT_IOU:
            cut.chosen_by = f"which the learned segmenter's mask agrees with (IoU {agreement:.2f}; --segmenter auto)"
            return cut
        net.chosen_by = (f"as GrabCut's mask disagrees with it (IoU {agreement:.2f} < {AUTO_AGREEMENT_IOU:g}: "
                         "clutter taken for the person; --segmenter auto)")
        return net

    return auto


@dataclass
class Reconstructor:
    """A loaded PIFu model, ready to digitize images (``pifu.load(checkpoint)``).
    ``inference`` is the model file's :class:`~pifu.config.InferenceConfig`, the
    default of every call; ``info`` its training and calibration record."""

    model: PixelAlignedIF
    inference: InferenceConfig
    info: dict

    @property
    def config(self) -> PifuConfig:
        return self.model.cfg

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def settings(self, **overrides) -> InferenceConfig:
        """:attr:`inference` with the given overrides (None: keep; ``depth_margin_m=inf``
        and ``silhouette_fill=0``: none)."""
        return self.inference.with_overrides(**overrides)

    def prepare(self, loaded: LoadedImage, camera=None, *, subject_depth_m: float | None = None,
                subject_size_m: float = DEFAULT_SUBJECT_SIZE_M) -> PreparedImage:
        """The crop the network sees (:func:`prepare_image` at the model's input size)."""
        return prepare_image(loaded, self.config, camera, subject_depth_m=subject_depth_m,
                             subject_size_m=subject_size_m)

    @functools.cached_property
    def normal_net(self):
        """The normal net a model with normal maps reads (the shipped one; loaded on first use)."""
        from .normals_training import load_normal_net

        return load_normal_net(None, self.device)[0]

    def normals_of(self, prepared: PreparedImage, image: torch.Tensor, size: int, normal_maps=None) -> torch.Tensor:
        """Front and back normals (1, 6, size, size) over the crop: ``normal_maps(frame,
        size)`` (an array, e.g. a scan's true normals) when given, else the normal net's
        prediction from ``image`` (1, 3, size, size) and the crop's mask."""
        if normal_maps is not None:
            n = np.asarray(normal_maps(prepared.frame, size), np.float32)
            if n.shape != (6, size, size):
                raise InputError(f"normal_maps: expected (6, {size}, {size}) front and back normals, got {n.shape}")
            return torch.from_numpy(n)[None].to(self.device)
        m = torch.from_numpy(np.ascontiguousarray(prepared.mask))[None].to(self.device)
        if m.shape[-1] != size:
            m = torch.nn.functional.interpolate(m[:, None].float(), size=(size, size), mode="area")[:, 0] > 0.5
        return self.normal_net.predict(image, m)

    @torch.no_grad()
    def encode(self, prepared: PreparedImage, inference: InferenceConfig | None = None, *,
               normal_maps=None, body=None) -> PifuField:
        """The occupancy field of one prepared image, in its camera frame. A model with
        normal maps reads ``normal_maps`` (:meth:`normals_of`) or the normal net's; a
        model with body features reads ``body``, ``(vertices (V, 3), faces (F, 3))`` of a
        body in the image camera's world frame (metres)."""
        img = prepared.image[None].to(self.device)
        if self.config.normal_maps:
            img = torch.cat([img, self.normals_of(prepared, img, self.config.image_size, normal_maps)], 1)
        if self.device.type == "cpu" and self.config.encoder.channels >= 64:  # as in training (pifu.training)
            img = img.contiguous(memory_format=torch.channels_last)
        features = None if body is None else BodyFeatures(body[0], body[1], prepared.frame)
        return PifuField(self.model, self.model.encode(img), prepared.frame, inference or self.inference,
                         mask=prepared.mask, body=features)

    def save(self, path: Path, *, inference: InferenceConfig | None = None, info: dict | None = None) -> Path:
        """Write this model with other inference settings or info (``recon calibrate``)."""
        from .checkpoint import save_model

        return save_model(path, self.model, self.config, inference=inference or self.inference,
                          info=self.info if info is None else info)

    def field(self, image: str | Path, mask: str | Path | np.ndarray | None = None, camera=None, *,
              subject_depth_m: float | None = None, subject_size_m: float = DEFAULT_SUBJECT_SIZE_M,
              max_image_pixels: int | None = MAX_IMAGE_PIXELS, output_frame: str = "upright",
              save_mask: str | Path | None = None, segmenter: str = "auto",
              segmenter_weights: str | Path | None = None, normal_maps=None, body=None, **overrides) -> MethodField:
        """Image file → the field with its world transform and vertex colours, for
        :func:`recon.pipeline.field_to_mesh`. ``mask``: a mask file, or an (H, W) array of
        the image's size (default: the image's alpha, else GrabCut; see
        :func:`recon.image.load_subject`; files whose header claims more than
        ``max_image_pixels`` are refused). ``output_frame``: without a camera, "upright"
        or "image" (the module doc). ``save_mask``: write the mask used there (PNG at the
        file's size; rewritten if it exists). ``segmenter``: how an image without a mask
        or matte is segmented (:func:`segmenter_of`; ``segmenter_weights``: the learned
        segmenter's file, default the shipped one). ``normal_maps``: for a model with
        normal maps, ``(frame, size) -> (6, size, size)`` normals to read instead of the
        normal net's (:meth:`normals_of`; a benchmark's upper bound). ``body``: for a
        model with body features, ``(vertices (V, 3), faces (F, 3))`` of the body in the
        image camera's world frame, or a callable ``prepared -> (vertices, faces)``
        (:mod:`pifu.guided` fits one). ``overrides``: :meth:`settings`."""
        if output_frame not in OUTPUT_FRAMES:
            raise InputError(f"output_frame: expected one of {list(OUTPUT_FRAMES)}, got {output_frame!r}")
        inference = self.settings(**overrides)
        t0 = time.perf_counter()
        loaded = load_subject(image, mask, max_pixels=max_image_pixels, segment=segmenter_of(segmenter, segmenter_weights))
        if save_mask is not None:
            write_mask(loaded.mask, save_mask, loaded.original_size, force=True)
            loaded.notes.append(f"image {image}: the mask used is saved in {save_mask}")
        prepared = self.prepare(loaded, camera, subject_depth_m=subject_depth_m, subject_size_m=subject_size_m)
        t_prep = time.perf_counter()
        if callable(body):
            body = body(prepared)
        t_body = time.perf_counter()
        fld = self.encode(prepared, inference, normal_maps=normal_maps, body=body)
        t_enc = time.perf_counter()
        frame = prepared.frame
        base = rigid_transform(frame.R.T, -frame.R.T @ frame.t)
        to_world, frame_name = output_transform(prepared, output_frame)
        from_world = base @ np.linalg.inv(to_world)  # output frame -> the image camera's world
        record = {
            "image": str(image),
            "mask_source": loaded.mask_source,
            "segmentation": loaded.segmentation,
            "view_frame": frame.to_dict(),
            "inference": asdict(inference),
            "fill": fld.fill_stats,
        }
        if self.model.cfg.normal_maps:
            record["normal_maps"] = "given" if normal_maps is not None else "predicted by the normal net"
        return MethodField(
            fld, to_world=to_world,
            # the colours are looked up in the image camera's own world frame
            colors=lambda vertices: _image_colours(prepared, vertices @ from_world[:3, :3].T + from_world[:3, 3]),
            frame=frame_name, record=record, notes=list(loaded.notes),
            seconds={"prepare": t_prep - t0, **({"body": t_body - t_prep} if body is not None else {}),
                     "encode": t_enc - t_body})

    def digitize(self, image: str | Path, mask: str | Path | np.ndarray | None = None, camera=None, *,
                 extract=None, post=None, colors: bool = True, subject_depth_m: float | None = None,
                 subject_size_m: float = DEFAULT_SUBJECT_SIZE_M, normal_maps=None, body=None, **overrides) -> MeshResult:
        """Image file → mesh in the world frame and its record, through the shared
        pipeline (:func:`recon.pipeline.field_to_mesh`). ``extract``: an
        :class:`recon.extract.ExtractConfig` (default: adaptive, 256); ``post``: a
        :class:`recon.post.PostConfig` (default: :func:`recon.post.digitize_post`, specks dropped)."""
        from recon.extract import ExtractConfig
        from recon.post import PostConfig

        source = self.field(image, mask, camera, subject_depth_m=subject_depth_m, subject_size_m=subject_size_m,
                            normal_maps=normal_maps, body=body, **overrides)
        from recon.post import digitize_post

        return field_to_mesh(source, extract or ExtractConfig(resolution=256), post or digitize_post(),
                             colors=colors)


def _image_colours(prepared: PreparedImage, vertices: np.ndarray) -> np.ndarray:
    """RGBA uint8 per vertex: the input image's colour where the vertex projects (a
    front projection, so the back takes the colour of the front)."""
    from scipy.ndimage import map_coordinates

    uv = prepared.full_frame.pixels(vertices)
    rgb = prepared.loaded.rgb
    # bilinear at pixel-centre coordinates (pixel i's centre is at i + 0.5)
    coords = np.stack([uv[:, 1] - 0.5, uv[:, 0] - 0.5])
    col = np.stack([map_coordinates(rgb[..., c], coords, order=1, mode="nearest") for c in range(3)], 1)
    return np.concatenate([(np.clip(col, 0, 1) * 255 + 0.5).astype(np.uint8), np.full((len(col), 1), 255, np.uint8)], 1)


def load(checkpoint: str | Path, device: str | torch.device = "cpu") -> Reconstructor:
    """A :class:`Reconstructor` from a ``model.safetensors`` file (see :mod:`pifu.checkpoint`)."""
    from .checkpoint import load_model

    model, inference, info = load_model(Path(checkpoint), device)
    return Reconstructor(model, inference, info)
