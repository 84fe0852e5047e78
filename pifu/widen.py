"""Function-preserving widening of the image encoder (Net2Net's aim; zero weights where it copies).

``widen_into(wide, narrow_state, narrow_cfg)`` starts a model whose encoder has ``k``
times the channels (stem, blocks, hourglasses, every map; ``k`` times the GroupNorm
groups, so each group keeps its size) from the weights of the narrow one, such that
the wide model computes exactly the narrow one's occupancy and depth maps:

* every old channel keeps its weights, and reads nothing from the new channels (those
  weights are zero), so the old channels compute what they did;
* the new channels keep their fresh initialisation; they read the old channels, and
  what they write into old channels starts at zero weight and is learnt (its gradient
  is the new channels' activation times the old channel's gradient, not zero);
* GroupNorm normalises each group on its own, so a group of old channels must map to
  one group of the wide model with no new channel in it. A ConvBlock's output is the
  concatenation of its three convolutions (C/2, C/4, C/4), so in the wide model the old
  channels sit at the start of each of the three parts, not in one run: the *block
  layout* below. Every map of the encoder's residual stream (each block's input and
  output, which identity skips add) uses that layout.

The heads keep their hidden widths (stage 10 found the MLP is not the limit); they gain
the new feature channels as input columns at zero weight.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from recon.errors import InputError

from .config import PifuConfig, config_to_dict
from .hourglass import ConvBlock, Hourglass
from .model import PixelAlignedIF

__all__ = ["block_layout", "widen_into", "widened_config", "width_factor"]


def widened_config(cfg: PifuConfig, factor: int) -> PifuConfig:
    """``cfg`` with ``factor`` times the encoder's channels, stem channels and groups."""
    if not (isinstance(factor, int) and factor >= 1):
        raise InputError(f"widen factor: expected an integer >= 1, got {factor!r}")
    e = cfg.encoder
    wide = dataclasses.replace(cfg, encoder=dataclasses.replace(
        e, channels=factor * e.channels, stem_channels=factor * e.stem_channels, groups=factor * e.groups))
    wide.validate()
    return wide


def width_factor(narrow: PifuConfig, wide: PifuConfig) -> int | None:
    """The factor ``k`` such that ``wide`` is ``narrow`` widened by it (names aside), else None."""
    e = narrow.encoder
    if wide.encoder.channels % e.channels:
        return None
    k = wide.encoder.channels // e.channels
    try:
        same = widened_config(dataclasses.replace(narrow, name=wide.name), k)
    except InputError:
        return None
    return k if config_to_dict(same) == config_to_dict(wide) else None


def block_layout(c_old: int, c_new: int) -> torch.Tensor:
    """Where a ConvBlock's ``c_old`` output channels sit among ``c_new``: its three parts
    (1/2, 1/4, the rest) each start their wide part. (c_old,) int64."""
    h, q = c_old // 2, c_old // 4
    hn, qn = c_new // 2, c_new // 4
    return torch.cat([torch.arange(h), hn + torch.arange(q), hn + qn + torch.arange(c_old - h - q)])


def _first(c: int) -> torch.Tensor:
    return torch.arange(c)


def _conv(src: nn.Module, dst: nn.Module, out_map: torch.Tensor, in_map: torch.Tensor) -> None:
    """dst (wide) takes src's weights at [out_map, in_map]; its other inputs of the old
    outputs get zero weight; its new outputs keep their initialisation."""
    w, wd = src.weight, dst.weight
    if w.shape[0] != len(out_map) or w.shape[1] != len(in_map) or wd.shape[2:] != w.shape[2:]:
        raise InputError(f"widen: layer of shape {tuple(w.shape)} cannot go into {tuple(wd.shape)}")
    wd[out_map] = 0.0
    wd[out_map[:, None], in_map[None, :]] = w
    if src.bias is not None:
        dst.bias[out_map] = src.bias


def _norm(src: nn.GroupNorm, dst: nn.GroupNorm, layout: torch.Tensor) -> None:
    """dst (wide) normalises src's channels, placed at ``layout``, exactly as src did:
    each old group must be one whole group of dst."""
    size, size_new = src.num_channels // src.num_groups, dst.num_channels // dst.num_groups
    groups = layout.view(src.num_groups, size)
    whole = (size == size_new) and bool(((groups[:, 0] % size == 0)
                                         & (groups == groups[:, :1] + torch.arange(size)).all(1)).all())
    if not whole:
        raise InputError(f"widen: GroupNorm of {src.num_channels} channels in {src.num_groups} groups does not map "
                         f"onto {dst.num_channels} in {dst.num_groups} (each group must keep its size)")
    dst.weight[layout] = src.weight
    dst.bias[layout] = src.bias


def _block(src: ConvBlock, dst: ConvBlock, in_map: torch.Tensor) -> torch.Tensor:
    """Widen one ConvBlock whose input sits at ``in_map``; returns its output's layout."""
    a, b, c = src.c1.out_channels, src.c2.out_channels, src.c3.out_channels
    out_map = block_layout(a + b + c, dst.c1.out_channels + dst.c2.out_channels + dst.c3.out_channels)
    _norm(src.n1, dst.n1, in_map)
    _conv(src.c1, dst.c1, _first(a), in_map)
    _norm(src.n2, dst.n2, _first(a))
    _conv(src.c2, dst.c2, _first(b), _first(a))
    _norm(src.n3, dst.n3, _first(b))
    _conv(src.c3, dst.c3, _first(c), _first(b))
    if isinstance(src.skip, nn.Sequential):
        _norm(src.skip[0], dst.skip[0], in_map)
        _conv(src.skip[2], dst.skip[2], out_map, in_map)
    elif not torch.equal(in_map, out_map):  # an identity skip adds input to output channel by channel
        raise InputError("widen: a block's identity skip needs its input in the block layout")
    return out_map


def _hourglass(src: Hourglass, dst: Hourglass, layout: torch.Tensor) -> None:
    for name in ("up", "low1", "low3"):
        _block(getattr(src, name), getattr(dst, name), layout)
    if isinstance(src.low2, Hourglass):
        _hourglass(src.low2, dst.low2, layout)
    else:
        _block(src.low2, dst.low2, layout)


def _columns(src: nn.Module, dst: nn.Module, in_map: torch.Tensor) -> None:
    """A layer whose outputs keep their width, with inputs placed at ``in_map``."""
    _conv(src, dst, _first(src.weight.shape[0]), in_map)


def widen_into(model: PixelAlignedIF, state: dict[str, torch.Tensor], narrow_cfg: PifuConfig) -> None:
    """Start ``model`` (a widened ``narrow_cfg``) from the narrow weights ``state`` so that
    it computes the same occupancy, depth maps and facing (see the module docstring)."""
    k = width_factor(narrow_cfg, model.cfg)
    if k is None or k == 1:
        raise InputError(f"widen: the model ({model.cfg.encoder.channels} channels) is not a widening of the "
                         f"weights' config ({narrow_cfg.encoder.channels} channels) by an integer factor > 1")
    narrow = PixelAlignedIF(narrow_cfg)
    narrow.load_state_dict(state)
    se, de = narrow.encoder, model.encoder
    s, c = narrow_cfg.encoder.stem_channels, narrow_cfg.encoder.channels
    c_new = model.cfg.encoder.channels
    stream = block_layout(c, c_new)  # the residual stream's layout (every hourglass map)
    with torch.no_grad():
        _conv(se.stem[0], de.stem[0], _first(s), _first(3))
        _norm(se.stem[1], de.stem[1], _first(s))
        x = _block(se.block1, de.block1, _first(s))
        x = _block(se.block2, de.block2, x)
        x = _block(se.block3, de.block3, x)
        if not torch.equal(x, stream):
            raise InputError("widen: the stem's last block does not end in the hourglasses' layout")
        for i in range(narrow_cfg.encoder.stacks):
            _hourglass(se.hourglasses[i], de.hourglasses[i], stream)
            _block(se.tops[i], de.tops[i], stream)
            _conv(se.lins[i][0], de.lins[i][0], stream, stream)
            _norm(se.lins[i][1], de.lins[i][1], stream)
            _conv(se.outs[i], de.outs[i], stream, stream)
        for src, dst in [*zip(se.back_feat, de.back_feat), *zip(se.back_out, de.back_out)]:
            _conv(src, dst, stream, stream)
        # the map a head reads: the features (stream layout), then what follows them
        # (depth maps, facing) shifted by the new channels
        extra = 3 if narrow_cfg.facing else 0
        if narrow.facing_head is not None:
            fs, fd = narrow.facing_head, model.facing_head
            _conv(fs.conv[0], fd.conv[0], _first(c), stream)
            _norm(fs.conv[1], fd.conv[1], _first(c))
            _conv(fs.conv[3], fd.conv[3], _first(c), _first(c))
            _norm(fs.conv[4], fd.conv[4], _first(c))
            _conv(fs.hidden, fd.hidden, _first(c), torch.cat([_first(c), c_new + _first(c)]))
            _columns(fs.out, fd.out, _first(c))
        if narrow.depth_head is not None:
            ds, dd = narrow.depth_head, model.depth_head
            mid = ds.hidden[0].out_channels
            _conv(ds.hidden[0], dd.hidden[0], _first(mid), torch.cat([stream, c_new + _first(extra)]))
            _norm(ds.hidden[1], dd.hidden[1], _first(mid))
            _columns(ds.out, dd.out, _first(mid))
        rest = narrow_cfg.feature_dim - c  # depth encoding, gaps, facing
        feat = torch.cat([stream, c_new + _first(rest)])
        hs, hd = narrow.head, model.head
        prev = 0  # a layer's input: the previous layer's output, then (first and skip layers) the feature
        for i, (src, dst) in enumerate(zip(hs.hidden, hd.hidden)):
            reads_feat = i == 0 or i in hs.skips
            _columns(src, dst, torch.cat([_first(prev), prev + feat]) if reads_feat else _first(prev))
            prev = src.weight.shape[0]
        _columns(hs.out, hd.out, _first(prev))
