"""Widening the encoder: the wide model starts as the narrow one and its new channels learn."""

import dataclasses

import pytest
import torch

from pifu.model import build_model
from pifu.widen import block_layout, widen_into, widened_config, width_factor
from recon.errors import InputError


def _noisy(model):
    for p in model.parameters():  # not a zero-initialised accident
        p.data.normal_(0, 0.1)
    return model.eval()


@pytest.mark.parametrize("factor", [2, 3])
@pytest.mark.parametrize("parts", [dict(), dict(depth_maps=True), dict(depth_maps=True, facing=True),
                                   dict(depth_maps=True, facing=True, depth_quantiles=(0.1, 0.5, 0.9))])
def test_widened_model_computes_the_narrow_model(tiny_config, factor, parts):
    cfg = dataclasses.replace(tiny_config(), **parts)
    torch.manual_seed(0)
    narrow = _noisy(build_model(cfg))
    wide = build_model(widened_config(cfg, factor)).eval()
    assert wide.encoder.cfg.channels == factor * cfg.encoder.channels
    widen_into(wide, narrow.state_dict(), cfg)
    img, pts = torch.randn(2, 3, 64, 64), torch.rand(2, 300, 3) * 2 - 1
    with torch.no_grad():
        a, b = narrow.encode(img), wide.encode(img)
        torch.testing.assert_close(wide.query(b, pts, all_stacks=True), narrow.query(a, pts, all_stacks=True),
                                   rtol=0, atol=1e-5)
        for x, y in zip(wide.depth_maps(b), narrow.depth_maps(a)):
            torch.testing.assert_close(x, y, rtol=0, atol=1e-5)
        for x, y in zip(wide.facings(b), narrow.facings(a)):
            torch.testing.assert_close(x, y, rtol=0, atol=1e-5)
        # the new channels are there and carry something: the wide map is not the narrow one padded with zeros
        c = cfg.encoder.channels
        new = torch.ones(factor * c, dtype=torch.bool)
        new[block_layout(c, factor * c)] = False
        assert b[-1][:, : factor * c][:, new].abs().mean() > 1e-3


def test_new_channels_learn(tiny_config):
    """The weights from new channels into old ones start at zero, but their gradient
    does not vanish, so one step of training changes what the old channels compute."""
    cfg = dataclasses.replace(tiny_config(), depth_maps=True)
    torch.manual_seed(0)
    narrow = _noisy(build_model(cfg))
    wide = build_model(widened_config(cfg, 2))
    widen_into(wide, narrow.state_dict(), cfg)
    c = cfg.encoder.channels
    old = block_layout(c, 2 * c)
    new = torch.ones(2 * c, dtype=torch.bool)
    new[old] = False
    w = wide.encoder.outs[-1].weight  # (2c, 2c, 1, 1): the features the head reads
    assert w[old][:, new].abs().max() == 0
    img, pts = torch.randn(2, 3, 64, 64), torch.rand(2, 300, 3) * 2 - 1
    occ, depth, _ = wide(img, pts)
    (sum(o.mean() for o in occ) + sum(d.mean() for d in depth)).backward()
    assert w.grad[old][:, new].abs().max() > 0
    head_in = wide.head.hidden[0].weight  # the head's columns of the new channels
    assert head_in[:, : 2 * c][:, new].abs().max() == 0 and head_in.grad[:, : 2 * c][:, new].abs().max() > 0


def test_only_whole_widenings_are_accepted(tiny_config):
    cfg = tiny_config()
    wide = widened_config(cfg, 2)
    assert width_factor(cfg, wide) == 2 and width_factor(cfg, cfg) == 1
    assert width_factor(wide, cfg) is None  # narrowing
    e = cfg.encoder
    for enc in (dataclasses.replace(e, channels=2 * e.channels, stem_channels=2 * e.stem_channels),  # groups kept
                dataclasses.replace(e, channels=2 * e.channels, groups=2 * e.groups),  # stem kept
                dataclasses.replace(wide.encoder, stacks=e.stacks + 1)):  # another architecture
        other = dataclasses.replace(cfg, encoder=enc)
        assert width_factor(cfg, other) is None
    other_head = dataclasses.replace(wide, head=dataclasses.replace(wide.head, hidden=(32, 32)))
    assert width_factor(cfg, other_head) is None
    model = build_model(cfg)
    with pytest.raises(InputError, match="not a widening"):
        widen_into(build_model(cfg), model.state_dict(), cfg)
    with pytest.raises(InputError, match="integer >= 1"):
        widened_config(cfg, 0)
