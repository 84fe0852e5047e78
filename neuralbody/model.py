"""Neural Body's network: structured latent codes on the body's vertices, a sparse CNN
that diffuses them, and MLPs that decode a query point's feature into density and
colour (Peng et al., CVPR 2021).

Frames. Everything here is in the *body frame* of a video frame: world points moved
by ``-Th`` and rotated by ``R(Rh)ᵀ`` (ZJU-MoCap's ``params``), where the posed
vertices are near the origin whatever the subject's place in the world; see
:func:`to_body_frame`.

Per frame the ``V`` codes (``code_dim``) sit on the posed vertices (V, 3), are
voxelised at ``voxel_size_m`` (codes sharing a voxel are averaged) and pass through
two submanifold convolutions and the stride-2 stages; a point's feature is the
trilinear sample of every stage volume, concatenated (``feature_dim``). The density
MLP maps it to ``σ ≥ 0`` (ReLU) and a hidden feature (with ``geometry="sdf"`` it
maps it to a signed distance ``d`` in metres, positive outside, and ``σ`` is VolSDF's
``Ψ_β(-d) / β``: :func:`laplace_density`); the colour MLP joins that
feature with the frame's appearance latent, then with the encoded view direction and
position, and returns RGB in [0, 1].
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.profiler import record_function  # stage labels for recon bench video-step --profile; ~6 µs each

from .config import NeuralBodyConfig
from .sparse import SparseConv3d, SparseVolume, VoxelPooling, sample

__all__ = ["SparseBlock", "LatentDiffusion", "NeuralBody", "positional_encoding", "to_body_frame", "rotation_matrix",
           "laplace_density"]


def laplace_density(sdf: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """VolSDF's density (per metre) of signed distances ``sdf`` (metres, positive
    outside): ``Ψ_β(-d) / β`` with Ψ_β the CDF of a zero-mean Laplace of scale ``β`` (m):
    ``1 / (2β)`` on the surface, ``→ 1/β`` deep inside, ``→ 0`` outside."""
    tail = 0.5 * torch.exp(-sdf.abs() / beta)
    return torch.where(sdf >= 0, tail, 1.0 - tail) / beta


def rotation_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """(3, 3) rotation of an axis-angle vector (3,) (Rodrigues)."""
    theta = axis_angle.norm()
    if float(theta) < 1e-12:
        return torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    k = axis_angle / theta
    K = torch.zeros(3, 3, dtype=axis_angle.dtype, device=axis_angle.device)
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -k[2], k[1], k[2], -k[0], -k[1], k[0]
    return torch.eye(3, dtype=K.dtype, device=K.device) + torch.sin(theta) * K + (1 - torch.cos(theta)) * (K @ K)


def to_body_frame(points: torch.Tensor, Rh: torch.Tensor, Th: torch.Tensor) -> torch.Tensor:
    """World points (N, 3) in the body frame: ``R(Rh)ᵀ (x - Th)``; ``Rh`` axis-angle (3,),
    ``Th`` (3,) metres."""
    R = rotation_matrix(Rh.reshape(3).to(points.dtype))
    return (points - Th.reshape(1, 3).to(points.dtype)) @ R


def positional_encoding(x: torch.Tensor, octaves: int) -> torch.Tensor:
    """(N, D) → (N, D (1 + 2 octaves)): x, then sin and cos of 2^k π x for k < octaves."""
    if octaves == 0:
        return x
    f = (2.0 ** torch.arange(octaves, dtype=x.dtype, device=x.device)) * math.pi
    a = (x[:, None, :] * f[None, :, None]).reshape(len(x), octaves * x.shape[1])
    return torch.cat([x, torch.sin(a), torch.cos(a)], 1)


class SparseBlock(nn.Module):
    """Sparse 3×3×3 convolution, BatchNorm over the active sites, ReLU."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv = SparseConv3d(in_channels, out_channels, stride, bias=False)
        self.norm = nn.BatchNorm1d(out_channels)

    def forward(self, volume: SparseVolume) -> SparseVolume:
        out = self.conv(volume)
        return out.with_features(F.relu(self.norm(out.features)))


class LatentDiffusion(nn.Module):
    """The sparse CNN: two submanifold blocks at ``stem_channels``, then per stage a
    stride-2 block and ``stage_convs`` submanifold ones; returns every stage's volume."""

    def __init__(self, cfg: NeuralBodyConfig) -> None:
        super().__init__()
        self.stem = nn.Sequential(SparseBlock(cfg.code_dim, cfg.stem_channels),
                                  SparseBlock(cfg.stem_channels, cfg.stem_channels))
        stages, prev = [], cfg.stem_channels
        for width, convs in zip(cfg.stage_channels, cfg.stage_convs):
            stages.append(nn.Sequential(SparseBlock(prev, width, stride=2),
                                        *(SparseBlock(width, width) for _ in range(convs))))
            prev = width
        self.stages = nn.ModuleList(stages)

    def forward(self, volume: SparseVolume) -> list[SparseVolume]:
        x = self.stem(volume)
        out = []
        for stage in self.stages:
            x = stage(x)
            out.append(x)
        return out


class NeuralBody(nn.Module):
    """One subject: ``vertices`` latent codes (shared by every frame) and ``frames``
    appearance latents, the sparse CNN and the decoders."""

    def __init__(self, cfg: NeuralBodyConfig, vertices: int, frames: int) -> None:
        super().__init__()
        cfg.validate()
        if vertices < 1 or frames < 1:
            raise ValueError(f"vertices and frames: expected positive counts, got {vertices} and {frames}")
        self.cfg = cfg
        self._sites: dict[int, VoxelPooling] = {}  # per frame, see encode
        self.codes = nn.Embedding(vertices, cfg.code_dim)
        self.frame_latents = nn.Embedding(frames, cfg.frame_latent_dim)
        self.diffusion = LatentDiffusion(cfg)
        layers, prev = [], cfg.feature_dim
        for width in cfg.density_hidden:
            layers += [nn.Linear(prev, width), nn.ReLU(True)]
            prev = width
        self.trunk = nn.Sequential(*layers)
        self.density_out = nn.Linear(prev, 1)  # density, or signed distance (m) with geometry "sdf"
        if cfg.geometry == "sdf":
            self.log_beta = nn.Parameter(torch.tensor(math.log(cfg.sdf_beta_init_m)))
        c0, c1 = cfg.colour_hidden
        self.colour_feature = nn.Linear(prev, c0)
        self.colour_latent = nn.Linear(c0 + cfg.frame_latent_dim, c0)
        view_dim = 3 * (1 + 2 * cfg.view_frequencies)
        pos_dim = 3 * (1 + 2 * cfg.position_frequencies)
        self.colour_view = nn.Linear(c0 + view_dim + pos_dim, c1)
        self.colour_out = nn.Linear(c1, 3)

    def encode(self, vertices_body: torch.Tensor, frame: int | None = None) -> list[SparseVolume]:
        """The stage volumes of one frame from its posed vertices (V, 3) in the body frame.
        With ``frame``, the frame's voxel sites and rule books are built once and kept
        (a frame's vertices do not move; only the codes train): pass it only for
        vertices that are the same every time."""
        if vertices_body.shape != (self.codes.num_embeddings, 3):
            raise ValueError(f"vertices: expected shape ({self.codes.num_embeddings}, 3) (the model's vertex count), "
                             f"got {tuple(vertices_body.shape)}")
        pooling = self._sites.get(frame) if frame is not None else None
        if pooling is None:
            pooling = VoxelPooling(vertices_body.to(self.codes.weight.dtype), self.cfg.voxel_size_m)
            if frame is not None:
                self._sites[frame] = pooling
        return self.diffusion(pooling.pool(self.codes.weight))

    def features(self, volumes: list[SparseVolume], points: torch.Tensor) -> torch.Tensor:
        """(P, feature_dim): every stage volume sampled at body-frame points (P, 3)."""
        return torch.cat([sample(v, points) for v in volumes], 1)

    @property
    def is_sdf(self) -> bool:
        """Whether the geometry head predicts a signed distance (else a density)."""
        return self.cfg.geometry == "sdf"

    def beta(self) -> torch.Tensor:
        """The Laplace density's scale β (m) of an SDF model, at least ``sdf_beta_min_m``."""
        return self.log_beta.exp().clamp(min=self.cfg.sdf_beta_min_m)

    def _sigma(self, raw: torch.Tensor) -> torch.Tensor:
        return laplace_density(raw, self.beta()) if self.is_sdf else F.relu(raw)

    def density(self, volumes: list[SparseVolume], points: torch.Tensor) -> torch.Tensor:
        """σ (P,) ≥ 0 per metre at body-frame points (P, 3)."""
        return self._sigma(self.density_out(self.trunk(self.features(volumes, points)))[:, 0])

    def signed_distance(self, volumes: list[SparseVolume], points: torch.Tensor) -> torch.Tensor:
        """d (P,) in metres, positive outside, at body-frame points (P, 3); SDF models only."""
        if not self.is_sdf:
            raise ValueError("signed_distance: this model predicts a density (geometry 'density'), not a distance")
        return self.density_out(self.trunk(self.features(volumes, points)))[:, 0]

    def forward(self, vertices_body: torch.Tensor, points: torch.Tensor, view_dirs: torch.Tensor,
                frame: int, probes: torch.Tensor | None = None):
        """(σ (P,), rgb (P, 3)) at body-frame points (P, 3) seen along unit body-frame
        directions (P, 3), in video frame ``frame`` whose posed vertices are
        ``vertices_body`` (V, 3): :meth:`encode` then :meth:`decode` (one call, so that
        DDP sees the whole computation). With ``probes`` (Q, 3) (SDF models), the signed
        distances (Q,) there come third, from the same volumes (the eikonal loss's)."""
        with record_function("nb.encode"):
            volumes = self.encode(vertices_body, frame)
        sigma, rgb = self.decode(volumes, points, view_dirs, frame)
        if probes is None:
            return sigma, rgb
        with record_function("nb.eikonal"):
            return sigma, rgb, self.signed_distance(volumes, probes)

    def decode(self, volumes: list[SparseVolume], points: torch.Tensor, view_dirs: torch.Tensor,
               frame: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(σ (P,), rgb (P, 3)) from a frame's encoded volumes."""
        with record_function("nb.features"):
            features = self.features(volumes, points)
        with record_function("nb.mlp"):
            h = self.trunk(features)
            sigma = self._sigma(self.density_out(h)[:, 0])
            latent = self.frame_latents.weight[frame][None].expand(len(points), -1)
            c = F.relu(self.colour_latent(torch.cat([self.colour_feature(h), latent], 1)))
            c = torch.cat([c, positional_encoding(view_dirs, self.cfg.view_frequencies),
                           positional_encoding(points, self.cfg.position_frequencies)], 1)
            rgb = torch.sigmoid(self.colour_out(F.relu(self.colour_view(c))))
        return sigma, rgb
