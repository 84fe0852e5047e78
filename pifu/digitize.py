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
* without one: the image's own orthographic camera frame: origin at the image centre
  on the subject's centre plane, x right, y down (image axes), z away from the
  viewer, metres at a scale that makes the subject's mask box ``subject_size_m`` tall
  or wide (its larger side; default 1.7 m).

Depth carving. A model with depth maps (``PifuConfig.depth_maps``) predicts where
the subject begins and ends along each pixel's ray. With a depth margin, occupancy
is zero in front of the predicted front depth and behind the predicted back depth,
each widened by the margin: a single image leaves depth open, and a hedging network
grows thin sheets far in front of and behind the body (feet, hands), beyond what its
own depth maps allow. A model with ``depth_quantiles`` carves outside its lowest
front and highest back quantile, so a depth the image leaves open widens the
interval where it is open. The margin is calibrated with the level (``recon bench
level``) and carried by the checkpoint as ``extraction_depth_margin_m``.

Silhouette fill. The subject covers every pixel of its mask, so every ray through the
mask must cross the surface. A hedging network leaves some of those rays below the
level everywhere (a limb whose depth it cannot decide): the mesh then misses part of
the mask, and those parts carry a large share of the GT-to-reconstruction error. With
a fill fraction ``f``, each such ray's occupancy is scaled so that its surface lies
where the occupancy is at least ``f`` times the ray's maximum, i.e. at the depth the
network finds most likely. Rays that reach ``level / f`` are left as they are; points
outside the mask are never changed. The fraction is calibrated with the level and the
margin and carried by the checkpoint as ``extraction_silhouette_fill``.

The fill trusts the mask. A sloppy matte (GrabCut taking in background, a dilated
mask) has rays beside the body where the network finds little occupancy, and the fill
would grow surface on all of them. With a floor, a ray whose maximum does not exceed it
is not filled: the mask is taken to be wrong there. The floor is chosen on exact and
grown masks together (docs/PIFU.md "Stage 8") and carried as
``extraction_silhouette_fill_floor``.

Mirror average. The model was trained on left-right mirrored images too, so the
image's mirror is a second look at the same body; with ``mirror_average`` the field is
the mean of both answers (occupancy and depth maps). Measured on the held-out views it
gains nothing in Chamfer for 1.5x the time (docs/PIFU.md "Stage 10"), so it is off
unless the checkpoint carries ``extraction_mirror_average``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from recon.camera import OrthographicCamera
from recon.errors import InputError
from recon.field import Bounds, Field, FieldKind

from .config import PifuConfig
from .frame import ViewFrame
from .image import LoadedImage, crop_square, load_subject, subject_box, to_network_input
from .model import PixelAlignedIF

__all__ = ["PifuField", "PreparedImage", "Reconstructor", "prepare_image", "image_camera", "DEFAULT_SUBJECT_SIZE_M",
           "FILL_GRID", "FILL_DEPTHS"]

#: The assumed larger side of the subject's box (m) when no camera is given.
DEFAULT_SUBJECT_SIZE_M = 1.7

#: Silhouette fill: the ray maxima are taken on a FILL_GRID x FILL_GRID grid of pixel
#: centres over the network's crop (half its pixels for the small config: the fill is a
#: smooth gain, interpolated between them) ...
FILL_GRID = 128
#: ... at FILL_DEPTHS depths across the view cube (one sample per two cells of a 256^3
#: extraction; a peak between samples is underestimated, which only fills more).
FILL_DEPTHS = 128


def _check_depth_margin(depth_margin_m: float | None, model: PixelAlignedIF) -> float | None:
    """The margin to carve with (None: no carving; ``inf`` means none too)."""
    if depth_margin_m is None or depth_margin_m == float("inf"):
        return None
    if not depth_margin_m >= 0:
        raise InputError(f"depth_margin_m: expected a margin >= 0 m (or inf for no carving), got {depth_margin_m}")
    if model.depth_head is None:
        raise InputError(f"depth_margin_m {depth_margin_m}: this model ({model.cfg.name!r}) predicts no depth maps to "
                         f"carve with (expected no margin)")
    return float(depth_margin_m)


def _check_fill_floor(floor: float) -> float:
    if not 0 <= floor < 1:
        raise InputError(f"silhouette_fill_floor: expected an occupancy in [0, 1) below which a ray is not filled "
                         f"(0: fill every ray with some occupancy), got {floor}")
    return float(floor)


def _check_silhouette_fill(fill: float | None, mask) -> float | None:
    """The fill fraction to use (None: no fill; 0 means none too)."""
    if fill is None or fill == 0:
        return None
    if not 0 < fill <= 1:
        raise InputError(f"silhouette_fill: expected a fraction in (0, 1] of each ray's maximum (or 0 for no fill), "
                         f"got {fill}")
    if mask is None:
        raise InputError(f"silhouette_fill {fill}: the fill needs the subject's mask (expected mask=, an (S, S) array "
                         f"over the network's crop)")
    return float(fill)


class PifuField(Field):
    """Occupancy from a PIFu model for one encoded image, over the view cube in the
    image's camera frame (metres). Points outside the cube are outside; with
    ``depth_margin_m`` (a model with depth maps), so are points more than that margin
    in front of the predicted front depth or behind the predicted back depth. With
    ``silhouette_fill`` and ``mask`` (the subject's (S, S) mask over the network's
    crop), rays through the mask that stay below the level are filled, unless their
    maximum is at most ``silhouette_fill_floor`` (module doc)."""

    def __init__(self, model: PixelAlignedIF, maps: list[torch.Tensor], frame: ViewFrame, level: float = 0.5,
                 depth_margin_m: float | None = None, *, mask: np.ndarray | None = None,
                 silhouette_fill: float | None = None, silhouette_fill_floor: float = 0.0,
                 mirror_average: bool = False) -> None:
        lo, hi = frame.camera_bounds()
        if not 0.0 < level < 1.0:
            raise InputError(f"level: expected an occupancy level in (0, 1), got {level}")
        super().__init__(Bounds(tuple(lo), tuple(hi)), FieldKind.OCCUPANCY, level=level)
        self.model, self.maps, self.frame = model, maps, frame
        views = maps[0].shape[0]
        if views != (2 if mirror_average else 1):
            raise ValueError(f"maps: expected a batch of {2 if mirror_average else 1} encoded image(s) "
                             f"(mirror_average={mirror_average}), got {views}")
        self.mirror_average = mirror_average
        self.depth_margin_m = _check_depth_margin(depth_margin_m, model)
        self.device = maps[0].device
        a, b = frame.normalization()
        self._a = torch.tensor(a, dtype=torch.float32, device=self.device)
        self._b = torch.tensor(b, dtype=torch.float32, device=self.device)
        # normalised z is camera z times a[2] (> 0) plus an offset: the margin in those units
        self._margin = None if self.depth_margin_m is None else self.depth_margin_m * float(a[2])
        self.silhouette_fill = _check_silhouette_fill(silhouette_fill, mask)
        self.silhouette_fill_floor = _check_fill_floor(silhouette_fill_floor)
        self.fill_stats: dict | None = None
        self._gain = None if self.silhouette_fill is None else self._fill_gain(mask, self.silhouette_fill,
                                                                              self.silhouette_fill_floor)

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
        if self._margin is None:
            occ = self.model.query(self.maps, self._views(n)).float().mean(0)
        else:
            # the last stack's depths, looked up with the features the occupancy comes from
            occ, front, back = (t.float().mean(0) for t in self.model.query_with_depth(self.maps, self._views(n)))
            keep &= self._uncarved(n[:, 2], front, back)
        return torch.where(keep, occ, torch.zeros_like(occ))

    def _views(self, n: torch.Tensor) -> torch.Tensor:
        """Normalised points (N, D) as each encoded image sees them (V, N, D): the image
        itself and, with ``mirror_average``, its left-right mirror, where x is negated (pixel
        ``i`` of the mirror is pixel ``S - 1 - i`` of the image, exactly)."""
        if not self.mirror_average:
            return n[None]
        m = n.clone()
        m[:, 0] = -m[:, 0]
        return torch.stack([n, m])

    def _uncarved(self, z: torch.Tensor, front: torch.Tensor, back: torch.Tensor) -> torch.Tensor:
        """Whether normalised depths ``z`` lie inside the carving interval of the given
        predicted ``front`` and ``back`` depths (broadcast against ``z``)."""
        return (z >= front - self._margin) & (z <= back + self._margin)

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
            xy_rays = self._views(torch.stack([gx[iy, ix], gy[iy, ix]], -1).to(self.device))
            front, back = (t.float().mean(0).cpu() for t in self.model.depth_bounds(self.maps[-1], xy_rays))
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
        if cfg.projection == "orthographic" and not isinstance(camera, OrthographicCamera):
            raise InputError(
                f"camera: the model expects an orthographic camera (config projection={cfg.projection!r}), "
                f"got {type(camera).__name__}; weak perspective needs a model trained for it"
            )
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


@dataclass
class Reconstructor:
    """A loaded PIFu model, ready to digitize images (``load(checkpoint)``)."""

    model: PixelAlignedIF
    info: dict = field(default_factory=dict)

    @property
    def config(self) -> PifuConfig:
        return self.model.cfg

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    @property
    def level(self) -> float:
        """The occupancy level meshes are extracted at: the checkpoint's calibrated
        ``extraction_level`` (docs/PIFU.md) if it has one, else 0.5."""
        return float(self.info.get("extraction_level", 0.5))

    @property
    def depth_margin_m(self) -> float | None:
        """The depth margin (m) meshes are carved with (module docstring): the
        checkpoint's calibrated ``extraction_depth_margin_m`` if it has one, else None
        (no carving)."""
        m = self.info.get("extraction_depth_margin_m")
        return None if m is None else float(m)

    @property
    def silhouette_fill(self) -> float | None:
        """The silhouette fill fraction (module docstring): the checkpoint's calibrated
        ``extraction_silhouette_fill`` if it has one, else None (no fill)."""
        f = self.info.get("extraction_silhouette_fill")
        return None if f is None else float(f)

    @property
    def silhouette_fill_floor(self) -> float:
        """The occupancy a masked ray must exceed to be filled (module docstring): the
        checkpoint's ``extraction_silhouette_fill_floor`` if it has one, else 0."""
        return float(self.info.get("extraction_silhouette_fill_floor", 0.0))

    @property
    def mirror_average(self) -> bool:
        """Whether fields average the image with its left-right mirror (:meth:`field`):
        the checkpoint's ``extraction_mirror_average`` if it has one, else off."""
        return bool(self.info.get("extraction_mirror_average", False))

    @torch.no_grad()
    def field(self, prepared: PreparedImage, level: float | None = None,
              depth_margin_m: float | None = None, silhouette_fill: float | None = None,
              silhouette_fill_floor: float | None = None, mirror_average: bool | None = None) -> PifuField:
        """The occupancy field of one prepared image; ``level``, ``depth_margin_m``,
        ``silhouette_fill`` and ``silhouette_fill_floor`` default to :attr:`level`,
        :attr:`depth_margin_m` (``inf``: no carving), :attr:`silhouette_fill` (0: no fill)
        and :attr:`silhouette_fill_floor`. With ``mirror_average`` (default:
        :attr:`mirror_average`) the image's left-right mirror is encoded too, and the
        field is the mean of both occupancies, carved by the mean of both depth maps."""
        img = prepared.image[None].to(self.device)
        mirror_average = self.mirror_average if mirror_average is None else bool(mirror_average)
        if mirror_average:
            img = torch.cat([img, img.flip(-1)])
        if self.device.type == "cpu" and self.config.encoder.channels >= 64:  # as in training (pifu.train)
            img = img.contiguous(memory_format=torch.channels_last)
        maps = self.model.encode(img)
        return PifuField(self.model, maps, prepared.frame, self.level if level is None else level,
                         self.depth_margin_m if depth_margin_m is None else depth_margin_m, mask=prepared.mask,
                         silhouette_fill=self.silhouette_fill if silhouette_fill is None else silhouette_fill,
                         silhouette_fill_floor=(self.silhouette_fill_floor if silhouette_fill_floor is None
                                                else silhouette_fill_floor), mirror_average=mirror_average)

    def digitize(self, image: str | Path, mask: str | Path | np.ndarray | None = None, camera=None, *,
                 extract=None, post=None, colors: bool = True, subject_depth_m: float | None = None,
                 subject_size_m: float = DEFAULT_SUBJECT_SIZE_M, level: float | None = None,
                 depth_margin_m: float | None = None, silhouette_fill: float | None = None,
                 silhouette_fill_floor: float | None = None, segmentation_seed: str = "background",
                 mirror_average: bool | None = None):
        """Image file → (mesh in the world frame, record). ``mask``: a mask file, or an
        (H, W) array of the image's size (default: the image's alpha, else GrabCut seeded
        by ``segmentation_seed``; see :func:`pifu.image.load_subject`). ``extract``: an
        :class:`recon.extract.ExtractConfig` (default: adaptive, 256); ``post``: a
        :class:`recon.post.PostConfig` (default: keep the largest component); ``level``:
        the occupancy level (default: :attr:`level`); ``depth_margin_m``: the depth
        carving margin (default: :attr:`depth_margin_m`; ``inf``: no carving);
        ``silhouette_fill``: the fill fraction (default: :attr:`silhouette_fill`; 0: no
        fill); ``silhouette_fill_floor``: the occupancy a ray must exceed to be filled
        (default: :attr:`silhouette_fill_floor`); ``mirror_average``: average the field
        with that of the image's mirror (default: :attr:`mirror_average`; :meth:`field`). For a
        model with ``facing`` the record's ``facing`` holds where it believes the
        subject faces: a unit vector in the image camera's axes and a turntable yaw
        (``yaw_deg``; 0: facing the camera, ±180: its back to it)."""
        from recon.extract import ExtractConfig, Extractor
        from recon.post import PostConfig, postprocess

        t0 = time.perf_counter()
        loaded = load_subject(image, mask, segmentation_seed=segmentation_seed)
        prepared = prepare_image(loaded, self.config, camera, subject_depth_m=subject_depth_m,
                                 subject_size_m=subject_size_m)
        t_prep = time.perf_counter()
        fld = self.field(prepared, level, depth_margin_m, silhouette_fill, silhouette_fill_floor, mirror_average)
        t_enc = time.perf_counter()
        result = Extractor(extract or ExtractConfig(resolution=256)).extract(fld)
        t_ext = time.perf_counter()
        mesh = result.mesh
        mesh.vertices = prepared.frame.camera_to_world(mesh.vertices)
        mesh, report = postprocess(mesh, post or PostConfig(keep_largest=True))
        if colors and len(mesh.vertices):
            mesh.visual.vertex_colors = _image_colours(prepared, mesh.vertices)
        t_end = time.perf_counter()
        record = {
            "image": str(image),
            "mask_source": loaded.mask_source,
            "segmentation": loaded.segmentation,
            "notes": loaded.notes + report.notes,
            "frame": "camera world frame" if camera is not None else "image orthographic camera frame (x right, y down, z away; m)",
            "view_frame": prepared.frame.to_dict(),
            "level": fld.level,
            "depth_margin_m": fld.depth_margin_m,
            "silhouette_fill": fld.silhouette_fill,
            "silhouette_fill_floor": fld.silhouette_fill_floor,
            "fill": fld.fill_stats,
            "mirror_average": fld.mirror_average,
            "extraction": result.stats.to_dict(),
            "seconds": {"prepare": t_prep - t0, "encode": t_enc - t_prep, "extract": t_ext - t_enc,
                        "post": t_end - t_ext, "total": t_end - t0},
            "vertices": len(mesh.vertices),
            "faces": len(mesh.faces),
            "watertight": bool(mesh.is_watertight) if len(mesh.faces) else False,
        }
        facing = self.facing(fld)
        if facing is not None:
            record["facing"] = facing
        return mesh, record

    def facing(self, fld: PifuField) -> dict | None:
        """Where the model believes the subject of ``fld`` faces (a model with
        ``facing``; else None): ``camera_axes``, a unit vector in the image camera's
        axes, and ``yaw_deg``, the turntable yaw that would show it so (0: facing the
        camera, ±180: its back to it)."""
        facing = self.model.facings(fld.maps[-1:])
        if not facing:
            return None
        f = facing[0][0].detach().double().cpu().numpy()
        f = f * np.sign(fld.frame.normalization()[0])  # normalised view axes -> camera axes
        return {"camera_axes": (f / max(np.linalg.norm(f), 1e-12)).tolist(),
                "yaw_deg": float(np.degrees(np.arctan2(-f[0], -f[2])))}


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

    model, info = load_model(Path(checkpoint), device)
    return Reconstructor(model, info)
