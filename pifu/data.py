"""Training data: occupancy samples around synthetic scans, seen through their views.

Per scan, :func:`occupancy_samples` draws points on the surface perturbed by Gaussian
noise (one share per ``sigmas_m``, in metres) plus uniform points in a box around the
scan, labels them inside/outside by libigl's fast winding number, and caches them
(``<scan>/cache/pifu_samples_<key>.npz``, written atomically; the key hashes every
parameter, so a changed setting never reads a stale cache). :func:`hull_samples`
adds, when asked (``hull_fraction``), uniform points in the scan's own box, of which
each view keeps those inside its silhouette: the visual hull, where one image leaves
depth open and PIFu's sampling (surface and view-cube points) supervises little.
The column share (``column_fraction``) keeps, of the cached view-cube points, those
inside the silhouette over the cube's whole depth: the columns in front of and
behind the body, beyond the scan's box, where a hedging network grows sheets.

:class:`SingleImageDataset` reads a single-image set (``recon synth single-image``)
and yields, per view: the cropped, augmented image the network sees and points in
that view's normalised coordinates with their labels, balanced half inside, half
outside. Every random choice comes from ``(seed, epoch, index)``, so a run and its
resumption see the same data. With ``depth_map_size`` it also yields the view's true
front and back depth maps at that resolution (:func:`depth_maps`), the targets of
the model's depth maps (``PifuConfig.depth_maps``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from recon.camera import OrthographicCamera
from recon.errors import InputError
from recon.meshquery import MeshQuery
from recon.single_image_set import SetView, list_views

from .frame import ViewFrame
from .image import crop_square, subject_box, to_network_input

if TYPE_CHECKING:
    from .body_data import BodyNoiseConfig

__all__ = ["SamplingConfig", "AugmentConfig", "occupancy_samples", "hull_samples", "depth_maps", "front_back_maps",
           "SingleImageDataset"]


@dataclass
class SamplingConfig:
    """Where occupancy is supervised."""

    points_per_view: int = field(default=5000, metadata={"help": "points per training image (PIFu: 5000)"})
    sigmas_m: tuple[float, ...] = field(
        default=(0.05,),
        metadata={"help": "std. devs (m) of the Gaussian offsets from the surface, one equal share each (PIFu: 0.05)"},
    )
    uniform_fraction: float = field(
        default=1 / 16, metadata={"help": "share of points drawn uniformly in the view cube (PIFu: 1/16)"}
    )
    hull_fraction: float = field(
        default=0.0,
        metadata={"help": "share of points drawn uniformly in the scan's box among those that project inside the "
                          "view's silhouette: the depth the image cannot show (0: PIFu's sampling)"},
    )
    hull_pad_m: float = field(default=0.05, metadata={"help": "padding (m) of the scan's box for --hull-fraction"})
    column_fraction: float = field(
        default=0.0,
        metadata={"help": "share of points drawn uniformly in the view cube among those that project inside the "
                          "view's silhouette, over the cube's whole depth: where spurious sheets grow in front of and "
                          "behind the body, beyond the scan's box (0: none)"},
    )
    balance: bool = field(default=True, metadata={"help": "draw half the points inside and half outside"})
    cache_points: int = field(default=200_000, metadata={"help": "cached surface points per scan and sigma"})
    sample_seed: int = field(default=0, metadata={"help": "seed of the cached samples"})

    def validate(self) -> None:
        if self.points_per_view < 2:
            raise InputError(f"points_per_view: expected at least 2, got {self.points_per_view}")
        if not self.sigmas_m or any(not s > 0 for s in self.sigmas_m):
            raise InputError(f"sigmas_m: expected positive standard deviations in metres, got {list(self.sigmas_m)}")
        if not 0 <= self.uniform_fraction < 1:
            raise InputError(f"uniform_fraction: expected a share in [0, 1), got {self.uniform_fraction}")
        if not 0 <= self.hull_fraction < 1 or not self.uniform_fraction + self.hull_fraction < 1:
            raise InputError(
                f"hull_fraction: expected a share in [0, 1) leaving room for surface points beside uniform_fraction "
                f"{self.uniform_fraction}, got {self.hull_fraction}"
            )
        if not 0 <= self.column_fraction < 1 or not self.uniform_fraction + self.hull_fraction + self.column_fraction < 1:
            raise InputError(
                f"column_fraction: expected a share in [0, 1) leaving room for surface points beside uniform_fraction "
                f"{self.uniform_fraction} and hull_fraction {self.hull_fraction}, got {self.column_fraction}"
            )
        if not self.hull_pad_m >= 0:
            raise InputError(f"hull_pad_m: expected a padding >= 0 m, got {self.hull_pad_m}")

    def cache_key(self) -> str:
        d = {"sigmas_m": list(self.sigmas_m), "cache_points": self.cache_points, "seed": self.sample_seed, "v": 1}
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]

    def hull_cache_key(self) -> str:
        d = {"pad_m": self.hull_pad_m, "cache_points": self.cache_points, "seed": self.sample_seed, "v": 1}
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


@dataclass
class AugmentConfig:
    """Image and frame augmentation (the camera always follows the pixels)."""

    scale_range: tuple[float, float] = field(default=(0.9, 1.1), metadata={"help": "random zoom of the crop"})
    shift_fraction: float = field(default=0.05, metadata={"help": "random shift, as a fraction of the crop side"})
    flip: bool = field(default=True, metadata={"help": "mirror half the images left-right"})
    jitter: float = field(default=0.2, metadata={"help": "brightness/contrast/saturation jitter amplitude"})
    hue: float = field(default=0.05, metadata={"help": "hue jitter amplitude (fraction of a turn)"})
    blur_probability: float = field(default=0.2, metadata={"help": "share of images blurred"})
    blur_sigma_px: float = field(default=1.5, metadata={"help": "largest blur (pixels of the network input)"})
    background_probability: float = field(
        default=0.5, metadata={"help": "share of images composited over a new random background"}
    )
    mask_jitter_px: int = field(default=2, metadata={"help": "largest dilation/erosion of the input mask (pixels)"})

    @classmethod
    def none(cls) -> "AugmentConfig":
        return cls((1.0, 1.0), 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0)


# ----------------------------------------------------------------------------- samples


def occupancy_samples(scan_dir: Path, cfg: SamplingConfig) -> dict[str, np.ndarray]:
    """Cached labelled samples of one scan: ``surface`` (S, K, 3) float32 per sigma,
    ``surface_inside`` (S, K) bool, ``uniform`` (U, 3), ``uniform_inside`` (U,), in the
    scan's world frame (metres)."""
    import trimesh

    path = Path(scan_dir) / "cache" / f"pifu_samples_{cfg.cache_key()}.npz"
    cached = _read_cache(path)
    if cached is not None:
        return cached
    mesh, V, F, rng = _scan_for_sampling(Path(scan_dir), cfg.sample_seed)
    lo, hi = mesh.bounds
    center, extent = (lo + hi) / 2, float((hi - lo).max())
    surface = []
    for k, sigma in enumerate(cfg.sigmas_m):
        pts, _ = trimesh.sample.sample_surface(mesh, cfg.cache_points, seed=int(rng.integers(2**31)))
        surface.append(pts + rng.normal(0, sigma, pts.shape))
    surface = np.stack(surface)
    # uniform points in a box holding every view cube a turntable camera can frame
    # (a vertical cylinder of radius side/sqrt 2 around the centre), side = 1.3 x extent
    half = 0.65 * extent * np.array([np.sqrt(2), 1.0, np.sqrt(2)])
    uniform = center + rng.uniform(-1, 1, (cfg.cache_points // 4, 3)) * half
    q = np.concatenate([surface.reshape(-1, 3), uniform])
    inside = MeshQuery(V, F, name=str(scan_dir)).inside(q)
    out = {
        "surface": surface.astype(np.float32),
        "surface_inside": inside[: surface.shape[0] * surface.shape[1]].reshape(surface.shape[:2]),
        "uniform": uniform.astype(np.float32),
        "uniform_inside": inside[surface.shape[0] * surface.shape[1]:],
    }
    _write_cache(path, out)
    return out


def hull_samples(scan_dir: Path, cfg: SamplingConfig) -> dict[str, np.ndarray]:
    """Cached labelled points uniform in the scan's bounding box padded by ``hull_pad_m``:
    ``points`` (H, 3) float32 world metres, ``inside`` (H,) bool. Per view, the dataset
    keeps those that project inside the silhouette (the visual hull), where a single
    image leaves depth open. A separate cache, so PIFu's samples keep their key."""
    path = Path(scan_dir) / "cache" / f"pifu_hull_{cfg.hull_cache_key()}.npz"
    cached = _read_cache(path)
    if cached is not None:
        return cached
    mesh, V, F, rng = _scan_for_sampling(Path(scan_dir), cfg.sample_seed, stream=1)
    lo, hi = mesh.bounds[0] - cfg.hull_pad_m, mesh.bounds[1] + cfg.hull_pad_m
    pts = rng.uniform(lo, hi, (cfg.cache_points // 2, 3))
    out = {"points": pts.astype(np.float32), "inside": MeshQuery(V, F, name=str(scan_dir)).inside(pts)}
    _write_cache(path, out)
    return out


def _in_silhouette(points: np.ndarray, silhouette: np.ndarray) -> np.ndarray:
    """(N,) bool: which normalised view points (N, 3) lie in the view cube and project
    inside ``silhouette`` (S, S) bool (the image as the network sees it)."""
    px = np.floor((points[:, :2] + 1) * (silhouette.shape[0] / 2)).astype(np.int64)
    ok = (np.abs(points) <= 1).all(1) & (px >= 0).all(1) & (px < silhouette.shape[0]).all(1)
    ok[ok] = silhouette[px[ok, 1], px[ok, 0]]
    return ok


def front_back_maps(query: MeshQuery, frame: ViewFrame, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``(depth (2, size, size), normals (6, size, size))`` float32 of a scan seen in
    ``frame``, along the ray through each pixel centre of a ``size``² grid over the
    frame's image (so also a cropped or mirrored one): the normalised z of the first
    and of the last surface, and their outward unit normals in the image's frame (x
    right, y down, z away from the viewer; x negated in a mirrored image), front xyz
    then back xyz. Where the ray misses the scan inside the view cube, depths are NaN
    and normals 0. ``query``: the scan (world metres)."""
    c = (np.arange(size) + 0.5) * (2.0 / size) - 1
    yy, xx = np.meshgrid(c, c, indexing="ij")
    grid = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, -1.0)], 1)
    start = frame.camera_to_world(frame.normalized_to_camera(grid))
    grid[:, 2] = 1.0
    end = frame.camera_to_world(frame.normalized_to_camera(grid))
    forward = frame.R[2] / np.linalg.norm(frame.R[2])  # the camera's z axis in the world
    length = 2.0 * frame.metres_per_unit  # the view cube's depth (m)
    directions = np.concatenate([np.broadcast_to(forward, start.shape), np.broadcast_to(-forward, end.shape)])
    hits = query.cast_rays(np.concatenate([start, end]), directions)
    t = hits.t.astype(np.float64).reshape(2, -1)
    hit = t[0] <= length
    depth = np.full((2, size * size), np.nan)
    depth[0, hit] = -1 + t[0, hit] / frame.metres_per_unit
    depth[1, hit] = 1 - t[1, hit] / frame.metres_per_unit
    n = hits.normal.astype(np.float64).reshape(2, -1, 3) @ frame.R.T  # world → camera axes
    if frame.mirror:
        n[..., 0] *= -1
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n[:, ~hit] = 0.0
    normals = n.transpose(0, 2, 1).reshape(6, size, size)
    return depth.reshape(2, size, size).astype(np.float32), normals.astype(np.float32)


def depth_maps(query: MeshQuery, frame: ViewFrame, size: int) -> np.ndarray:
    """The true front and back depth maps (2, size, size) float32 of a scan seen in
    ``frame`` (:func:`front_back_maps`), NaN where the ray misses the scan."""
    return front_back_maps(query, frame, size)[0]


def _scan_for_sampling(scan_dir: Path, seed: int, stream: int | None = None):
    """The scan's mesh, its vertices (V, 3) float64 and faces (F, 3) int64, and a random
    generator of (seed, scan name[, stream]): each cached set draws from its own stream."""
    from recon.io import read_mesh

    mesh = read_mesh(scan_dir / "scan.ply")
    key = [seed, int(hashlib.sha1(scan_dir.name.encode()).hexdigest()[:8], 16)] + ([] if stream is None else [stream])
    return mesh, np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), np.random.default_rng(key)


def _read_cache(path: Path) -> dict[str, np.ndarray] | None:
    if not path.is_file():
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _write_cache(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- views


def _read_view(view: SetView) -> tuple[np.ndarray, np.ndarray, OrthographicCamera]:
    import cv2

    rgb = cv2.imread(str(view.image), cv2.IMREAD_COLOR)
    mask = cv2.imread(str(view.mask), cv2.IMREAD_GRAYSCALE)
    if rgb is None or mask is None:
        raise InputError(f"view {view.view_dir}: {view.image.name} or {view.mask.name} is missing or unreadable")
    return rgb[..., ::-1].copy(), mask > 127, view.load_camera()


def _random_background(rng: np.random.Generator, size: int) -> np.ndarray:
    kind = rng.integers(3)
    base, other = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
    if kind == 0:
        return np.broadcast_to(base, (size, size, 3)).astype(np.float32)
    yy, xx = np.mgrid[0:size, 0:size] / size
    if kind == 1:  # a gradient
        a = rng.uniform(0, 2 * np.pi)
        w = np.clip(0.5 + (np.cos(a) * (xx - 0.5) + np.sin(a) * (yy - 0.5)), 0, 1)
    else:  # smooth noise
        import cv2

        w = cv2.resize(rng.random((8, 8)).astype(np.float32), (size, size), interpolation=cv2.INTER_CUBIC)
        w = np.clip(w, 0, 1)
    return (base * (1 - w[..., None]) + other * w[..., None]).astype(np.float32)


def _colour_jitter(rgb: np.ndarray, rng: np.random.Generator, amp: float, hue: float) -> np.ndarray:
    import cv2

    if amp <= 0 and hue <= 0:
        return rgb
    b, c, s = 1 + rng.uniform(-amp, amp, 3)
    out = rgb * b
    mean = out.mean()
    out = (out - mean) * c + mean
    grey = out.mean(2, keepdims=True)
    out = np.clip((out - grey) * s + grey, 0, 1).astype(np.float32)
    if hue > 0:
        hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV)
        hsv[..., 0] = (hsv[..., 0] + 360 * rng.uniform(-hue, hue)) % 360
        out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return np.clip(out, 0, 1).astype(np.float32)


class SingleImageDataset:
    """Views of a single-image set as training items (a map-style torch dataset).

    ``item(i, epoch)`` returns ``image`` (3, S, S) float32 in [-1, 1] (masked),
    ``points`` (N, 3) float32 normalised view coordinates, ``labels`` (N,) float32,
    ``metres_per_unit`` (the item's normalised unit in metres), ``input_mask`` (S, S)
    bool (the mask the image was masked with, jittered as a matte would be),
    ``frame`` (the :class:`ViewFrame`, for tests and visualisation) and, with ``depth_map_size``,
    ``depth`` (2, D, D) float32, the true front/back depth maps (NaN off the scan);
    with ``normal_map_size``, ``normals`` (6, D, D) float32, the true front/back
    normals (:func:`front_back_maps`) and ``mask`` (S, S) bool, the true silhouette;
    with ``body`` (a :class:`~pifu.body_data.BodyNoiseConfig`), ``body`` (N, 6) float32,
    the features (:mod:`pifu.body_features`) of the scan's body, perturbed as the
    setting says, or of the body fitted to the view (``fitted_bodies``), at the points.
    With ``sampling=None`` an item has no points (an image-to-image task)."""

    def __init__(self, root: Path, image_size: int, margin: float, sampling: SamplingConfig | None,
                 augment: AugmentConfig | None = None, *, scans: list[str] | None = None, seed: int = 0,
                 preload: bool = True, depth_map_size: int = 0, normal_map_size: int = 0,
                 body: "BodyNoiseConfig | None" = None) -> None:
        if sampling is not None:
            sampling.validate()
        if body is not None:
            body.validate()
        self.body = body
        self.views = list_views(root, image_size, scans)
        self.image_size, self.margin = int(image_size), float(margin)
        self.sampling, self.augment = sampling, augment or AugmentConfig.none()
        self.seed, self.epoch = int(seed), 0
        self.depth_map_size = int(depth_map_size)
        self.normal_map_size = int(normal_map_size)
        self._queries: dict[Path, MeshQuery] = {}
        self._samples: dict[Path, dict] = {}
        self._hull: dict[Path, dict] = {}
        self._images: dict[int, tuple] = {}
        self._bodies: dict[Path, dict] = {}
        if preload and sampling is not None:
            for rec in self.views:
                self.samples(rec.scan_dir)
                if sampling.hull_fraction > 0:
                    self.hull(rec.scan_dir)

    def __len__(self) -> int:
        return len(self.views)

    def scans(self) -> list[str]:
        return sorted({v.scan_dir.name for v in self.views})

    def samples(self, scan_dir: Path) -> dict:
        if scan_dir not in self._samples:
            self._samples[scan_dir] = occupancy_samples(scan_dir, self.sampling)
        return self._samples[scan_dir]

    def hull(self, scan_dir: Path) -> dict:
        if scan_dir not in self._hull:
            self._hull[scan_dir] = hull_samples(scan_dir, self.sampling)
        return self._hull[scan_dir]

    def bodies(self, scan_dir: Path) -> dict:
        """The scan's exact and perturbed bodies (:func:`pifu.body_data.scan_bodies`)."""
        if scan_dir not in self._bodies:
            from .body_data import scan_bodies

            self._bodies[scan_dir] = scan_bodies(scan_dir, self.body)
        return self._bodies[scan_dir]

    def fitted(self, i: int) -> dict | None:
        """The body fitted to view ``i`` (:func:`pifu.body_data.fitted_body`), or None."""
        from .body_data import fitted_body, fitted_body_path

        view = self.views[i]
        path = fitted_body_path(self.body, view.scan, view.view)
        if path is None:
            return None
        if path not in self._bodies:
            self._bodies[path] = fitted_body(path)
        return self._bodies[path]

    def query(self, scan_dir: Path) -> MeshQuery:
        """The scan's mesh queries (for :func:`depth_maps`), built once."""
        if scan_dir not in self._queries:
            from recon.io import read_mesh

            self._queries[scan_dir] = MeshQuery.from_trimesh(read_mesh(scan_dir / "scan.ply"), name=str(scan_dir))
        return self._queries[scan_dir]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __getitem__(self, i: int) -> dict:
        return self.item(i, self.epoch)

    def _base(self, i: int):
        if i not in self._images:
            rgb, mask, cam = _read_view(self.views[i])
            self._images[i] = (rgb, mask, cam)
        return self._images[i]

    def item(self, i: int, epoch: int = 0) -> dict:
        import cv2
        import torch

        rng = np.random.default_rng([self.seed, epoch, i])
        aug = self.augment
        rgb8, mask, cam = self._base(i)
        rgb = rgb8.astype(np.float32) / 255.0
        frame = ViewFrame.from_camera(cam, self.views[i].subject_depth_m)  # photo-like views: weak perspective
        x0, y0, side = subject_box(mask, self.margin)
        zoom = rng.uniform(*aug.scale_range)
        side_z = side / zoom
        x0 += (side - side_z) / 2 + rng.uniform(-1, 1) * aug.shift_fraction * side_z
        y0 += (side - side_z) / 2 + rng.uniform(-1, 1) * aug.shift_fraction * side_z
        S = self.image_size
        rgb = crop_square(rgb, x0, y0, side_z, S)
        m = crop_square(mask.astype(np.float32), x0, y0, side_z, S) > 0.5
        frame = frame.crop(x0, y0, side_z, S)
        if aug.mask_jitter_px > 0:
            r = int(rng.integers(-aug.mask_jitter_px, aug.mask_jitter_px + 1))
            if r:
                k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(r) + 1, 2 * abs(r) + 1))
                m_in = (cv2.dilate if r > 0 else cv2.erode)(m.astype(np.uint8), k) > 0
            else:
                m_in = m
        else:
            m_in = m
        if rng.random() < aug.background_probability:
            bg = _random_background(rng, S)
            a = cv2.GaussianBlur(m.astype(np.float32), (0, 0), 0.7)[..., None]
            rgb = rgb * a + bg * (1 - a)
        rgb = _colour_jitter(rgb, rng, aug.jitter, aug.hue)
        if rng.random() < aug.blur_probability and aug.blur_sigma_px > 0:
            rgb = cv2.GaussianBlur(rgb, (0, 0), rng.uniform(0.3, aug.blur_sigma_px))
        if aug.flip and rng.random() < 0.5:
            rgb, m_in, m = rgb[:, ::-1], m_in[:, ::-1], m[:, ::-1]
            frame = frame.flipped()
        scan_dir = self.views[i].scan_dir
        item = {"image": to_network_input(np.clip(rgb, 0, 1), m_in), "metres_per_unit": frame.metres_per_unit,
                "input_mask": torch.from_numpy(np.ascontiguousarray(m_in)), "frame": frame}
        if self.sampling is not None:
            points, labels = self._points(scan_dir, frame, m, rng)
            item["points"] = torch.from_numpy(points.astype(np.float32))
            item["labels"] = torch.from_numpy(labels.astype(np.float32))
            if self.body is not None:  # drawn after the points, so the streams above stay as they were
                from .body_features import BodyFeatures

                bodies = self.bodies(scan_dir)
                k, shift = self.body.pick(len(bodies["vertices"]), frame.R, rng)
                fitted = self.fitted(i)
                if fitted is not None and rng.random() < self.body.fitted_fraction:
                    bodies, k, shift = fitted, 0, np.zeros(3)
                feats = BodyFeatures(bodies["vertices"][k] + shift, bodies["faces"], frame, name=f"{scan_dir.name} body")
                item["body"] = torch.from_numpy(feats.at(points))
        if self.depth_map_size:
            item["depth"] = torch.from_numpy(depth_maps(self.query(scan_dir), frame, self.depth_map_size))
        if self.normal_map_size:
            item["normals"] = torch.from_numpy(front_back_maps(self.query(scan_dir), frame, self.normal_map_size)[1])
            item["mask"] = torch.from_numpy(np.ascontiguousarray(m))
        return item

    def _points(self, scan_dir: Path, frame: ViewFrame, silhouette: np.ndarray, rng: np.random.Generator):
        """``silhouette`` (S, S) bool: the true mask of the image as the network sees it
        (cropped, maybe mirrored), for the hull share."""
        cfg = self.sampling
        smp = self.samples(scan_dir)
        n = cfg.points_per_view
        n_uni = int(round(n * cfg.uniform_fraction))
        n_hull = int(round(n * cfg.hull_fraction))
        n_column = int(round(n * cfg.column_fraction))
        # candidates: twice what is needed, so that balancing can choose
        S, K = smp["surface"].shape[:2]
        pick = rng.integers(0, K, 2 * (n - n_uni - n_hull - n_column))
        which = rng.integers(0, S, len(pick))
        surf = frame.world_to_normalized(smp["surface"][which, pick])
        surf_in = smp["surface_inside"][which, pick]
        uni = frame.world_to_normalized(smp["uniform"])
        keep = (np.abs(uni) <= 1).all(1)
        uni, uni_in = uni[keep], smp["uniform_inside"][keep]
        u = rng.choice(len(uni), size=min(len(uni), 2 * n_uni), replace=False) if len(uni) else np.empty(0, int)
        pts, lab = [surf, uni[u]], [surf_in, uni_in[u]]
        if n_hull:  # drawn after the other shares, so hull_fraction 0 keeps PIFu's random stream
            hull = self.hull(scan_dir)
            hp = frame.world_to_normalized(hull["points"])
            cand = np.flatnonzero(_in_silhouette(hp, silhouette))
            h = rng.choice(cand, size=min(len(cand), 2 * n_hull), replace=False) if len(cand) else cand
            pts.append(hp[h])
            lab.append(hull["inside"][h])
        if n_column:  # drawn last, so column_fraction 0 keeps the streams above
            cand = np.flatnonzero(_in_silhouette(uni, silhouette))
            c = rng.choice(cand, size=min(len(cand), 2 * n_column), replace=False) if len(cand) else cand
            pts.append(uni[c])
            lab.append(uni_in[c])
        pts, lab = np.concatenate(pts), np.concatenate(lab)
        ok = (np.abs(pts) <= 1).all(1)
        pts, lab = pts[ok], lab[ok]
        if cfg.balance:
            inside, outside = np.flatnonzero(lab), np.flatnonzero(~lab)
            half = n // 2
            ii = rng.choice(inside, half, replace=len(inside) < half) if len(inside) else np.empty(0, int)
            oo = rng.choice(outside, n - len(ii), replace=len(outside) < n - len(ii))
            idx = np.concatenate([ii, oo])
        else:
            idx = rng.choice(len(pts), n, replace=len(pts) < n)
        return pts[idx], lab[idx]
