"""Where a frame's samples are evaluated (neuralbody.region) and the per-frame density field."""

import numpy as np
import pytest
import torch

from neuralbody.config import named_config
from neuralbody.field import NeuralBodyField
from neuralbody.region import BodyBand, SampleRegion
from neuralbody.model import NeuralBody


def test_the_band_holds_what_lies_near_a_vertex_and_nothing_far():
    g = torch.Generator().manual_seed(0)
    verts = torch.rand(300, 3, generator=g) * torch.tensor([0.4, 1.6, 0.3])
    band = BodyBand(verts, 0.1)
    pts = torch.rand(5000, 3, generator=g) * 2.4 - 0.7
    d = torch.cdist(pts.double(), verts.double()).min(1).values
    inside = band.contains(pts)
    assert inside[d < 0.1].all()  # everything within the band is kept
    assert not inside[d > 0.1 + 3 ** 0.5 * band.cell * 2].any()  # nothing much beyond it
    assert 0 < inside.float().mean() < 1


def test_the_field_is_zero_outside_the_band_and_the_network_inside():
    torch.manual_seed(0)
    verts = torch.randn(200, 3) * 0.2
    net = NeuralBody(named_config("cpu"), len(verts), 1).eval()
    with torch.no_grad():
        net.density_out.bias.fill_(5.0)  # a density the network gives everywhere
        volumes = net.encode(verts)
    band = BodyBand(verts, 0.05)
    field = NeuralBodyField(net, volumes, lambda p: p, SampleRegion("band", band), np.full(3, -1.0), np.full(3, 1.0), level=1.0)
    pts = torch.rand(3000, 3) * 2 - 1
    out = field(pts)
    keep = band.contains(pts)
    assert (out[~keep] == 0).all() and (out[keep] > 0).all()
    torch.testing.assert_close(out[keep], net.density(volumes, pts[keep]))
    assert field.evaluated == int(keep.sum()) and field.kind.value == "density"


class _BallHull:
    """A stand-in hull: the ball of radius 0.3 about (0, 0, 2) (world frame)."""

    def contains(self, world):
        return (world - torch.tensor([0.0, 0.0, 2.0])).norm(dim=1) < 0.3


def test_the_region_is_the_band_or_the_hull_or_the_whole_box():
    """band+hull keeps exactly the union (the band tested in the body frame, the hull in
    the world frame), band the band alone, box everything."""
    g = torch.Generator().manual_seed(1)
    verts = torch.rand(200, 3, generator=g) * 0.3
    shift = torch.tensor([0.0, 0.0, 2.0])  # world = body + shift
    band, hull = BodyBand(verts, 0.05), _BallHull()
    body = torch.rand(4000, 3, generator=g) * 1.2 - 0.45
    world = body + shift
    in_band, in_hull = band.contains(body), hull.contains(world)
    assert (in_band & ~in_hull).any() and (in_hull & ~in_band).any()  # the test sees both parts
    assert torch.equal(SampleRegion("band+hull", band, hull).contains(world, body), in_band | in_hull)
    assert torch.equal(SampleRegion("band", band).contains(world, body), in_band)
    assert SampleRegion("box").contains(world, body).all()
    with pytest.raises(ValueError, match="needs a band and a hull"):
        SampleRegion("band+hull", band)
