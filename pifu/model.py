"""The pixel-aligned implicit function: encoder, pixel-aligned query, occupancy head.

Query points are given in *normalised view coordinates* (see :mod:`pifu.frame`):
``x, y`` in [-1, 1] across the image (``grid_sample``'s convention with
``align_corners=False``, so pixel ``i``'s centre is ``2 (i + 0.5) / W - 1``) and
``z`` the depth from the subject's centre plane in the same units. The head sees
``[feature(x, y), z]`` (optionally with sin/cos of z at ``depth_frequencies``
octaves) and returns the occupancy probability.

With ``depth_maps`` the encoder also predicts, per stack, the subject's front and
back depth maps (normalised z of the first and last surface along each pixel's ray),
supervised densely in training, and the head also sees the point's gaps to both,
``(z - front) / u`` and ``(back - z) / u`` (``u = depth_gap_unit``): positive
between the two surfaces. A pixel's depth is one regression target per pixel there,
where the occupancy loss teaches it only through the few points that fall on it.
With ``depth_quantiles`` (q1 < ... < qK) each side has K maps, one per quantile of
the depth the image leaves open (trained by the pinball loss), laid out as the K
front maps, then the K back maps; the head sees the gap to every one, and carving
keeps the interval from the lowest front map to the highest back map
(:meth:`PixelAlignedIF.depth_bounds`).

With ``facing`` each stack also predicts, from its features over the whole image
(:class:`FacingHead`), the direction the subject faces in the view (a 3-vector in normalised view
axes, supervised by the true one in training), and both the occupancy head and the
depth-map head see it. An orthographic image of a body and of its depth mirror
(front and back swapped) have the same silhouette; features that see only part of
the image cannot tell which one they look at, and a model without this hedged: at
oblique views it grew the depth-mirrored copy of the legs beside the true ones.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import HeadConfig, PifuConfig
from .hourglass import HourglassEncoder

__all__ = ["OccupancyHead", "DepthMapHead", "FacingHead", "PixelAlignedIF", "sample_pixel_features", "build_model",
           "count_parameters", "grow_into", "quantiles_into"]


def sample_pixel_features(maps: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Bilinear features (B, C, N) of ``maps`` (B, C, h, w) at normalised image points
    ``xy`` (B, N, 2) (x right, y down, in [-1, 1]); zero outside the image."""
    if xy.ndim != 3 or xy.shape[-1] != 2:
        raise ValueError(f"xy: expected shape (B, N, 2), got {tuple(xy.shape)}")
    out = F.grid_sample(maps, xy.unsqueeze(2).to(maps.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)
    return out[..., 0]


class OccupancyHead(nn.Module):
    """PIFu's SurfaceClassifier as 1×1 convolutions over points: leaky ReLU hidden
    layers, the input feature concatenated into the ``skip_layers``, sigmoid output."""

    def __init__(self, in_dim: int, cfg: HeadConfig) -> None:
        super().__init__()
        cfg.validate()
        self.skips = set(cfg.skip_layers)
        self.slope = cfg.negative_slope
        layers, prev = [], in_dim
        for i, width in enumerate(cfg.hidden):
            layers.append(nn.Conv1d(prev + (in_dim if i in self.skips else 0), width, 1))
            prev = width
        self.hidden = nn.ModuleList(layers)
        self.out = nn.Conv1d(prev, 1, 1)

    def forward(self, feat: torch.Tensor, return_logits: bool = False) -> torch.Tensor:
        """feat (B, D, N) → occupancy (B, N) in [0, 1] (or its logits)."""
        x = feat
        for i, layer in enumerate(self.hidden):
            if i in self.skips:
                x = torch.cat([x, feat], 1)
            x = F.leaky_relu(layer(x), self.slope)
        logits = self.out(x)[:, 0]
        return logits if return_logits else torch.sigmoid(logits)


class DepthMapHead(nn.Module):
    """Front and back depth maps (B, 2K, h, w), normalised z, from a stack's features
    (B, C, h, w): a 3×3 convolution and a 1×1 one; ``count`` (K) maps per side, the
    front ones first."""

    #: Initial depths (normalised) of the front and back surfaces: about ±7 cm on a
    #: 1.7 m subject, so an untrained head already says "a body about the centre plane".
    INITIAL_DEPTH = (-0.08, 0.08)

    def __init__(self, channels: int, groups: int, extra_inputs: int = 0, count: int = 1) -> None:
        super().__init__()
        mid = channels // 2
        self.hidden = nn.Sequential(nn.Conv2d(channels + extra_inputs, mid, 3, padding=1), nn.GroupNorm(groups, mid),
                                    nn.ReLU(True))
        self.out = nn.Conv2d(mid, 2 * count, 1)
        nn.init.zeros_(self.out.weight)
        with torch.no_grad():
            self.out.bias.copy_(torch.tensor(self.INITIAL_DEPTH).repeat_interleave(count))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.out(self.hidden(feat))


class FacingHead(nn.Module):
    """The direction the subject faces (B, 3), in normalised view axes (x right, y
    down, z into the image; unit length when trained), from a stack's features
    (B, C, h, w): two stride-2 3×3 convolutions, their mean and maximum over the image,
    two linear layers. The cues (face or hair, toes) are small: a plain average of the
    features held no orientation a linear or small MLP probe could find; the
    convolutions first make detectors whose maximum survives pooling. The hidden layer
    is leaky: the true facings average to zero over a set, and plain ReLUs found that
    constant by all dying (measured: every unit dead after 500 steps)."""

    NEGATIVE_SLOPE = 0.1

    def __init__(self, channels: int, groups: int) -> None:
        super().__init__()
        c = channels
        self.conv = nn.Sequential(
            nn.Conv2d(c, c, 3, stride=2, padding=1), nn.GroupNorm(groups, c), nn.ReLU(True),
            nn.Conv2d(c, c, 3, stride=2, padding=1), nn.GroupNorm(groups, c), nn.ReLU(True),
        )
        self.hidden = nn.Linear(2 * c, c)
        self.out = nn.Linear(c, 3)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        h = self.conv(feat)
        z = torch.cat([h.mean((2, 3)), h.amax((2, 3))], 1)
        return self.out(F.leaky_relu(self.hidden(z), self.NEGATIVE_SLOPE))


class PixelAlignedIF(nn.Module):
    """PIFu: ``f(F(x_img), z) = occupancy``, one head shared by every stack's features."""

    def __init__(self, cfg: PifuConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.encoder = HourglassEncoder(cfg.encoder)
        self.head = OccupancyHead(cfg.feature_dim, cfg.head)
        n_facing = 3 if cfg.facing else 0
        self.facing_head = FacingHead(cfg.encoder.channels, cfg.encoder.groups) if cfg.facing else None
        self.depth_head = (DepthMapHead(cfg.encoder.channels, cfg.encoder.groups, n_facing, cfg.depth_map_count)
                           if cfg.depth_maps else None)

    def encode(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images (B, 3, S, S) in [-1, 1], S = ``cfg.image_size`` → per-stack maps
        (B, C [+ 2K] [+ 3], h, w): the features; with ``depth_maps`` the front and back
        depth maps (:meth:`depth_maps`); with ``facing`` the facing direction, the same
        at every pixel (:meth:`facings`)."""
        s = self.cfg.image_size
        if images.ndim != 4 or images.shape[1:] != (3, s, s):
            raise ValueError(f"images: expected shape (B, 3, {s}, {s}), got {tuple(images.shape)}")
        out = []
        for m in self.encoder(images):
            extra = []
            if self.facing_head is not None:
                facing = self.facing_head(m)[:, :, None, None].expand(-1, -1, *m.shape[2:])
                extra.append(facing)
            if self.depth_head is not None:
                extra.insert(0, self.depth_head(torch.cat([m, *extra], 1)))
            out.append(torch.cat([m, *extra], 1) if extra else m)
        return out

    def depth_maps(self, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        """The per-stack front/back depth maps (B, 2K, h, w) within :meth:`encode`'s maps,
        K = ``cfg.depth_map_count``, the front ones first (an empty list without ``depth_maps``)."""
        c = self.cfg.encoder.channels
        return [m[:, c : c + 2 * self.cfg.depth_map_count] for m in maps] if self.depth_head is not None else []

    def central_depth_maps(self, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        """The per-stack front and back maps (B, 2, h, w) at the quantile nearest 0.5 (the
        L1 maps of a model without ``depth_quantiles``): the point estimate of the depths."""
        k, q = self.cfg.depth_map_count, self.cfg.depth_quantiles
        i = min(range(k), key=lambda j: abs(q[j] - 0.5)) if q else 0
        return [d[:, [i, k + i]] for d in self.depth_maps(maps)]

    def depth_bounds(self, m: torch.Tensor, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The carving interval (front, back), each (B, N), of one stack's maps ``m`` at
        normalised image points ``xy`` (B, N, 2): the lowest front and the highest back
        depth map there (a model with ``depth_maps``)."""
        c = self.cfg.encoder.channels
        return self._bounds(sample_pixel_features(m[:, c : c + 2 * self.cfg.depth_map_count], xy))

    def _bounds(self, depths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(front, back) (B, N) of sampled depth maps (B, 2K, N)."""
        k = self.cfg.depth_map_count
        return depths[:, :k].amin(1), depths[:, k:].amax(1)

    def facings(self, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        """The per-stack facing directions (B, 3) within :meth:`encode`'s maps (an empty
        list without ``facing``)."""
        return [m[:, -3:, 0, 0] for m in maps] if self.facing_head is not None else []

    def query(self, maps: list[torch.Tensor], points: torch.Tensor, *, all_stacks: bool = False, logits: bool = False):
        """Occupancy at normalised view points (B, N, 3): (B, N) from the last stack, or
        a list over stacks with ``all_stacks`` (intermediate supervision)."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        zn = points[..., 2].to(maps[0].dtype)
        z = self.depth_features(zn)
        chosen = maps if all_stacks else maps[-1:]
        out = [self.head(self._head_input(m, points, zn, z)[0], logits) for m in chosen]
        return out if all_stacks else out[0]

    def query_with_depth(self, maps: list[torch.Tensor], points: torch.Tensor):
        """The last stack's occupancy (B, N) at normalised view points (B, N, 3), with
        its carving interval (front, back), each (B, N), at their pixels
        (:meth:`depth_bounds`; one lookup for both; a model with ``depth_maps``)."""
        if self.depth_head is None:
            raise ValueError("query_with_depth: the model has no depth maps")
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        zn = points[..., 2].to(maps[0].dtype)
        f, front, back = self._head_input(maps[-1], points, zn, self.depth_features(zn))
        return self.head(f, False), front, back

    def _head_input(self, m: torch.Tensor, points: torch.Tensor, zn: torch.Tensor, z: torch.Tensor):
        """One stack's head input (B, D, N) at ``points``, and (with ``depth_maps``) the
        carving interval (front, back) (B, N) sampled with it, else None."""
        c = self.cfg.encoder.channels
        # the facing is one vector per image: read, not interpolated (zero padding would
        # fade it at the image's border)
        facing = [m[:, -3:, 0, 0, None].expand(-1, -1, points.shape[1])] if self.facing_head is not None else []
        f = sample_pixel_features(m, points[..., :2])  # every channel: slicing first would copy the maps
        if self.depth_head is None:
            return torch.cat([f[:, :c], z, *facing], 1), None, None
        u, k = self.cfg.depth_gap_unit, self.cfg.depth_map_count
        depths = f[:, c : c + 2 * k]
        gaps = [(zn[:, None] - depths[:, :k]) / u, (depths[:, k:] - zn[:, None]) / u]
        return torch.cat([f[:, :c], z, *gaps, *facing], 1), *self._bounds(depths)

    def depth_features(self, z: torch.Tensor) -> torch.Tensor:
        """(B, N) normalised depth → (B, 1 + 2K, N): z, then sin/cos(2^k π z) for k < K."""
        k = self.cfg.depth_frequencies
        if k == 0:
            return z.unsqueeze(1)
        f = (2.0 ** torch.arange(k, device=z.device, dtype=z.dtype)) * math.pi
        a = z.unsqueeze(1) * f[None, :, None]
        return torch.cat([z.unsqueeze(1), torch.sin(a), torch.cos(a)], 1)

    def forward(self, images: torch.Tensor, points: torch.Tensor):
        """Training forward: per-stack occupancy logits (B, N), per-stack depth maps
        (B, 2K, h, w) (empty without ``depth_maps``) and per-stack facing directions
        (B, 3) (empty without ``facing``)."""
        maps = self.encode(images)
        return self.query(maps, points, all_stacks=True, logits=True), self.depth_maps(maps), self.facings(maps)


def grow_into(model: PixelAlignedIF, state: dict[str, torch.Tensor]) -> None:
    """Start ``model`` from the weights ``state`` of the same config with fewer of the
    optional parts (``depth_maps``, ``facing``): every tensor is copied; the layers that
    gain inputs (the head's input-seeing layers, the depth head's first convolution)
    get them as trailing input columns at zero weight, and new parts keep their
    initialisation, so the model starts as the one it grew from."""
    own = model.state_dict()
    new_parts = tuple(p for p, m in (("depth_head.", model.depth_head), ("facing_head.", model.facing_head))
                      if m is not None and not any(k.startswith(p) for k in state))
    if not new_parts:
        raise ValueError("grow_into: the weights already have every part of the model; load them directly")
    extra = sorted(set(state) - set(own))
    missing = sorted(k for k in set(own) - set(state) if not k.startswith(new_parts))
    if extra or missing:
        raise ValueError(f"grow_into: weights do not match (unexpected {extra[:3]}, missing {missing[:3]})")
    with torch.no_grad():
        for k, v in state.items():
            dst = own[k]
            if dst.shape == v.shape:
                dst.copy_(v)
            elif (k.startswith("head.hidden.") or k == "depth_head.hidden.0.weight") and k.endswith(".weight") \
                    and dst.shape[0] == v.shape[0] and dst.shape[1] > v.shape[1] and dst.shape[2:] == v.shape[2:]:
                dst.zero_()
                dst[:, : v.shape[1]] = v
            else:
                raise ValueError(f"grow_into: {k} has shape {tuple(v.shape)}, expected {tuple(dst.shape)}")


def quantiles_into(model: PixelAlignedIF, state: dict[str, torch.Tensor]) -> None:
    """Start ``model``, a config with ``depth_quantiles``, from the weights ``state`` of
    the same config with one L1 map per side, as the same function: every quantile map
    starts as the old map of its side, and the head's old gap column is split evenly
    over the gaps to the K new maps (K equal gaps times w / K give the old w times the
    gap), so quantiles first part where training finds the depth uncertain."""
    cfg, own = model.cfg, model.state_dict()
    k = cfg.depth_map_count
    if not cfg.depth_quantiles or set(state) != set(own):
        raise ValueError("quantiles_into: expected a model with depth_quantiles and the weights of its one-map config")
    a = cfg.encoder.channels + 1 + 2 * cfg.depth_frequencies  # the head's input columns before the gaps
    old_dim = cfg.feature_dim - 2 * k + 2

    def head_columns(w: torch.Tensor, offset: int) -> torch.Tensor:
        """A head layer's weight (out, offset + old_dim, 1) with its input columns moved
        to the new layout (out, offset + feature_dim, 1)."""
        gaps = [w[:, offset + a + s : offset + a + s + 1].expand(-1, k, -1) / k for s in (0, 1)]
        return torch.cat([w[:, : offset + a], *gaps, w[:, offset + a + 2 :]], 1)

    with torch.no_grad():
        for name, v in state.items():
            dst = own[name]
            if name in ("depth_head.out.weight", "depth_head.out.bias"):
                v = v.repeat_interleave(k, 0)
            elif name.startswith("head.hidden.") and name.endswith(".weight") and v.shape[1] != dst.shape[1]:
                v = head_columns(v, v.shape[1] - old_dim)
            if v.shape != dst.shape:
                raise ValueError(f"quantiles_into: {name} has shape {tuple(v.shape)}, expected {tuple(dst.shape)} "
                                 f"after the split")
            dst.copy_(v)


def build_model(cfg: PifuConfig) -> PixelAlignedIF:
    return PixelAlignedIF(cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
