"""Sparse voxel volumes and their 3D convolutions, in pure PyTorch.

Neural Body diffuses latent codes that sit on a few thousand body vertices through a
sparse 3D CNN. The usual libraries do not serve this CPU-only toolkit (``spconv``'s
CPU build gives wrong results with 2 threads and its backward needs a CUDA driver;
``open3d.ml`` needs a CUDA library), and a dense volume of a body at 5 mm is 2·10⁷
voxels of which about 1 % are occupied. So the volume is kept as what it is: the
integer coordinates of its active voxels and their features.

* :class:`SparseVolume`: ``coords`` (N, 3) int64 voxel indices (x, y, z), unique and
  sorted by their key, ``features`` (N, C), and the voxel size and origin in metres.
* :class:`SparseConv3d`: a 3×3×3 convolution. *Submanifold* (stride 1): the output
  has exactly the input's active sites, as in spconv's ``SubMConv3d``. *Strided*
  (stride 2, padding 1): the output sites are every voxel of the coarser grid that
  some input site reaches, as ``SparseConv3d`` does. The value at an output site is
  what ``torch.nn.functional.conv3d`` gives there on the dense grid with zeros at the
  inactive voxels (the tests check this, forward and backward).
* :func:`neighbour_pairs` builds the convolution's rule book (for each of the 27
  taps, which input feeds which output) by looking voxel keys up in the sorted keys
  (``torch.searchsorted``): no dense index volume is ever allocated.

The convolution gathers each tap's inputs, multiplies them by the tap's weight and
adds them into its outputs; autograd differentiates those three operations exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

__all__ = ["SparseVolume", "VoxelPooling", "SparseConv3d", "neighbour_pairs", "sample", "voxel_keys", "lookup", "KERNEL_OFFSETS"]

#: The 27 taps of a 3×3×3 kernel, (dx, dy, dz) in -1..1, in ``conv3d`` weight order
#: (``weight[:, :, dx + 1, dy + 1, dz + 1]`` with the volume's axes as (x, y, z)).
KERNEL_OFFSETS = torch.tensor([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)],
                              dtype=torch.int64)

#: Voxel coordinates must lie in [-2^20, 2^20): three 21-bit fields make one int64 key.
_BITS = 21
_OFFSET = 1 << (_BITS - 1)


def voxel_keys(coords: torch.Tensor) -> torch.Tensor:
    """One int64 key (N,) per voxel coordinate (N, 3), ordered as (x, y, z) lexicographically."""
    if coords.ndim != 2 or coords.shape[1] != 3:
        raise ValueError(f"coords: expected shape (N, 3), got {tuple(coords.shape)}")
    c = coords.to(torch.int64) + _OFFSET
    if c.numel() and (c.min() < 0 or c.max() >= (1 << _BITS)):
        raise ValueError(f"coords: voxel indices must lie in [-{_OFFSET}, {_OFFSET}), got "
                         f"{int(coords.min())} .. {int(coords.max())}")
    return (c[:, 0] << (2 * _BITS)) | (c[:, 1] << _BITS) | c[:, 2]


def lookup(sorted_keys: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    """The index of each of ``keys`` (M,) in ``sorted_keys`` (N,) (ascending, unique),
    or -1 where it is absent."""
    if len(sorted_keys) == 0:
        return torch.full_like(keys, -1)
    pos = torch.searchsorted(sorted_keys, keys).clamp(max=len(sorted_keys) - 1)
    return torch.where(sorted_keys[pos] == keys, pos, torch.full_like(pos, -1))


@dataclass
class SparseVolume:
    """Active voxels of a regular grid and their features.

    ``coords`` (N, 3) int64 voxel indices along x, y, z, unique and sorted by
    :func:`voxel_keys`; ``features`` (N, C); voxel ``(i, j, k)`` covers
    ``origin + voxel_size * ([i, j, k] + [0, 1))`` in metres."""

    coords: torch.Tensor
    features: torch.Tensor
    voxel_size: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.coords.ndim != 2 or self.coords.shape[1] != 3:
            raise ValueError(f"coords: expected shape (N, 3), got {tuple(self.coords.shape)}")
        if self.features.ndim != 2 or self.features.shape[0] != self.coords.shape[0]:
            raise ValueError(f"features: expected shape ({self.coords.shape[0]}, C), got {tuple(self.features.shape)}")
        if not self.voxel_size > 0:
            raise ValueError(f"voxel_size: expected a positive size in metres, got {self.voxel_size}")
        self.keys = voxel_keys(self.coords)
        if len(self.keys) > 1 and not bool((self.keys[1:] > self.keys[:-1]).all()):
            raise ValueError("coords: expected unique voxels sorted by voxel_keys (use SparseVolume.from_points)")
        # rule books by stride, and the coarser sites (see SparseConv3d), shared by volumes of the same sites
        self.rules: dict = {}

    @classmethod
    def from_points(cls, points: torch.Tensor, features: torch.Tensor, voxel_size: float,
                    origin=(0.0, 0.0, 0.0)) -> "SparseVolume":
        """Voxelise points (N, 3) in metres carrying features (N, C): points that share a
        voxel are merged by the mean of their features (Neural Body's codes on vertices)."""
        if points.ndim != 2 or points.shape[1] != 3 or features.shape[0] != points.shape[0]:
            raise ValueError(f"points (N, 3) and features (N, C): got {tuple(points.shape)} and "
                             f"{tuple(features.shape)}")
        return VoxelPooling(points, voxel_size, origin).pool(features)

    def with_features(self, features: torch.Tensor) -> "SparseVolume":
        """The same sites (and their cached rule books) with other features."""
        out = SparseVolume.__new__(SparseVolume)
        out.coords, out.features, out.voxel_size, out.origin = self.coords, features, self.voxel_size, self.origin
        if features.ndim != 2 or features.shape[0] != len(self.coords):
            raise ValueError(f"features: expected shape ({len(self.coords)}, C), got {tuple(features.shape)}")
        out.keys, out.rules = self.keys, self.rules
        return out

    def dense(self, lo: torch.Tensor, shape: tuple[int, int, int]) -> torch.Tensor:
        """The features as a dense (C, X, Y, Z) grid whose voxel (0, 0, 0) is ``lo`` (3,)
        (zeros at inactive voxels; for tests and small volumes)."""
        c = self.coords - lo.to(torch.int64)
        inside = ((c >= 0) & (c < torch.tensor(shape))).all(1)
        out = torch.zeros(self.features.shape[1], *shape, dtype=self.features.dtype, device=self.features.device)
        c = c[inside]
        out[:, c[:, 0], c[:, 1], c[:, 2]] = self.features[inside].T
        return out


class VoxelPooling:
    """The voxels of a fixed point set (N, 3), and the mean of per-point features over
    each: :meth:`pool` gives a :class:`SparseVolume` on the same sites (and therefore the
    same cached rule books) every time, for points that do not move (one video frame's
    vertices) while their features (the latent codes) train."""

    def __init__(self, points: torch.Tensor, voxel_size: float, origin=(0.0, 0.0, 0.0)) -> None:
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points: expected shape (N, 3), got {tuple(points.shape)}")
        o = torch.as_tensor(origin, dtype=points.dtype, device=points.device)
        coords = torch.floor((points.detach() - o) / voxel_size).to(torch.int64)
        keys = voxel_keys(coords)
        unique, self.inverse = torch.unique(keys, sorted=True, return_inverse=True)
        self.count = torch.zeros(len(unique), device=points.device).index_add_(
            0, self.inverse, torch.ones(len(keys), device=points.device))
        first = torch.zeros(len(unique), dtype=torch.int64, device=keys.device).scatter_(
            0, self.inverse, torch.arange(len(keys), device=keys.device))  # any one point of each voxel
        self.sites = SparseVolume(coords[first], torch.zeros(len(unique), 0, device=points.device), float(voxel_size),
                                  tuple(float(v) for v in origin))

    def pool(self, features: torch.Tensor) -> SparseVolume:
        """Per-point features (N, C) averaged per voxel, on :attr:`sites`."""
        if features.ndim != 2 or features.shape[0] != len(self.inverse):
            raise ValueError(f"features: expected shape ({len(self.inverse)}, C), got {tuple(features.shape)}")
        summed = features.new_zeros(len(self.count), features.shape[1]).index_add(0, self.inverse, features)
        return self.sites.with_features(summed / self.count.to(features.dtype)[:, None])


def neighbour_pairs(in_keys: torch.Tensor, out_coords: torch.Tensor, stride: int
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The rule book of a 3×3×3 convolution (padding 1) from the input sites whose
    sorted keys are ``in_keys`` (N,) to ``out_coords`` (M, 3) at ``stride``: ``(src,
    tap, dst)`` such that output site ``dst`` reads input site ``src`` through tap
    ``tap`` of :data:`KERNEL_OFFSETS`, i.e. ``src = stride * dst + offset[tap]``
    (conv3d's correspondence). All 27 taps are looked up in one search."""
    wanted = (out_coords[None] * stride + KERNEL_OFFSETS[:, None].to(out_coords.device)).reshape(-1, 3)
    idx = lookup(in_keys, voxel_keys(wanted))
    hit = torch.nonzero(idx >= 0)[:, 0]
    m = len(out_coords)
    return idx[hit], torch.div(hit, m, rounding_mode="floor"), hit % m


def _strided_sites(coords: torch.Tensor, stride: int) -> torch.Tensor:
    """Output sites (M, 3) of a 3×3×3, padding-1 convolution at ``stride``: every ``o``
    with some input at ``stride * o + offset``, sorted by key."""
    cand = (coords[:, None, :] - KERNEL_OFFSETS[None]).reshape(-1, 3)
    reachable = (cand % stride == 0).all(1)
    out = torch.div(cand[reachable], stride, rounding_mode="floor")
    keys = torch.unique(voxel_keys(out), sorted=True)
    mask = (1 << _BITS) - 1  # the keys decoded back into coordinates
    return torch.stack([(keys >> (2 * _BITS)) & mask, (keys >> _BITS) & mask, keys & mask], 1) - _OFFSET


class SparseConv3d(nn.Module):
    """A 3×3×3 sparse convolution, ``in_channels`` → ``out_channels``: submanifold at
    ``stride`` 1 (outputs at the input's sites), strided at 2 (outputs at every coarser
    voxel an input reaches; the volume's voxel size doubles). Weights are kept in
    ``conv3d``'s layout (out, in, 3, 3, 3) so that a dense convolution can check them."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, bias: bool = True) -> None:
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"stride: expected 1 (submanifold) or 2, got {stride}")
        self.stride = stride
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, 3, 3, 3))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        nn.init.kaiming_uniform_(self.weight, a=5 ** 0.5)  # conv3d's default

    def rule_book(self, volume: SparseVolume) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(out_coords, src, tap, dst)``: every (input, tap, output) triple of this
        convolution on the volume's sites, built once per site set and stride (a run of
        submanifold convolutions shares one)."""
        if self.stride not in volume.rules:
            out_coords = volume.coords if self.stride == 1 else _strided_sites(volume.coords, self.stride)
            volume.rules[self.stride] = (out_coords, *neighbour_pairs(volume.keys, out_coords, self.stride))
        return volume.rules[self.stride]

    def forward(self, volume: SparseVolume) -> SparseVolume:
        feats = volume.features
        c_in, c_out = self.weight.shape[1], self.weight.shape[0]
        if feats.shape[1] != c_in:
            raise ValueError(f"features: expected {c_in} channels, got {feats.shape[1]}")
        out_coords, src, tap, dst = self.rule_book(volume)
        # every input through all 27 taps in one product, then each triple's row gathered
        # and summed into its output (one pass, no per-tap copies of the output)
        taps = self.weight.permute(1, 2, 3, 4, 0).reshape(c_in, 27 * c_out)
        through = (feats @ taps).reshape(len(feats) * 27, c_out)
        # index_select, whose backward is an index_add (advanced indexing's is a much slower index_put)
        out = feats.new_zeros(len(out_coords), c_out).index_add_(0, dst, through.index_select(0, src * 27 + tap))
        if self.bias is not None:
            out = out + self.bias
        if self.stride == 1:  # the same sites: the rule book carries on to the next layer
            return volume.with_features(out)
        if "coarse" not in volume.rules:  # the coarser sites, kept with the rule book (and theirs with them)
            # coarse voxel o is centred on fine voxel 2o
            volume.rules["coarse"] = SparseVolume(out_coords, out.detach()[:, :0], volume.voxel_size * 2,
                                                  tuple(o - 0.5 * volume.voxel_size for o in volume.origin))
        return volume.rules["coarse"].with_features(out)


def sample(volume: SparseVolume, points: torch.Tensor) -> torch.Tensor:
    """Trilinear features (P, C) of ``volume`` at points (P, 3) in metres, from the
    features at voxel centres (``origin + voxel_size * (i + 0.5)``), inactive voxels
    counting as zero: what ``grid_sample`` gives on the dense volume, found through
    :func:`lookup` of the eight corners instead of a dense index volume."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape (P, 3), got {tuple(points.shape)}")
    origin = torch.as_tensor(volume.origin, dtype=points.dtype, device=points.device)
    u = (points - origin) / volume.voxel_size - 0.5
    base = torch.floor(u)
    frac = (u - base).to(volume.features.dtype)
    base = base.to(torch.int64)
    rows, cols, weights = [], [], []
    for corner in ((0, 0, 0), (0, 0, 1), (0, 1, 0), (0, 1, 1), (1, 0, 0), (1, 0, 1), (1, 1, 0), (1, 1, 1)):
        c = torch.tensor(corner, device=points.device)
        w = torch.where(c.bool(), frac, 1 - frac).prod(1)
        idx = lookup(volume.keys, voxel_keys(base + c))
        hit = torch.nonzero(idx >= 0)[:, 0]
        rows.append(hit)
        cols.append(idx[hit])
        weights.append(w[hit])
    rows, cols, weights = torch.cat(rows), torch.cat(cols), torch.cat(weights)
    out = volume.features.new_zeros(len(points), volume.features.shape[1])
    return out.index_add_(0, rows, volume.features.index_select(0, cols) * weights[:, None])
