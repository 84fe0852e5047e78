"""Ray-box intersection, ray sampling and alpha compositing (neuralbody.render) on
analytic cases: a unit box, constant and layered densities."""

import math

import pytest
import torch

from neuralbody.render import composite, ray_box, sample_depths

LO, HI = torch.zeros(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64)


def test_ray_box_near_and_far_on_known_rays():
    o = torch.tensor([[-2.0, 0.5, 0.5], [0.5, 0.5, 0.5], [-1.0, 2.0, 0.5], [2.0, 0.5, 0.5], [-1.0, -1.0, 0.5]],
                     dtype=torch.float64)
    d = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]], dtype=torch.float64)
    d = d / d.norm(dim=1, keepdim=True)
    near, far, hit = ray_box(o, d, LO, HI)
    assert hit.tolist() == [True, True, False, False, True]  # a parallel miss; the box behind the ray
    torch.testing.assert_close(near[:2], torch.tensor([2.0, 0.0], dtype=torch.float64))  # starts inside: 0
    torch.testing.assert_close(far[:2], torch.tensor([3.0, 0.5], dtype=torch.float64))
    torch.testing.assert_close(near[4], torch.tensor(math.sqrt(2), dtype=torch.float64))  # through the edge x = y
    torch.testing.assert_close(far[4], torch.tensor(2 * math.sqrt(2), dtype=torch.float64))


def test_ray_box_agrees_with_points_along_random_rays():
    g = torch.Generator().manual_seed(0)
    o = torch.rand(400, 3, generator=g, dtype=torch.float64) * 4 - 1.5
    d = torch.randn(400, 3, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=1, keepdim=True)
    near, far, hit = ray_box(o, d, LO, HI)
    s = torch.linspace(0, 1, 101, dtype=torch.float64)[1:-1]
    for i in torch.nonzero(hit)[:, 0]:
        p = o[i] + (near[i] + (far[i] - near[i]) * s)[:, None] * d[i]
        assert ((p >= -1e-9) & (p <= 1 + 1e-9)).all()  # between near and far: inside
        for t in (near[i] - 1e-3, far[i] + 1e-3):
            q = o[i] + t * d[i]
            if t > 0:
                assert not ((q >= 0) & (q <= 1)).all()  # just beyond either end: outside
    # a ray that misses never passes through the box in front of it
    for i in torch.nonzero(~hit)[:, 0]:
        p = o[i] + torch.linspace(0, 6, 600, dtype=torch.float64)[:, None] * d[i]
        assert not ((p > 1e-6) & (p < 1 - 1e-6)).all(1).any()


def test_samples_lie_one_per_bin():
    near, far = torch.tensor([0.5, 2.0]), torch.tensor([1.5, 2.5])
    t = sample_depths(near, far, 8, generator=torch.Generator().manual_seed(1))
    assert t.shape == (2, 8) and (t[:, 1:] > t[:, :-1]).all()
    bins = ((t - near[:, None]) / (far - near)[:, None] * 8).floor()
    assert torch.equal(bins, torch.arange(8.0).expand(2, 8))
    fixed = sample_depths(near, far, 4, stratified=False)
    torch.testing.assert_close(fixed[0], torch.tensor([0.5, 0.75, 1.0, 1.25]))


def test_constant_density_gives_beer_lambert_opacity_exactly():
    g = torch.Generator().manual_seed(2)
    near, far = torch.rand(50, generator=g, dtype=torch.float64), 1 + torch.rand(50, generator=g, dtype=torch.float64)
    t = sample_depths(near, far, 16, generator=g)
    sigma = 3.0
    out = composite(torch.full_like(t, sigma), torch.ones(*t.shape, 3, dtype=torch.float64), t, far)
    torch.testing.assert_close(out.opacity, 1 - torch.exp(-sigma * (far - t[:, 0])), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out.rgb, out.opacity[:, None].expand(-1, 3))
    torch.testing.assert_close(out.weights.sum(1), out.opacity)


def test_layers_composite_front_to_back_over_the_background():
    t = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    far = torch.tensor([2.0], dtype=torch.float64)
    a1, a2 = 0.25, 0.5  # the opacities of the two unit intervals
    density = torch.tensor([[-math.log(1 - a1), -math.log(1 - a2)]], dtype=torch.float64)
    rgb = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]], dtype=torch.float64)
    bg = torch.tensor([0, 0, 1.0], dtype=torch.float64)
    out = composite(density, rgb, t, far, background=bg)
    expected = a1 * rgb[0, 0] + (1 - a1) * a2 * rgb[0, 1] + (1 - a1) * (1 - a2) * bg
    torch.testing.assert_close(out.rgb[0], expected)
    torch.testing.assert_close(out.weights[0], torch.tensor([a1, (1 - a1) * a2], dtype=torch.float64))
    # an opaque wall at depth 0.7 on a fine sampling: the rendered depth finds it
    t = torch.linspace(0, 1, 1001, dtype=torch.float64)[None, :-1]
    wall = torch.where(t >= 0.7, 1e4, 0.0)
    assert composite(wall, torch.zeros(*t.shape, 3, dtype=torch.float64), t, torch.ones(1, dtype=torch.float64)
                     ).depth.item() == pytest.approx(0.7, abs=2e-3)


def test_compositing_is_differentiable_and_shapes_are_checked():
    t = sample_depths(torch.zeros(4), torch.ones(4), 8, stratified=False)
    density = torch.full_like(t, 0.5, requires_grad=True)
    out = composite(density, torch.rand(4, 8, 3), t, torch.ones(4))
    out.opacity.sum().backward()
    # d opacity / d sigma_i = delta_i * exp(-total optical depth): the same for every sample
    torch.testing.assert_close(density.grad, torch.full_like(t, 0.125 * math.exp(-0.5)))
    with pytest.raises(ValueError, match=r"density \(R, S\)"):
        composite(density[:, :4], torch.rand(4, 8, 3), t, torch.ones(4))
