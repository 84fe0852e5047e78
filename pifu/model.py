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
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import HeadConfig, PifuConfig
from .hourglass import HourglassEncoder

__all__ = ["OccupancyHead", "DepthMapHead", "PixelAlignedIF", "sample_pixel_features", "build_model",
           "count_parameters", "state_for_wider_input", "depth_encoding"]


def sample_pixel_features(maps: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Bilinear features (B, C, N) of ``maps`` (B, C, h, w) at normalised image points
    ``xy`` (B, N, 2) (x right, y down, in [-1, 1]); zero outside the image."""
    if xy.ndim != 3 or xy.shape[-1] != 2:
        raise ValueError(f"xy: expected shape (B, N, 2), got {tuple(xy.shape)}")
    out = F.grid_sample(maps, xy.unsqueeze(2).to(maps.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)
    return out[..., 0]


def depth_encoding(z: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N) normalised depth → (B, 1 + 2k, N): z, then sin/cos(2^j π z) for j < k."""
    if k == 0:
        return z.unsqueeze(1)
    f = (2.0 ** torch.arange(k, device=z.device, dtype=z.dtype)) * math.pi
    a = z.unsqueeze(1) * f[None, :, None]
    return torch.cat([z.unsqueeze(1), torch.sin(a), torch.cos(a)], 1)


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
        return self.forward_with_hidden(feat, None, return_logits)[0]

    def forward_with_hidden(self, feat: torch.Tensor, layer: int | None, return_logits: bool = False):
        """``(occupancy (B, N), activation (B, H, N) of hidden layer ``layer``)`` (None
        for ``layer=None``): PIFuHD's Ω is such an activation of the coarse MLP."""
        x, kept = feat, None
        for i, lin in enumerate(self.hidden):
            if i in self.skips:
                x = torch.cat([x, feat], 1)
            x = F.leaky_relu(lin(x), self.slope)
            if i == layer:
                kept = x
        logits = self.out(x)[:, 0]
        return (logits if return_logits else torch.sigmoid(logits)), kept


class DepthMapHead(nn.Module):
    """Front and back depth maps (B, 2, h, w), normalised z, from a stack's features
    (B, C, h, w): a 3×3 convolution and a 1×1 one."""

    #: Initial depths (normalised) of the front and back surfaces: about ±7 cm on a
    #: 1.7 m subject, so an untrained head already says "a body about the centre plane".
    INITIAL_DEPTH = (-0.08, 0.08)

    def __init__(self, channels: int, groups: int) -> None:
        super().__init__()
        mid = channels // 2
        self.hidden = nn.Sequential(nn.Conv2d(channels, mid, 3, padding=1), nn.GroupNorm(groups, mid), nn.ReLU(True))
        self.out = nn.Conv2d(mid, 2, 1)
        nn.init.zeros_(self.out.weight)
        with torch.no_grad():
            self.out.bias.copy_(torch.tensor(self.INITIAL_DEPTH))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.out(self.hidden(feat))


class PixelAlignedIF(nn.Module):
    """PIFu: ``f(F(x_img), z) = occupancy``, one head shared by every stack's features."""

    def __init__(self, cfg: PifuConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.encoder = HourglassEncoder(cfg.encoder, cfg.in_channels)
        self.head = OccupancyHead(cfg.feature_dim, cfg.head)
        self.depth_head = DepthMapHead(cfg.encoder.channels, cfg.encoder.groups) if cfg.depth_maps else None

    def encode(self, images: torch.Tensor) -> list[torch.Tensor]:
        """images (B, I, S, S), S = ``cfg.image_size``, I = ``cfg.in_channels`` (RGB in
        [-1, 1], then with ``normal_maps`` the front and back normals, zero off the
        subject) → per-stack maps (B, C [+ 2], h, w): the features and, with
        ``depth_maps``, the front and back depth maps (:meth:`depth_maps`)."""
        s, i = self.cfg.image_size, self.cfg.in_channels
        if images.ndim != 4 or images.shape[1:] != (i, s, s):
            raise ValueError(f"images: expected shape (B, {i}, {s}, {s}), got {tuple(images.shape)}")
        if self.depth_head is None:
            return list(self.encoder(images))
        return [torch.cat([m, self.depth_head(m)], 1) for m in self.encoder(images)]

    def depth_maps(self, maps: list[torch.Tensor]) -> list[torch.Tensor]:
        """The per-stack front/back depth maps (B, 2, h, w) within :meth:`encode`'s maps
        (an empty list without ``depth_maps``)."""
        c = self.cfg.encoder.channels
        return [m[:, c : c + 2] for m in maps] if self.depth_head is not None else []

    def depth_bounds(self, m: torch.Tensor, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The predicted (front, back) depths, each (B, N), of one stack's maps ``m`` at
        normalised image points ``xy`` (B, N, 2) (a model with ``depth_maps``)."""
        c = self.cfg.encoder.channels
        d = sample_pixel_features(m[:, c : c + 2], xy)
        return d[:, 0], d[:, 1]

    def query(self, maps: list[torch.Tensor], points: torch.Tensor, *, all_stacks: bool = False, logits: bool = False,
              body: torch.Tensor | None = None):
        """Occupancy at normalised view points (B, N, 3): (B, N) from the last stack, or
        a list over stacks with ``all_stacks`` (intermediate supervision). ``body``
        (B, N, BODY_FEATURE_DIM): the body features at the points, for a model with
        ``body_features`` (:mod:`pifu.body_features`)."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        zn = points[..., 2].to(maps[0].dtype)
        z = self.depth_features(zn)
        chosen = maps if all_stacks else maps[-1:]
        out = [self.head(self._head_input(m, points, zn, z, body)[0], logits) for m in chosen]
        return out if all_stacks else out[0]

    def query_hidden(self, maps: list[torch.Tensor], points: torch.Tensor, layer: int, *, logits: bool = False,
                     body: torch.Tensor | None = None):
        """The last stack's occupancy (B, N) at normalised view points (B, N, 3) and the
        head's hidden activation (B, H, N) of ``layer`` there (PIFuHD's Ω)."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        zn = points[..., 2].to(maps[0].dtype)
        f = self._head_input(maps[-1], points, zn, self.depth_features(zn), body)[0]
        return self.head.forward_with_hidden(f, layer, logits)

    def depth_bounds_of(self, maps: list[torch.Tensor], xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`depth_bounds` of the last stack of :meth:`encode`'s ``maps``."""
        return self.depth_bounds(maps[-1], xy)

    @staticmethod
    def batch_size(maps: list[torch.Tensor]) -> int:
        return maps[0].shape[0]

    def query_with_depth(self, maps: list[torch.Tensor], points: torch.Tensor, body: torch.Tensor | None = None):
        """The last stack's occupancy (B, N) at normalised view points (B, N, 3), with
        the predicted (front, back) depths, each (B, N), at their pixels (one lookup for
        both; a model with ``depth_maps``)."""
        if self.depth_head is None:
            raise ValueError("query_with_depth: the model has no depth maps")
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
        zn = points[..., 2].to(maps[0].dtype)
        f, front, back = self._head_input(maps[-1], points, zn, self.depth_features(zn), body)
        return self.head(f, False), front, back

    def _head_input(self, m: torch.Tensor, points: torch.Tensor, zn: torch.Tensor, z: torch.Tensor,
                    body: torch.Tensor | None = None):
        """One stack's head input (B, D, N) at ``points``, and (with ``depth_maps``) the
        predicted (front, back) depths (B, N) sampled with it, else None."""
        c = self.cfg.encoder.channels
        f = sample_pixel_features(m, points[..., :2])  # every channel: slicing first would copy the maps
        parts = [f[:, :c], z]
        front = back = None
        if self.depth_head is not None:
            u = self.cfg.depth_gap_unit
            front, back = f[:, c], f[:, c + 1]
            parts += [((zn - front) / u)[:, None], ((back - zn) / u)[:, None]]
        if self.cfg.body_features:
            from .body_features import BODY_FEATURE_DIM

            want = (points.shape[0], points.shape[1], BODY_FEATURE_DIM)
            if body is None or tuple(body.shape) != want:
                raise ValueError(f"body: expected body features of shape {want}, "
                                 f"got {None if body is None else tuple(body.shape)}")
            parts.append(body.to(f.dtype).transpose(1, 2))
        elif body is not None:
            raise ValueError("body: this model reads no body features (config body_features is off)")
        return torch.cat(parts, 1), front, back

    def depth_features(self, z: torch.Tensor) -> torch.Tensor:
        """(B, N) normalised depth → (B, 1 + 2K, N) (:func:`depth_encoding`, K = ``depth_frequencies``)."""
        return depth_encoding(z, self.cfg.depth_frequencies)

    def forward(self, images: torch.Tensor, points: torch.Tensor, body: torch.Tensor | None = None):
        """Training forward: per-stack occupancy logits (B, N) and per-stack depth maps
        (B, 2, h, w) (empty without ``depth_maps``)."""
        maps = self.encode(images)
        return self.query(maps, points, all_stacks=True, logits=True, body=body), self.depth_maps(maps)


def state_for_wider_input(state: dict[str, torch.Tensor], model: nn.Module) -> dict[str, torch.Tensor]:
    """``state`` (of a model that saw fewer inputs: an RGB-only encoder, a head without
    body features) made to fit ``model`` (one that also sees normal maps and/or body
    features): each input convolution's weight (out, I_old, k, k) gets zero weights
    for the new channels (out, I_new, k, k), and each head layer's (out, D_old, 1) for
    the new features at the end of its input (they come last in the head's input, and
    the skip layers append that input last too), so the wider model starts as exactly
    the function ``state`` describes, with the new inputs free to enter as training
    finds them useful. Every other tensor must match in shape."""
    target = model.state_dict()
    if set(state) != set(target):
        raise ValueError(f"state: expected the tensors of the same model, differing in {sorted(set(state) ^ set(target))[:4]}")
    out = {}
    for key, t in target.items():
        w = state[key]
        if w.shape != t.shape:
            if w.ndim not in (3, 4) or w.shape[0] != t.shape[0] or w.shape[2:] != t.shape[2:] or w.shape[1] > t.shape[1]:
                raise ValueError(f"state[{key!r}]: shape {tuple(w.shape)} cannot widen to {tuple(t.shape)}")
            w = torch.cat([w, w.new_zeros(w.shape[0], t.shape[1] - w.shape[1], *w.shape[2:])], 1)
        out[key] = w
    return out


def build_model(cfg: PifuConfig) -> PixelAlignedIF:
    return PixelAlignedIF(cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
