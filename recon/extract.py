"""Surface extraction from a :class:`~recon.field.Field`: dense or adaptive marching cubes.

Both modes sample the same grid: ``resolution`` points along the longest axis of
the field's bounds, the same isotropic spacing ``h`` on the other axes (the grid
is centred on the bounds and may overhang them by less than ``h``). Vertices come
out in world metres, faces are oriented outward (positive signed volume), and the
mesh is welded (shared vertices), so it is watertight wherever the field's surface
is closed. Where the surface leaves the grid, the grid is padded with one layer
of virtual "outside" samples, so the mesh is capped half a voxel outside the
grid instead of left open.

Dense mode evaluates every grid point and runs scikit-image's marching cubes on
the whole volume: the reference, and memory-hungry at high resolution.

Adaptive mode (the default) never allocates nor evaluates the full grid:

1. The grid is cut into cubic blocks of ``B`` cells (``B`` a power of two chosen
   so that about ``coarse_resolution`` blocks span the longest axis). The block
   corners, a coarse lattice, are all evaluated.
2. Blocks whose corners disagree in sign are *allocated* (dense storage for their
   ``(B+1)^3`` samples) and refined octree-like: at each level, only cells whose
   corners disagree get their midpoints evaluated; every other sample takes the
   sign of its parent cell's corner (it is *inferred*).
3. A consistency pass makes this conservative. Inside allocated blocks, every fine
   cell whose corners disagree but include an inferred sample gets that
   neighbourhood evaluated; an unallocated block whose shared face disagrees with
   its own uniform sign is allocated. Both repeat until nothing changes.

**Guarantee.** At the end, every fine cell with a sign change has all eight
corners evaluated, and the assigned signs only change across such cells. Hence
the adaptive inside/outside grid equals the dense one except on a connected
component of the inside (or outside) set that contains *no* evaluated sample,
i.e. one that fits strictly between coarse-lattice samples and touches no refined
region: an isolated blob or cavity smaller than a coarse cell (``B·h`` across).
Thin features *attached* to the rest of the surface (fingers, ears, a skirt hem)
are followed to full resolution, however thin, because the flood follows sign
changes. Raise ``coarse_resolution`` to shrink the limit. Unlike a thresholded
octree (PIFuHD's refines where ``|v - level| < 0.05``), nothing depends on the
field's contrast, so soft fields lose no voxels.

Vertex placement. Marching cubes puts a vertex where the linear interpolation of
the two samples of a grid edge crosses the level. For an occupancy field the samples
are first mapped to logits, ``log(p / (1 - p))`` (``interpolation="auto"``): a
network's occupancy is a sigmoid, nearly 0 or 1 a voxel away from its surface, and
linear interpolation of such values puts every vertex near an edge's midpoint, which
draws a staircase of terraces on any gently sloping surface; the logit of a sigmoid is
smooth across the surface, so the vertex lands where the field crosses the level.
Signs, and so the topology and the adaptive refinement, are the same either way.

Blocks are meshed one by one with scikit-image (Lewiner's marching cubes, whose
ambiguity choices depend only on the values of the face or cell concerned, so
neighbouring blocks agree) and welded exactly by grid-edge identity.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field as dc_field
from typing import TYPE_CHECKING, Literal, Optional

import numpy as np

from .errors import FieldError, InputError, ResourceError
if TYPE_CHECKING:  # torch comes with recon.field and trimesh costs most of a CLI start-up: imported where used
    import trimesh

    from .field import Bounds, Field
from .profiling import PeakMemory, Stopwatch, available_memory_bytes

__all__ = ["ExtractConfig", "Extractor", "Extraction", "ExtractStats", "Grid", "extract", "far_evaluation_fraction"]

# Values exactly at the level are moved (infinitesimally) outside, so that the sign
# used for refinement and marching cubes' own inside test always agree and no
# vertex lands exactly on a grid point.
_AT_LEVEL = np.float32(-1e-30)

#: Occupancies are clipped to [eps, 1 - eps] before the logit (|logit| <= 13.8).
_LOGIT_EPS = 1e-6

INTERPOLATIONS = ("auto", "linear", "logit")
_VIRTUAL = np.float32(-1.0)  # value of the padding samples: "outside", never evaluated
#: Evaluated points sampled by ExtractConfig.far_voxels' measurement.
FAR_SAMPLE = 200_000


@dataclass
class ExtractConfig:
    """How to turn a field into a mesh."""

    resolution: int = dc_field(
        default=256, metadata={"help": "grid points along the longest axis of the field's bounds (e.g. 256, 512)"}
    )
    dense: bool = dc_field(
        default=False,
        metadata={"help": "evaluate the full grid (reference mode) instead of adaptive refinement"},
    )
    coarse_resolution: int = dc_field(
        default=32,
        metadata={
            "help": "adaptive: blocks along the longest axis; isolated parts smaller than a block "
            "(bounds / this) can be missed"
        },
    )
    level: Optional[float] = dc_field(
        default=None, metadata={"help": "iso-level of the surface (default: the field's own, e.g. 0.5 for occupancy)"}
    )
    interpolation: Literal["auto", "linear", "logit"] = dc_field(
        default="auto",
        metadata={"help": "where on a grid edge a vertex goes: at the level's crossing of the linearly interpolated "
                          "values (linear) or of their logits (logit: for occupancy, no terraces); auto: logit for "
                          "occupancy fields, linear otherwise"},
    )
    chunk_size: int = dc_field(default=1 << 18, metadata={"help": "points per field evaluation batch"})
    memory_limit_gb: Optional[float] = dc_field(
        default=None, metadata={"help": "refuse work estimated above this many GB (default: 80%% of available memory)"}
    )
    progress: Optional[bool] = dc_field(
        default=None, metadata={"help": "show progress bars (default: on long work in a terminal)"}
    )
    far_voxels: Optional[float] = dc_field(
        default=None,
        metadata={"help": "also measure the share of field evaluations farther than this many voxels from the "
                          "extracted surface (work spent where the scene has nothing; a sample of "
                          f"{FAR_SAMPLE:,} evaluated points, after the timed extraction)"})
    target_error_cm: Optional[float] = dc_field(
        default=None,
        metadata={"flag": "--target-error", "metavar": "CM",
                  "help": "instead of --resolution: the cheapest resolution whose mesh is within this many cm of the "
                          "field's own surface, found coarse to fine (64, 96, 128, ... until two successive meshes "
                          "differ by at most CM; recon.target). Bounds the extraction's error, not the method's"})
    max_resolution: int = dc_field(
        default=512, metadata={"help": "with --target-error: the finest resolution tried"})

    def validate(self) -> None:
        if not isinstance(self.resolution, int) or self.resolution < 8:
            raise InputError(f"resolution: expected an integer >= 8, got {self.resolution!r}")
        if not isinstance(self.coarse_resolution, int) or self.coarse_resolution < 2:
            raise InputError(f"coarse_resolution: expected an integer >= 2, got {self.coarse_resolution!r}")
        if self.chunk_size < 1:
            raise InputError(f"chunk_size: expected a positive integer, got {self.chunk_size}")
        if self.level is not None and not math.isfinite(self.level):
            raise InputError(f"level: expected a finite number, got {self.level}")
        if self.memory_limit_gb is not None and not self.memory_limit_gb > 0:
            raise InputError(f"memory_limit_gb: expected a positive number, got {self.memory_limit_gb}")
        if self.interpolation not in INTERPOLATIONS:
            raise InputError(f"interpolation: expected one of {', '.join(INTERPOLATIONS)}, got {self.interpolation!r}")
        if self.far_voxels is not None and not (math.isfinite(self.far_voxels) and self.far_voxels > 0):
            raise InputError(f"far_voxels: expected a positive number of voxels, got {self.far_voxels!r}")
        if self.target_error_cm is not None:
            if not (isinstance(self.target_error_cm, (int, float)) and math.isfinite(self.target_error_cm)
                    and self.target_error_cm > 0):
                raise InputError(f"target_error: expected a positive number of centimetres, got {self.target_error_cm!r}")
            from .target import ladder

            ladder(self.max_resolution)  # checks it


@dataclass(frozen=True)
class Grid:
    """The sampling grid: ``shape`` points per axis at ``origin + index * spacing``."""

    origin: tuple[float, float, float]
    spacing: float
    shape: tuple[int, int, int]

    @classmethod
    def from_bounds(cls, bounds: Bounds, resolution: int) -> "Grid":
        size = bounds.size
        h = float(size.max()) / (resolution - 1)
        shape = tuple(int(max(2, math.ceil(s / h - 1e-9) + 1)) for s in size)
        origin = bounds.center - (np.asarray(shape) - 1) * h / 2
        return cls(tuple(float(v) for v in origin), h, shape)

    @property
    def num_points(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def world(self, index: np.ndarray) -> np.ndarray:
        """World points (M, 3) float32 of grid indices (M, 3) (may be fractional)."""
        return (np.asarray(self.origin) + np.asarray(index, dtype=np.float64) * self.spacing).astype(np.float32)


@dataclass
class ExtractStats:
    """What an extraction cost. ``evaluations`` counts field evaluations;
    ``dense_evaluations`` is what the dense grid at the same resolution needs."""

    mode: str
    resolution: int
    grid_shape: tuple[int, int, int]
    spacing_m: float
    interpolation: str = "linear"  # of the vertex positions: linear or logit
    evaluations: int = 0
    dense_evaluations: int = 0
    evaluated_fraction: float = 0.0
    block_cells: int = 0
    blocks_total: int = 0
    blocks_allocated: int = 0
    refinement_rounds: int = 0
    vertices: int = 0
    faces: int = 0
    seconds: float = 0.0
    stage_seconds: dict = dc_field(default_factory=dict)
    peak_rss_bytes: int = 0
    peak_rss_delta_bytes: int = 0
    far_evaluation_fraction: Optional[float] = None  # with ExtractConfig.far_voxels
    far_voxels: Optional[float] = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["grid_shape"] = list(self.grid_shape)
        return d


@dataclass
class Extraction:
    """An extracted mesh with its stats; ``sign_grid`` is filled only with ``keep_grid``."""

    mesh: trimesh.Trimesh
    stats: ExtractStats
    grid: Grid
    sign_grid: Optional[np.ndarray] = None  # (X, Y, Z) bool, True inside
    evaluated_grid: Optional[np.ndarray] = None  # (X, Y, Z) bool, True where the field was evaluated


# --------------------------------------------------------------------------- helpers


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, np.float64), _LOGIT_EPS, 1 - _LOGIT_EPS)
    return np.log(p) - np.log1p(-p)


def _signed(values: np.ndarray, level: float, inside_above: bool, logit: bool = False) -> np.ndarray:
    """Field values → float32 ``g`` with ``g > 0`` exactly where the sample is inside;
    with ``logit``, the difference of the values' and the level's logits."""
    if logit:
        g = (_logit(values) - _logit(level)) if inside_above else (_logit(level) - _logit(values))
        # a value on the level's side of the clip keeps its sign (the clip never moves one across)
        g = np.where((values > level) == inside_above, np.maximum(g, 0), np.minimum(g, 0))
    else:
        g = (values - np.float32(level)) if inside_above else (np.float32(level) - values)
    g = g.astype(np.float32, copy=False)
    g[g == 0] = _AT_LEVEL
    return g


def _check_has_surface(g: np.ndarray, values: np.ndarray, level: float, where: str) -> None:
    inside = g > 0
    if inside.all() or not inside.any():
        lo, hi = float(values.min()), float(values.max())
        side = "inside" if inside.all() else "outside"
        in_range = lo <= level <= hi
        hint = (
            f"the level {level:g} lies outside the field's value range [{lo:g}, {hi:g}]"
            if not in_range
            else f"values span [{lo:g}, {hi:g}] around the level {level:g} but never cross it"
        )
        raise FieldError(
            f"the field has no surface in its bounds: all {values.size} {where} are {side} ({hint}). "
            "Expected both inside and outside samples; check the level, the bounds, or (adaptive mode) "
            "raise --coarse-resolution or use --dense for parts smaller than a coarse cell."
        )


def _pad_virtual(vol: np.ndarray) -> np.ndarray:
    """Pad a (X, Y, Z) signed volume with one outside layer; each padding sample next to
    a real one mirrors it (``-|g|``), so the cap lies half a voxel outside the grid."""
    out = np.pad(vol, 1, mode="constant", constant_values=_VIRTUAL)
    for axis in range(3):
        lo = [slice(None)] * 3
        lo_src = [slice(None)] * 3
        hi = [slice(None)] * 3
        hi_src = [slice(None)] * 3
        lo[axis], lo_src[axis] = 0, 1
        hi[axis], hi_src[axis] = -1, -2
        out[tuple(lo)] = np.minimum(out[tuple(lo)], -np.abs(out[tuple(lo_src)]))
        out[tuple(hi)] = np.minimum(out[tuple(hi)], -np.abs(out[tuple(hi_src)]))
    return out


def _marching_cubes(vol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lewiner marching cubes of ``vol`` at 0; returns verts (V, 3) in index coordinates
    and faces (F, 3) oriented outward for ``vol > 0`` inside."""
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(vol, level=0.0, allow_degenerate=True)
    # scikit-image orients its triangles towards decreasing values; our inside is
    # positive, so flip to make normals point outward.
    return verts.astype(np.float64), faces[:, ::-1].astype(np.int64)


def _weld(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices computed on the same grid edge by different blocks.

    A marching-cubes vertex lies on one grid edge (two integer coordinates, one
    fractional), degenerately on a grid point, or (Lewiner's extra vertex for some
    ambiguous cases) inside one cell. That identity is exact, unlike the float
    position, so it is the key: edge vertices shared by neighbouring blocks merge,
    and an in-cell vertex, made by its cell alone, stays unique."""
    base = np.floor(verts)
    frac = verts != base
    nfrac = frac.sum(1)
    code = np.where(nfrac == 1, np.argmax(frac, axis=1), np.where(nfrac == 0, 3, 4))
    b = base.astype(np.int64)
    if len(b) == 0:
        return verts, faces
    dims = b.max(0) + 1
    lin = (b[:, 0] * dims[1] + b[:, 1]) * dims[2] + b[:, 2]
    keys = lin * 5 + code
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return verts[first], faces[keep]


def _to_mesh(grid: Grid, verts_padded: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    # Padded index p corresponds to grid index p - 1.
    import trimesh

    world = np.asarray(grid.origin) + (verts_padded - 1.0) * grid.spacing
    return trimesh.Trimesh(world.astype(np.float32), faces.astype(np.int64), process=False)


def _block_size(shape: tuple[int, int, int], coarse_resolution: int) -> int:
    """Cells per block edge: a power of two giving about ``coarse_resolution`` blocks
    along the longest padded axis, but small enough that the coarse lattice holds real
    samples on every axis (a thin box would otherwise fall between lattice planes)."""
    cells = max(shape) + 1
    block = 1 << max(0, int(round(math.log2(max(cells / coarse_resolution, 1.0)))))
    thin = 1 << max(0, int(math.floor(math.log2(max(1, (min(shape) + 1) // 2)))))
    return min(block, thin)


def _mesh_blocks(blocks, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes block by block. ``blocks`` yields ``(values (B+1)^3, origin (3,))``
    in padded grid indices; vertices come back in padded indices.

    Dense and adaptive extraction both mesh through here with the same blocks, so a
    vertex is computed from the same local coordinates by both, bit for bit."""
    verts, faces, nv = [], [], 0
    for vol, origin in blocks:
        inside = vol > 0
        if inside.all() or not inside.any():
            continue
        vol = vol.copy()
        local = np.arange(vol.shape[0])
        for axis in range(3):  # mirror the real neighbour into virtual samples (see _pad_virtual)
            gl = origin[axis] + local
            for lv in np.flatnonzero((gl == 0) | (gl == n[axis] + 1)):
                src = lv + 1 if gl[lv] == 0 else lv - 1
                if 0 <= src < vol.shape[0]:
                    dst = [slice(None)] * 3
                    srs = [slice(None)] * 3
                    dst[axis], srs[axis] = lv, src
                    vol[tuple(dst)] = np.minimum(vol[tuple(dst)], -np.abs(vol[tuple(srs)]))
        v, f = _marching_cubes(vol)
        verts.append(v + origin)
        faces.append(f + nv)
        nv += len(v)
    if not verts:
        return np.empty((0, 3)), np.empty((0, 3), np.int64)
    return np.concatenate(verts), np.concatenate(faces)


# --------------------------------------------------------------------------- adaptive core


class _SparseBlocks:
    """Block-sparse sample storage over the padded grid.

    Padded index ``p`` along an axis is real for ``1 <= p <= n`` (grid index ``p-1``);
    ``0`` and ``> n`` are virtual outside samples. Blocks cover ``[b·B, (b+1)·B]`` and
    share their faces with their neighbours; a sample on a shared face is stored in
    every block that holds it and kept identical in all of them."""

    def __init__(self, grid: Grid, block: int, eval_fn, memory_limit: int) -> None:
        self.B = block
        self.n = np.asarray(grid.shape, dtype=np.int64)
        self.nb = tuple(int(math.ceil((s + 1) / block)) for s in grid.shape)
        self.extent = tuple(nb * block + 1 for nb in self.nb)  # padded points per axis
        self.eval_fn = eval_fn
        self.block_id = np.full(self.nb, -1, dtype=np.int64)
        b1 = block + 1
        self.bytes_per_block = b1**3 * 5 + 64
        self.memory_limit = memory_limit
        self.vals = np.empty((0, b1, b1, b1), dtype=np.float32)
        self.known = np.empty((0, b1, b1, b1), dtype=bool)
        self.coords = np.empty((0, 3), dtype=np.int64)
        self.count = 0
        self._store_keys: list[np.ndarray] = []
        self._store_vals: list[np.ndarray] = []
        self._sorted: tuple[np.ndarray, np.ndarray] | None = None
        self.local = np.arange(b1, dtype=np.int64)

    # -- keys and the value store ------------------------------------------------
    def key(self, p: np.ndarray) -> np.ndarray:
        return (p[..., 0] * self.extent[1] + p[..., 1]) * self.extent[2] + p[..., 2]

    def is_real(self, p: np.ndarray) -> np.ndarray:
        return ((p >= 1) & (p <= self.n)).all(-1)

    def _store(self, p: np.ndarray, g: np.ndarray) -> None:
        self._store_keys.append(self.key(p))
        self._store_vals.append(g)
        self._sorted = None

    def _lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._sorted is None:
            k = np.concatenate(self._store_keys) if self._store_keys else np.empty(0, np.int64)
            v = np.concatenate(self._store_vals) if self._store_vals else np.empty(0, np.float32)
            order = np.argsort(k, kind="stable")
            self._sorted = (k[order], v[order])
            self._store_keys, self._store_vals = [self._sorted[0]], [self._sorted[1]]
        sk, sv = self._sorted
        if len(sk) == 0:
            return np.zeros(keys.shape, bool), np.zeros(keys.shape, np.float32)
        idx = np.clip(np.searchsorted(sk, keys), 0, len(sk) - 1)
        found = sk[idx] == keys
        return found, np.where(found, sv[idx], 0).astype(np.float32)

    # -- evaluation and scattering -------------------------------------------------
    def evaluate(self, p: np.ndarray) -> set[int]:
        """Evaluate the padded points ``p`` (M, 3) (real, not yet known) and write them to
        every allocated block that holds them; returns the touched block slots."""
        if len(p) == 0:
            return set()
        _, first = np.unique(self.key(p), return_index=True)
        p = p[first]
        g = self.eval_fn(p)
        self._store(p, g)
        return self._scatter(p, g)

    def _scatter(self, p: np.ndarray, g: np.ndarray) -> set[int]:
        touched: list[np.ndarray] = []
        B = self.B
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    d = np.array([dx, dy, dz])
                    bc = p // B - d
                    loc = p - bc * B
                    ok = ((loc <= B) & (bc >= 0) & (bc < np.asarray(self.nb))).all(1)
                    if not ok.any():
                        continue
                    bc, loc, gv = bc[ok], loc[ok], g[ok]
                    slot = self.block_id[bc[:, 0], bc[:, 1], bc[:, 2]]
                    has = slot >= 0
                    if not has.any():
                        continue
                    s, lc = slot[has], loc[has]
                    self.vals[s, lc[:, 0], lc[:, 1], lc[:, 2]] = gv[has]
                    self.known[s, lc[:, 0], lc[:, 1], lc[:, 2]] = True
                    touched.append(s)
        return set(np.unique(np.concatenate(touched)).tolist()) if touched else set()

    # -- allocation ----------------------------------------------------------------
    def allocate(self, bcoords: np.ndarray) -> np.ndarray:
        """Allocate blocks at block coordinates (K, 3); returns their slots."""
        bcoords = np.unique(bcoords.reshape(-1, 3), axis=0)
        bcoords = bcoords[self.block_id[bcoords[:, 0], bcoords[:, 1], bcoords[:, 2]] < 0]
        k = len(bcoords)
        if k == 0:
            return np.empty(0, np.int64)
        need = (self.count + k) * self.bytes_per_block
        if need > self.memory_limit:
            raise ResourceError(
                f"adaptive extraction needs more than {need / 2**30:.2f} GB for {self.count + k} surface blocks, "
                f"above the limit of {self.memory_limit / 2**30:.2f} GB; lower --resolution or raise "
                "--memory-limit-gb (the surface is unusually large or noisy at this resolution)"
            )
        if self.count + k > len(self.vals):
            cap = max(self.count + k, 2 * len(self.vals), 64)
            b1 = self.B + 1
            self.vals = np.concatenate([self.vals[: self.count], np.empty((cap - self.count, b1, b1, b1), np.float32)])
            self.known = np.concatenate([self.known[: self.count], np.zeros((cap - self.count, b1, b1, b1), bool)])
            self.coords = np.concatenate([self.coords[: self.count], np.zeros((cap - self.count, 3), np.int64)])
        slots = np.arange(self.count, self.count + k)
        self.count += k
        self.coords[slots] = bcoords
        self.block_id[bcoords[:, 0], bcoords[:, 1], bcoords[:, 2]] = slots
        L = self.local
        gp = bcoords[:, None, None, None, :] * self.B + np.stack(np.meshgrid(L, L, L, indexing="ij"), -1)[None]
        found, v = self._lookup(self.key(gp))
        real = self.is_real(gp)
        self.vals[slots] = np.where(real, v, _VIRTUAL)
        self.known[slots] = found | ~real
        return slots

    # -- inference (fill) and checks ---------------------------------------------------
    def fill(self, slots: np.ndarray, finest: int = 1) -> None:
        """Give every unknown sample of ``slots`` the value of its parent cell's lower
        corner, coarse to fine, down to stride ``finest``. Deterministic in the known
        set, and a shared face's fill only reads that face, so blocks agree on it."""
        if len(slots) == 0:
            return
        V = self.vals[slots]
        K = self.known[slots]
        ar = np.arange(len(slots))
        s = self.B // 2
        while s >= finest:
            S = np.arange(0, self.B + 1, s)
            m = (S // (2 * s)) * (2 * s)
            ix = np.ix_(ar, S, S, S)
            V[ix] = np.where(K[ix], V[ix], V[np.ix_(ar, m, m, m)])
            s //= 2
        self.vals[slots] = V

    @staticmethod
    def _cell_mixed(sign: np.ndarray) -> np.ndarray:
        """(k, n+1, n+1, n+1) bool samples → (k, n, n, n) cells whose corners disagree."""
        any_in = np.zeros(tuple(d - 1 if i else d for i, d in enumerate(sign.shape)), bool)
        all_in = np.ones_like(any_in)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    c = sign[:, dx : dx + any_in.shape[1], dy : dy + any_in.shape[2], dz : dz + any_in.shape[3]]
                    any_in |= c
                    all_in &= c
        return any_in & ~all_in

    @staticmethod
    def _cells_to_points(cells: np.ndarray, step: int = 1) -> np.ndarray:
        """(k, n, n, n) cell mask → (k, step·n+1, ...) mask of all samples inside the cells
        at ``1/step`` of the cell size (step 1: the corners; step 2: corners and midpoints)."""
        k, n = cells.shape[0], cells.shape[1]
        out = np.zeros((k, step * n + 1, step * n + 1, step * n + 1), bool)
        for dx in range(step + 1):
            for dy in range(step + 1):
                for dz in range(step + 1):
                    out[:, dx : dx + step * n : step, dy : dy + step * n : step, dz : dz + step * n : step] |= cells
        return out

    def refine(self, slots: np.ndarray) -> set[int]:
        """Octree-like refinement of freshly allocated blocks: halve the stride and
        evaluate midpoints only in cells whose corners disagree."""
        touched: set[int] = set()
        s2 = self.B
        while s2 >= 2 and len(slots):
            self.fill(slots, finest=s2)
            S = np.arange(0, self.B + 1, s2)
            sign = self.vals[slots][:, S][:, :, S][:, :, :, S] > 0
            mixed = self._cell_mixed(sign)
            if mixed.any():
                pts = self._cells_to_points(mixed, 2)
                H = np.arange(0, self.B + 1, s2 // 2)
                unknown = pts & ~self.known[slots][:, H][:, :, H][:, :, :, H]
                b, i, j, k = np.nonzero(unknown)
                p = self.coords[slots[b]] * self.B + np.stack([H[i], H[j], H[k]], 1)
                touched |= self.evaluate(p)
            s2 //= 2
        return touched

    def check(self, slots: np.ndarray) -> set[int]:
        """Evaluate around every fine cell of ``slots`` whose corners disagree but include
        an inferred sample (dilated by one cell, so the flood moves two cells a round)."""
        self.fill(slots)
        sign = self.vals[slots] > 0
        target = self._cell_mixed(sign) & ~self._cell_all(self.known[slots])
        if not target.any():
            return set()
        for axis in (1, 2, 3):  # separable 3×3×3 dilation
            t = target.copy()
            sl = [slice(None)] * 4
            sl2 = [slice(None)] * 4
            sl[axis], sl2[axis] = slice(1, None), slice(None, -1)
            t[tuple(sl)] |= target[tuple(sl2)]
            t[tuple(sl2)] |= target[tuple(sl)]
            target = t
        pts = self._cells_to_points(target, 1) & ~self.known[slots]
        b, i, j, k = np.nonzero(pts)
        p = self.coords[slots[b]] * self.B + np.stack([i, j, k], 1)
        return self.evaluate(p)

    @staticmethod
    def _cell_all(mask: np.ndarray) -> np.ndarray:
        n = mask.shape[1] - 1
        out = np.ones((mask.shape[0], n, n, n), bool)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    out &= mask[:, dx : dx + n, dy : dy + n, dz : dz + n]
        return out

    def faces_disagree(self, slots: np.ndarray, lattice_sign: np.ndarray) -> np.ndarray:
        """Block coordinates of unallocated neighbours of ``slots`` whose uniform sign
        (that of their corners) differs somewhere on the face they share."""
        out = []
        nb = np.asarray(self.nb)
        sign = self.vals[slots] > 0
        for axis in range(3):
            for side, local in ((-1, 0), (1, self.B)):
                nbc = self.coords[slots].copy()
                nbc[:, axis] += side
                ok = (nbc[:, axis] >= 0) & (nbc[:, axis] < nb[axis])
                idx = np.flatnonzero(ok)
                if len(idx) == 0:
                    continue
                c = nbc[idx]
                free = self.block_id[c[:, 0], c[:, 1], c[:, 2]] < 0
                idx, c = idx[free], c[free]
                if len(idx) == 0:
                    continue
                sl = [slice(None)] * 4
                sl[axis + 1] = local
                face = sign[idx][tuple(sl)].reshape(len(idx), -1)
                u = lattice_sign[c[:, 0], c[:, 1], c[:, 2]]
                bad = np.where(u, ~face.all(1), face.any(1))
                if bad.any():
                    out.append(c[bad])
        return np.concatenate(out) if out else np.empty((0, 3), np.int64)

    # -- outputs -----------------------------------------------------------------------
    def mesh_blocks(self) -> tuple[np.ndarray, np.ndarray]:
        return _mesh_blocks(((self.vals[slot], self.coords[slot] * self.B) for slot in range(self.count)), self.n)

    def evaluated_grid(self) -> np.ndarray:
        """Where the field was evaluated, over the real grid (dense; tests and benchmarks)."""
        keys = np.concatenate(self._store_keys)
        p = np.stack(np.unravel_index(keys, self.extent), 1) - 1
        out = np.zeros(tuple(self.n), bool)
        out[p[:, 0], p[:, 1], p[:, 2]] = True
        return out

    def sign_grid(self, lattice_sign: np.ndarray) -> np.ndarray:
        """The assigned inside/outside grid over the real grid (dense; tests and benchmarks)."""
        B = self.B
        full = lattice_sign[:-1, :-1, :-1]
        full = np.repeat(np.repeat(np.repeat(full, B, 0), B, 1), B, 2)
        full = np.pad(full, ((0, 1), (0, 1), (0, 1)), mode="edge")
        for slot in range(self.count):
            o = self.coords[slot] * B
            full[o[0] : o[0] + B + 1, o[1] : o[1] + B + 1, o[2] : o[2] + B + 1] = self.vals[slot] > 0
        n = self.n
        return full[1 : n[0] + 1, 1 : n[1] + 1, 1 : n[2] + 1].copy()


# --------------------------------------------------------------------------- public API


class Extractor:
    """Extracts meshes from fields with one :class:`ExtractConfig` (like Occupancy
    Networks' generator: thresholds, padding and per-stage timing in one object)."""

    def __init__(self, config: ExtractConfig | None = None) -> None:
        self.config = config or ExtractConfig()
        self.config.validate()

    def extract(self, field: Field, *, keep_grid: bool = False) -> Extraction:
        cfg = self.config
        level = field.level if cfg.level is None else float(cfg.level)
        from .field import FieldKind

        occupancy = field.kind is FieldKind.OCCUPANCY
        if cfg.interpolation == "logit" and not (occupancy and 0 < level < 1):
            raise InputError(f"interpolation logit: needs an occupancy field with a level in (0, 1), got a "
                             f"{field.kind.value} field at level {level}")
        self._logit = cfg.interpolation == "logit" or (cfg.interpolation == "auto" and occupancy and 0 < level < 1)
        grid = Grid.from_bounds(field.bounds, cfg.resolution)
        limit = (
            int(cfg.memory_limit_gb * 2**30)
            if cfg.memory_limit_gb is not None
            else int(0.8 * available_memory_bytes())
        )
        stats = ExtractStats(
            mode="dense" if cfg.dense else "adaptive",
            resolution=cfg.resolution,
            grid_shape=grid.shape,
            spacing_m=grid.spacing,
            dense_evaluations=grid.num_points,
            interpolation="logit" if self._logit else "linear",
        )
        watch = Stopwatch()
        t0 = time.perf_counter()
        with PeakMemory() as mem:
            if cfg.dense:
                verts, faces, grids = self._dense(field, grid, level, limit, stats, watch)
            else:
                verts, faces, grids = self._adaptive(field, grid, level, limit, stats, watch)
            with watch("weld"):
                verts, faces = _weld(verts, faces)
                mesh = _to_mesh(grid, verts, faces)
        stats.seconds = time.perf_counter() - t0
        stats.stage_seconds = watch.to_dict()
        stats.peak_rss_bytes, stats.peak_rss_delta_bytes = mem.peak_bytes, mem.delta_bytes
        stats.evaluated_fraction = stats.evaluations / max(stats.dense_evaluations, 1)
        stats.vertices, stats.faces = len(mesh.vertices), len(mesh.faces)
        if len(mesh.faces) == 0:
            raise FieldError(
                "marching cubes found no surface: the field's sign changes only between samples that "
                "produce no triangle; raise --resolution"
            )
        # Dense inside/outside grids for tests and benchmarks, built after the memory
        # measurement so that they do not count against the extraction itself.
        sign, evaluated = grids() if keep_grid or (cfg.far_voxels and not cfg.dense) else (None, None)
        if cfg.far_voxels:
            stats.far_voxels = float(cfg.far_voxels)
            stats.far_evaluation_fraction = far_evaluation_fraction(mesh, grid, None if cfg.dense else evaluated,
                                                                    cfg.far_voxels)
        if not keep_grid:
            sign, evaluated = None, None
        return Extraction(mesh, stats, grid, sign, evaluated)

    def _eval_fn(self, field, grid, level, stats, watch):
        from .field import evaluate

        def fn(p_padded: np.ndarray) -> np.ndarray:
            with watch("evaluate"):
                values = evaluate(field, grid.world(p_padded - 1), chunk_size=self.config.chunk_size, progress=False)
            stats.evaluations += len(values)
            return _signed(values, level, field.inside_above, self._logit)

        return fn

    def _dense(self, field, grid, level, limit, stats, watch):
        need = grid.num_points * 4 * 3 + self.config.chunk_size * 64  # values, padded copy, MC work
        if need > limit:
            raise ResourceError(
                f"dense extraction at resolution {self.config.resolution} (grid {grid.shape}) needs about "
                f"{need / 2**30:.1f} GB, above the limit of {limit / 2**30:.1f} GB; use adaptive extraction "
                "(drop --dense) or a lower --resolution"
            )
        from .field import evaluate as _evaluate

        nx, ny, nz = grid.shape
        values = np.empty(grid.num_points, np.float32)
        plane = ny * nz
        jj, kk = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
        jk = np.stack([jj.ravel(), kk.ravel()], 1)
        # Evaluate slab by slab so the coordinates of the full grid never exist at once.
        slabs = max(1, self.config.chunk_size // plane)
        bar = None
        if self.config.progress or (self.config.progress is None and grid.num_points > 1 << 24 and sys.stderr.isatty()):
            from tqdm import tqdm

            bar = tqdm(total=grid.num_points, desc="dense grid", unit="pt", unit_scale=True, leave=False)
        try:
            with watch("evaluate"):
                for i0 in range(0, nx, slabs):
                    i1 = min(nx, i0 + slabs)
                    idx = np.concatenate(
                        [np.hstack([np.full((plane, 1), i), jk]) for i in range(i0, i1)]
                    )
                    values[i0 * plane : i1 * plane] = _evaluate(
                        field, grid.world(idx), chunk_size=self.config.chunk_size, progress=False
                    )
                    if bar is not None:
                        bar.update(len(idx))
        finally:
            if bar is not None:
                bar.close()
        stats.evaluations = grid.num_points
        g = _signed(values, level, field.inside_above, self._logit).reshape(grid.shape)
        _check_has_surface(g, values, level, "grid samples")
        del values
        with watch("marching_cubes"):
            B = _block_size(grid.shape, self.config.coarse_resolution)
            padded = _pad_virtual(g)
            n = np.asarray(grid.shape)

            def blocks():
                for bx in range(0, padded.shape[0] - 1, B):
                    for by in range(0, padded.shape[1] - 1, B):
                        for bz in range(0, padded.shape[2] - 1, B):
                            vol = np.full((B + 1,) * 3, _VIRTUAL, np.float32)
                            part = padded[bx : bx + B + 1, by : by + B + 1, bz : bz + B + 1]
                            vol[: part.shape[0], : part.shape[1], : part.shape[2]] = part
                            yield vol, np.array([bx, by, bz])

            verts, faces = _mesh_blocks(blocks(), n)
            del padded
        return verts, faces, lambda: (g > 0, np.ones(grid.shape, bool))

    def _adaptive(self, field, grid, level, limit, stats, watch):
        cfg = self.config
        block = _block_size(grid.shape, cfg.coarse_resolution)
        sb = _SparseBlocks(grid, block, self._eval_fn(field, grid, level, stats, watch), limit)
        stats.block_cells = block
        stats.blocks_total = int(np.prod(sb.nb))
        with watch("refine"):
            axes = [np.arange(nb + 1) * block for nb in sb.nb]
            lat = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
            real = sb.is_real(lat)
            lat_g = np.full(lat.shape[:3], _VIRTUAL, np.float32)
            lat_g[real] = sb.eval_fn(lat[real])
            sb._store(lat[real], lat_g[real])
        g_seen = lat_g[real]
        _check_has_surface(g_seen, _unsigned(g_seen, level, field.inside_above, self._logit), level, "coarse samples")
        lattice_sign = lat_g > 0
        with watch("refine"):
            mixed = sb._cell_mixed(lattice_sign[None])[0]
            to_alloc = np.argwhere(mixed)
            rounds = 0
            while len(to_alloc):
                rounds += 1
                new = sb.allocate(to_alloc)
                pending = set(new.tolist()) | sb.refine(new)
                checked: set[int] = set()
                while pending:
                    arr = np.fromiter(sorted(pending), dtype=np.int64)
                    checked |= pending
                    pending = sb.check(arr)
                arr = np.fromiter(sorted(checked), dtype=np.int64)
                sb.fill(arr)
                to_alloc = sb.faces_disagree(arr, lattice_sign)
        stats.refinement_rounds = rounds
        stats.blocks_allocated = sb.count
        # Every evaluation ran inside the "refine" stage: report its bookkeeping alone.
        watch.seconds["refine"] -= watch.seconds["evaluate"]
        with watch("marching_cubes"):
            verts, faces = sb.mesh_blocks()
        return verts, faces, lambda: (sb.sign_grid(lattice_sign), sb.evaluated_grid())


def _unsigned(g: np.ndarray, level: float, inside_above: bool, logit: bool = False) -> np.ndarray:
    """Inverse of :func:`_signed` for messages (recovers the field values)."""
    if logit:
        x = (g + _logit(level)) if inside_above else (_logit(level) - g)
        return 1.0 / (1.0 + np.exp(-x))
    return (g + np.float32(level)) if inside_above else (np.float32(level) - g)


def far_evaluation_fraction(mesh: trimesh.Trimesh, grid: Grid, evaluated: Optional[np.ndarray], voxels: float,
                            sample: int = FAR_SAMPLE, seed: int = 0) -> float:
    """The share of evaluated grid points (``evaluated`` (X, Y, Z) bool; None: all of
    them, a dense grid) farther than ``voxels`` grid spacings from ``mesh``, estimated
    on a seeded sample of at most ``sample`` of them."""
    from .meshquery import MeshQuery

    rng = np.random.default_rng(seed)
    if evaluated is None:
        n = grid.num_points
        flat = rng.choice(n, size=min(sample, n), replace=False) if n > sample else np.arange(n)
        idx = np.stack(np.unravel_index(flat, grid.shape), 1)
    else:
        idx = np.argwhere(evaluated)
        if len(idx) > sample:
            idx = idx[rng.choice(len(idx), size=sample, replace=False)]
    if len(idx) == 0:
        return 0.0
    d = MeshQuery.from_trimesh(mesh, name="extracted surface").distance(grid.world(idx).astype(np.float64))
    return float(np.mean(d > voxels * grid.spacing))


def extract(field: Field, config: ExtractConfig | None = None, **overrides) -> Extraction:
    """Extract a mesh from ``field``: ``extract(field, resolution=256)``."""
    cfg = config or ExtractConfig()
    if overrides:
        cfg = ExtractConfig(**{**asdict(cfg), **overrides})
    return Extractor(cfg).extract(field)
