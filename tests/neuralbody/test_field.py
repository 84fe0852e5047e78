"""The band around the body (neuralbody.field.BodyBand) and the per-frame density field."""

import numpy as np
import torch

from neuralbody.config import named_config
from neuralbody.field import BodyBand, NeuralBodyField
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
    field = NeuralBodyField(net, volumes, lambda p: p, band, np.full(3, -1.0), np.full(3, 1.0), level=1.0)
    pts = torch.rand(3000, 3) * 2 - 1
    out = field(pts)
    keep = band.contains(pts)
    assert (out[~keep] == 0).all() and (out[keep] > 0).all()
    torch.testing.assert_close(out[keep], net.density(volumes, pts[keep]))
    assert field.evaluated == int(keep.sum()) and field.kind.value == "density"
