"""Depth maps as quantiles: the config, the pinball loss, the split of one map into
quantiles as the same function, and the carving interval they give."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from pifu.config import config_from_dict, config_to_dict
from pifu.model import build_model, quantiles_into
from pifu.train import depth_map_loss
from recon.errors import InputError

QUANTILES = (0.1, 0.5, 0.9)


def _noisy(model):
    for p in model.parameters():  # not a zero-initialised accident
        p.data.normal_(0, 0.1)
    return model.eval()


def test_quantile_configs_are_checked_and_old_formats_have_none(tiny_config):
    cfg = dataclasses.replace(tiny_config(), depth_maps=True, depth_quantiles=QUANTILES)
    cfg.validate()
    assert cfg.depth_map_count == 3
    assert cfg.feature_dim == dataclasses.replace(cfg, depth_quantiles=()).feature_dim + 4
    assert config_from_dict(json.loads(json.dumps(config_to_dict(cfg)))) == cfg
    for bad in ((0.5, 0.1), (0.0, 0.5), (0.5, 1.0), (0.5, 0.5), tuple(np.linspace(0.05, 0.95, 10))):
        with pytest.raises(InputError, match="depth_quantiles"):
            dataclasses.replace(cfg, depth_quantiles=bad).validate()
    with pytest.raises(InputError, match="need depth_maps"):
        dataclasses.replace(cfg, depth_maps=False).validate()
    old = config_to_dict(dataclasses.replace(cfg, depth_quantiles=()))
    del old["depth_quantiles"]
    old["format"] = "recon-pifu-config/3"
    assert config_from_dict(old).depth_quantiles == ()


def test_without_quantiles_the_loss_is_the_l1_error():
    """The reference: the mean absolute error over the pixels with a depth, per stack."""
    torch.manual_seed(0)
    target = torch.randn(2, 2, 5, 5)
    target[0, :, :2] = float("nan")
    pred = [torch.randn(2, 2, 5, 5), torch.randn(2, 2, 5, 5)]
    valid = torch.isfinite(target)
    ref = sum((p[valid] - target[valid]).abs().mean() for p in pred) / (2 * 0.02)
    torch.testing.assert_close(depth_map_loss(pred, target, 0.02), ref)
    # quantile 0.5 alone is the same loss
    torch.testing.assert_close(depth_map_loss(pred, target, 0.02, (0.5,)), ref)


def test_each_map_is_drawn_to_its_quantile():
    """Over constant maps, the pinball loss is least where each map is the empirical
    quantile of the targets it is trained on: front and back, every quantile."""
    rng = np.random.default_rng(0)
    front, back = rng.normal(-0.2, 0.05, 400), rng.exponential(0.1, 400)  # two different distributions
    target = torch.tensor(np.stack([front, back]), dtype=torch.float32)[None, :, :, None]  # (1, 2, 400, 1)
    grid = np.linspace(-0.5, 0.8, 1301)
    best = np.zeros((2, 3))
    for side in (0, 1):
        for j in range(3):
            losses = []
            for v in grid:
                pred = torch.zeros(1, 6, 400, 1)
                pred[:, :] = torch.tensor(np.where(np.arange(6) == 3 * side + j, v, 0.0), dtype=torch.float32)[:, None, None]
                losses.append(float(depth_map_loss([pred], target, 1.0, QUANTILES)))
            best[side, j] = grid[int(np.argmin(losses))]
    want = np.array([np.quantile(front, QUANTILES), np.quantile(back, QUANTILES)])
    np.testing.assert_allclose(best, want, atol=2e-3)


@pytest.mark.parametrize("facing", [False, True])
@pytest.mark.parametrize("quantiles", [QUANTILES, (0.25, 0.75)])
def test_split_into_quantiles_starts_as_the_one_map_model(tiny_config, facing, quantiles):
    """Every quantile map starts as its side's old map and the head computes the same
    occupancy on every stack; then the maps part when trained."""
    one = dataclasses.replace(tiny_config(), depth_maps=True, facing=facing)
    torch.manual_seed(0)
    old = _noisy(build_model(one))
    new = build_model(dataclasses.replace(one, depth_quantiles=quantiles)).eval()
    quantiles_into(new, old.state_dict())
    k = len(quantiles)
    img, pts = torch.randn(2, 3, 64, 64), torch.rand(2, 300, 3) * 2 - 1
    with torch.no_grad():
        a, b = old.encode(img), new.encode(img)
        for x, y in zip(new.query(b, pts, all_stacks=True), old.query(a, pts, all_stacks=True)):
            torch.testing.assert_close(x, y, rtol=0, atol=1e-5)
        for x, y in zip(new.depth_maps(b), old.depth_maps(a)):
            torch.testing.assert_close(x, y.repeat_interleave(k, 1), rtol=0, atol=1e-6)
        for x, y in zip(new.central_depth_maps(b), old.central_depth_maps(a)):
            torch.testing.assert_close(x, y, rtol=0, atol=1e-6)
        for x, y in zip(new.depth_bounds(b[-1], pts[..., :2]), old.depth_bounds(a[-1], pts[..., :2])):
            torch.testing.assert_close(x, y, rtol=0, atol=1e-6)
    # the split gaps learn apart: the head's gradient differs between a side's columns
    new.train()
    target = torch.randn(2, 2, 32, 32) * 0.1
    _, depth, _ = new(img, pts)
    depth_map_loss(depth, target, 0.02, quantiles).backward()
    w = new.depth_head.out.weight.grad[:, :, 0, 0]
    assert not torch.allclose(w[0], w[k - 1])
    with pytest.raises(ValueError, match="quantiles_into"):
        quantiles_into(build_model(one), old.state_dict())


def test_bounds_are_the_lowest_front_and_the_highest_back_map(tiny_config):
    cfg = dataclasses.replace(tiny_config(), depth_maps=True, depth_quantiles=QUANTILES)
    net = build_model(cfg).eval()
    with torch.no_grad():
        maps = net.encode(torch.randn(1, 3, 64, 64))
    c = cfg.encoder.channels
    for j, (f, b) in enumerate(((-0.1, 0.2), (-0.3, 0.1), (-0.2, 0.4))):  # maps not in order: the bounds still are
        maps[-1][:, c + j], maps[-1][:, c + 3 + j] = f, b
    xy = torch.zeros(1, 5, 2)
    front, back = net.depth_bounds(maps[-1], xy)
    torch.testing.assert_close(front, torch.full((1, 5), -0.3))
    torch.testing.assert_close(back, torch.full((1, 5), 0.4))
    central = net.central_depth_maps(maps)[-1]
    assert central.shape == (1, 2, 32, 32)
    torch.testing.assert_close(central[0, :, 16, 16], torch.tensor([-0.3, 0.1]))
