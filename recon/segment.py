"""Classical person segmentation for images that come without a mask: OpenCV's GrabCut,
seeded by a model of the background (no network, nothing downloaded).

GrabCut seeded only by a box learns its foreground colours from everything inside the
box. When the person fills a tenth of it (a side view) those colours are mostly
background, and GrabCut keeps whole blobs of a gradient backdrop as "person". Here the seed says
which pixels the background already explains, by one of two models, both fitted to the
image itself:

* a **smooth backdrop** (studio paper, a vignetted wall, a gradient): a bilinear spline
  on a coarse grid, fitted robustly (Tukey's biweight, so the person is an outlier that
  does not pull the fit). Used when it explains the frame, the strip outside the box that
  is assumed to be background.
* otherwise the **frame's colours** (stripes, checks, any texture that repeats): a pixel
  is background if its colour is dense among the frame's colours (its distance to the
  ``neighbours``-th nearest of them; a few frame pixels of a foot or a hand that reach
  the frame do not make the person's colours "background").

Pixels the model does not explain seed the foreground, the others the background, and
GrabCut then decides every pixel with its colour models and its edge-aware smoothing.
Of the unexplained regions only those with a sharp rim seed the foreground: a blob of
the backdrop too small for the smooth model fades out, a person does not.
Arrays: ``rgb`` (H, W, 3) float32 in [0, 1]; masks (H, W) bool.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon.errors import InputError

__all__ = [
    "Segmentation",
    "segment_person",
    "grabcut_mask",
    "fit_smooth_backdrop",
    "frame_colour_distance",
    "centred_box",
    "noise_sigma",
    "keep_sharp_seeds",
    "RELIABLE_BACKDROP_EXPLAINED",
]


#: A smooth backdrop that explains at least this share of the frame makes GrabCut's mask
#: reliable (on the held-out clean renders the masks it calls so average IoU 0.99).
RELIABLE_BACKDROP_EXPLAINED = 0.6


@dataclass
class Segmentation:
    mask: np.ndarray  # (H, W) bool, the largest connected component
    seed: str  # what seeded GrabCut: "smooth backdrop", "frame colours" or "centred box" (nothing else to go by)
    backdrop_explained: float  # fraction of the frame the smooth backdrop explains
    threshold: float  # colour distance above which a pixel seeded the foreground
    source: str = "grabcut"  # the mask_source of an image segmented so (recon.image.LoadedImage)
    chosen_by: str = ""  # when a rule chose this mask among several (digitize --segmenter auto): why

    @property
    def plain_backdrop(self) -> bool:
        """Seeded by a smooth backdrop that explains most of the frame: GrabCut's reliable case."""
        return self.seed == "smooth backdrop" and self.backdrop_explained >= RELIABLE_BACKDROP_EXPLAINED

    def confidence(self) -> str:
        """How far to trust the mask, in plain words, from what seeded it: a smooth backdrop
        that explains most of the frame separates a person well; frame colours (a busy
        background) often take in some of it; a centred box means nothing told the person
        from the background."""
        if self.plain_backdrop:
            return "likely reliable (a plain backdrop)"
        if self.seed == "centred box":
            return "unreliable: nothing told the person from the background; give a mask"
        return "check it: the background is not plain, and parts of it may be taken for the person"

    def record(self) -> dict:
        """What a run's stats keep of it."""
        return {"segmenter": "grabcut", "seed": self.seed, "backdrop_explained": self.backdrop_explained,
                "threshold": self.threshold, "chosen_by": self.chosen_by or None}

    def describe(self) -> str:
        why = f", {self.chosen_by}" if self.chosen_by else ""
        if self.seed == "centred box":
            return f"GrabCut seeded by a centred box (every pixel stood out from the background model){why}"
        return (f"GrabCut seeded by the {self.seed} (the smooth backdrop explains {100 * self.backdrop_explained:.0f} % "
                f"of the frame; threshold {self.threshold:.3f}){why}")


def _centred_rect(shape: tuple[int, int], box_fraction: float) -> tuple[int, int, int, int]:
    """(x0, y0, width, height) of the centred box covering ``box_fraction`` of each side
    (GrabCut's ``rect``)."""
    h, w = shape
    bw, bh = int(w * box_fraction), int(h * box_fraction)
    return (w - bw) // 2, (h - bh) // 2, bw, bh


def centred_box(shape: tuple[int, int], box_fraction: float) -> np.ndarray:
    """(H, W) bool: True inside the centred box covering ``box_fraction`` of each side;
    the rest is the frame."""
    x0, y0, bw, bh = _centred_rect(shape, box_fraction)
    inside = np.zeros(shape, bool)
    inside[y0:y0 + bh, x0:x0 + bw] = True
    return inside


def _hat_basis(n: int, knots: int) -> np.ndarray:
    """(n, knots): linear B-spline (hat) weights of n evenly spaced samples of [0, 1] on
    ``knots`` evenly spaced knots; each row sums to 1, so bilinear functions are exact."""
    t = np.linspace(0.0, 1.0, n) * (knots - 1)
    i = np.clip(np.floor(t).astype(int), 0, knots - 2)
    f = t - i
    basis = np.zeros((n, knots))
    basis[np.arange(n), i] = 1 - f
    basis[np.arange(n), i + 1] += f
    return basis


def _second_differences(knots: int) -> np.ndarray:
    """(R, knots²): the grid's second differences along both axes (the smoothing penalty
    that keeps knots under the person, which carry no weight, defined)."""
    rows = []
    for a in range(knots):
        for b in range(knots):
            for da, db in ((1, 0), (0, 1)):
                if a + 2 * da < knots and b + 2 * db < knots:
                    row = np.zeros(knots * knots)
                    row[a * knots + b] = 1
                    row[(a + da) * knots + b + db] = -2
                    row[(a + 2 * da) * knots + b + 2 * db] = 1
                    rows.append(row)
    return np.array(rows).reshape(-1, knots * knots)


def fit_smooth_backdrop(rgb: np.ndarray, grid: int = 8, fit_side: int = 64, iterations: int = 8,
                        smoothness: float = 1e-2) -> np.ndarray:
    """(H, W, 3): a smooth background fitted to ``rgb`` (H, W, 3), robust to what is in
    front of it. A bilinear spline on a ``grid`` × ``grid`` knot lattice, fitted to the
    image area-averaged to ``fit_side`` × ``fit_side`` by iteratively reweighted least
    squares with Tukey's biweight (cut-off 3 robust sigmas of the residual's norm), plus a
    second-difference penalty of relative weight ``smoothness``."""
    import cv2

    if grid < 2:
        raise InputError(f"fit_smooth_backdrop: grid must be at least 2 knots, got {grid}")
    h, w = rgb.shape[:2]
    small = cv2.resize(np.asarray(rgb, np.float32), (fit_side, fit_side), interpolation=cv2.INTER_AREA)
    target = small.reshape(-1, 3).astype(np.float64)
    b = _hat_basis(fit_side, grid)
    design = np.einsum("yi,xj->yxij", b, b).reshape(fit_side * fit_side, grid * grid)
    d = _second_differences(grid)
    penalty = d.T @ d
    weights = np.ones(len(target))
    coef = np.zeros((grid * grid, 3))
    for _ in range(iterations):
        weighted = design.T * weights
        lhs = weighted @ design + smoothness * weights.sum() / (grid * grid) * penalty
        coef = np.linalg.solve(lhs + 1e-9 * np.eye(grid * grid), weighted @ target)
        residual = np.linalg.norm(design @ coef - target, axis=1)
        cutoff = 3.0 * (1.4826 * np.median(residual) + 1e-3)
        weights = np.where(residual < cutoff, (1 - (residual / cutoff) ** 2) ** 2, 0.0)
    knots = coef.reshape(grid, grid, 3)
    by, bx = _hat_basis(h, grid), _hat_basis(w, grid)
    return np.stack([by @ knots[..., c] @ bx.T for c in range(3)], -1).astype(np.float32)


def frame_colour_distance(rgb: np.ndarray, frame: np.ndarray, samples: int = 3000, neighbours: int = 30,
                          max_side: int = 256) -> np.ndarray:
    """(H, W): each pixel's RGB distance to its ``neighbours``-th nearest colour among
    ``samples`` pixels drawn from ``frame`` ((H, W) bool). Small where the colour is
    common in the frame. Computed on the image area-averaged to at most ``max_side``
    pixels a side, then resized back (GrabCut refines the boundary at full size)."""
    import cv2
    from scipy.spatial import cKDTree

    h, w = rgb.shape[:2]
    scale = min(1.0, max_side / max(h, w))
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        small = cv2.resize(np.asarray(rgb, np.float32), size, interpolation=cv2.INTER_AREA)
        small_frame = cv2.resize(frame.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.99
    else:
        small, small_frame = np.asarray(rgb, np.float32), frame
    colours = small[small_frame].reshape(-1, 3)
    if len(colours) == 0:
        raise InputError("frame_colour_distance: the frame holds no pixels (expected a box_fraction below 1)")
    if len(colours) > samples:
        colours = colours[np.random.default_rng(0).choice(len(colours), samples, replace=False)]
    k = min(neighbours, len(colours))
    dist, _ = cKDTree(colours).query(small.reshape(-1, 3), k=[k])
    dist = dist[:, 0].reshape(small.shape[:2]).astype(np.float32)
    if scale < 1.0:
        dist = cv2.resize(dist, (w, h), interpolation=cv2.INTER_LINEAR)
    return dist


def noise_sigma(rgb: np.ndarray, region: np.ndarray) -> float:
    """Per-channel pixel noise (its largest channel) in ``region`` ((H, W) bool), from the
    median absolute second difference along rows (``x[i-1] - 2 x[i] + x[i+1]``, whose
    variance is 6 sigma²): it is zero on linear gradients and hardly moved by the edges
    of stripes, which take few of its samples."""
    img = np.asarray(rgb, np.float32)
    d2 = np.abs(img[:, :-2] - 2 * img[:, 1:-1] + img[:, 2:])  # (H, W-2, 3)
    inside = region[:, :-2] & region[:, 1:-1] & region[:, 2:]
    if not inside.any():
        return 0.0
    return float((1.4826 * np.median(d2[inside], axis=0) / np.sqrt(6)).max())


def keep_sharp_seeds(stands_out: np.ndarray, rgb: np.ndarray, threshold: float, min_edge_fraction: float = 0.3) -> np.ndarray:
    """(H, W) bool: the connected regions of ``stands_out`` whose rim lies mostly on sharp
    image edges. A person meets its background in a step; a soft blob of a backdrop that
    the smooth model cannot follow fades out. A rim pixel is on an edge if a pixel within
    2 px has a colour gradient (central differences, norm over channels) above half of
    ``threshold`` per pixel; a region is kept if at least ``min_edge_fraction`` of its rim
    is. If no region qualifies, all are kept."""
    import cv2

    n, labels = cv2.connectedComponents(stands_out.astype(np.uint8), connectivity=8)
    if n <= 2:  # one region or none: nothing to choose between
        return stands_out
    gy, gx = np.gradient(np.asarray(rgb, np.float32), axis=(0, 1))
    gradient = np.sqrt((gx ** 2 + gy ** 2).sum(2))
    edge = cv2.dilate((gradient > 0.5 * threshold).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    rim = stands_out & ~(cv2.erode(stands_out.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    on_edge = np.bincount(labels[rim & edge], minlength=n) / np.maximum(np.bincount(labels[rim], minlength=n), 1)
    keep = on_edge >= min_edge_fraction
    keep[0] = False
    return keep[labels] if keep.any() else stands_out


def _largest_component(fg: np.ndarray) -> np.ndarray:
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(fg.shape, bool)
    return labels == (1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))


def _grabcut(rgb: np.ndarray, seeds: np.ndarray | None, rect, iterations: int) -> np.ndarray:
    import cv2

    img8 = (np.clip(rgb, 0, 1)[..., ::-1] * 255 + 0.5).astype(np.uint8)
    labels = np.zeros(rgb.shape[:2], np.uint8) if seeds is None else seeds.copy()
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    # GrabCut's k-means start draws from OpenCV's global generator: without a fixed seed
    # the same image gives another mask on another call (IoU 0.69 instead of 0.997 on a
    # held-out view)
    cv2.setRNGSeed(0)
    mode = cv2.GC_INIT_WITH_RECT if seeds is None else cv2.GC_INIT_WITH_MASK
    cv2.grabCut(img8, labels, rect, bgd, fgd, iterations, mode)
    return _largest_component((labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD))


def segment_person(rgb: np.ndarray, *, box_fraction: float = 0.9,
                   threshold: float = 0.06, explained_fraction: float = 0.9, iterations: int = 5) -> Segmentation:
    """Segment the person in ``rgb`` (H, W, 3), assumed roughly centred, inside the
    centred box covering ``box_fraction`` of each side, with background in the frame
    around it.

    A pixel seeds the foreground where the background model is more than ``threshold``
    away from its colour (RGB in [0, 1]; raised to 4.5 sigmas of the frame's pixel noise
    for noisy images). The model is the smooth backdrop if it explains at least
    ``explained_fraction`` of the frame, else the frame's colours; where every pixel
    stands out, GrabCut starts from the centred box alone. Returns the largest connected
    component; an empty mask when nothing stands out."""
    import cv2

    rgb = np.asarray(rgb, np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"segment_person: expected an (H, W, 3) image, got shape {rgb.shape}")
    if not 0.0 < box_fraction < 1.0:
        raise InputError(f"segment_person: box_fraction must lie in (0, 1) (a frame must remain), got {box_fraction}")
    h, w = rgb.shape[:2]
    rect = _centred_rect((h, w), box_fraction)
    frame = ~centred_box((h, w), box_fraction)
    thr = max(threshold, 4.5 * noise_sigma(rgb, frame))
    backdrop = np.linalg.norm(rgb - fit_smooth_backdrop(rgb), axis=2)
    explained = float((backdrop[frame] <= thr).mean())
    if explained >= explained_fraction:
        distance, used = backdrop, "smooth backdrop"
    else:
        distance, used = frame_colour_distance(rgb, frame), "frame colours"
    stands_out = distance > thr
    if not stands_out.any():
        return Segmentation(np.zeros((h, w), bool), used, explained, thr)
    if stands_out.all():  # no pixel the model explains: nothing to learn the background from
        return Segmentation(_grabcut(rgb, None, rect, iterations), "centred box", explained, thr)
    seeds = np.where(keep_sharp_seeds(stands_out, rgb, thr), cv2.GC_PR_FGD, cv2.GC_PR_BGD).astype(np.uint8)
    seeds[frame & ~stands_out] = cv2.GC_BGD
    return Segmentation(_grabcut(rgb, seeds, None, iterations), used, explained, thr)


def grabcut_mask(rgb: np.ndarray, box_fraction: float = 0.9, iterations: int = 5) -> np.ndarray:
    """(H, W) bool: :func:`segment_person`'s mask (the fallback for plain RGB without a
    mask). Deterministic: it reseeds OpenCV's random generator."""
    return segment_person(rgb, box_fraction=box_fraction, iterations=iterations).mask
