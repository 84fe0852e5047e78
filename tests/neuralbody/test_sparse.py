"""The pure-PyTorch sparse convolution and lookup (neuralbody.sparse) against dense
references: torch.nn.functional.conv3d and grid_sample on the densified volume, forward
and backward, at 1 and 2 threads."""

import pytest
import torch
import torch.nn.functional as F

from neuralbody.sparse import SparseConv3d, SparseVolume, sample, voxel_keys


def _volume(n=60, channels=3, extent=7, seed=0, dtype=torch.float64):
    """Random active voxels in a box of ``extent``^3 (negative coordinates included)."""
    g = torch.Generator().manual_seed(seed)
    coords = torch.randint(-3, extent - 3, (n, 3), generator=g)
    keys, first = torch.unique(voxel_keys(coords), sorted=True, return_inverse=True)
    pick = torch.zeros(len(keys), dtype=torch.int64).scatter_(0, first, torch.arange(len(coords)))
    coords = coords[pick]
    feats = torch.randn(len(coords), channels, generator=g, dtype=dtype, requires_grad=True)
    return SparseVolume(coords, feats, 0.01, (0.1, -0.2, 0.3))


LO, SHAPE = torch.tensor([-4, -4, -4]), (10, 10, 10)  # a dense box holding every site with a margin


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("stride", [1, 2])
def test_sparse_conv_equals_dense_conv3d_at_the_active_sites(stride, threads):
    torch.set_num_threads(threads)
    vol = _volume()
    conv = SparseConv3d(3, 5, stride=stride).double()
    out = conv(vol)
    dense_in = vol.dense(LO, SHAPE)[None]  # (1, C, X, Y, Z)
    ref = F.conv3d(dense_in, conv.weight, conv.bias, stride=stride, padding=1)[0]
    # the dense output's voxel j sits at input voxel stride * j + LO... for stride 2 the grid
    # starts at LO (even), so output site o is dense index o - LO / 2
    lo_out = LO // stride
    idx = out.coords - lo_out
    torch.testing.assert_close(out.features, ref[:, idx[:, 0], idx[:, 1], idx[:, 2]].T, rtol=1e-12, atol=1e-12)
    if stride == 1:
        assert torch.equal(out.coords, vol.coords)  # submanifold: the input's sites
    else:  # every coarse voxel any input reaches, and no other carries anything but the bias
        active = (vol.dense(LO, SHAPE).abs().sum(0) > 0).double()[None, None]
        reached = F.conv3d(active, torch.ones(1, 1, 3, 3, 3, dtype=torch.float64), stride=2, padding=1)[0, 0] > 0
        assert int(reached.sum()) == len(out.coords)
        assert reached[idx[:, 0], idx[:, 1], idx[:, 2]].all()
        assert out.voxel_size == pytest.approx(0.02) and out.origin == pytest.approx((0.095, -0.205, 0.295))
    # backward: the same gradients of the features and the weights as the dense path
    g = torch.randn_like(out.features)
    (out.features * g).sum().backward()
    sparse_grads = (vol.features.grad.clone(), conv.weight.grad.clone(), conv.bias.grad.clone())
    vol.features.grad, conv.weight.grad, conv.bias.grad = None, None, None
    dense_in = vol.dense(LO, SHAPE)[None]
    ref = F.conv3d(dense_in, conv.weight, conv.bias, stride=stride, padding=1)[0]
    (ref[:, idx[:, 0], idx[:, 1], idx[:, 2]].T * g).sum().backward()
    for a, b in zip(sparse_grads, (vol.features.grad, conv.weight.grad, conv.bias.grad)):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    torch.set_num_threads(2)


def test_stacked_convolutions_keep_matching_the_dense_network():
    """Two submanifold convs then a strided one: the sparse net computes the dense net's
    values at its sites (a submanifold conv is not a dense conv: inactive sites stay
    inactive, so the reference zeroes them after each submanifold layer)."""
    vol = _volume(n=80, channels=4, seed=3)
    convs = [SparseConv3d(4, 6).double(), SparseConv3d(6, 6).double(), SparseConv3d(6, 8, stride=2).double()]
    out = vol
    for c in convs:
        out = c(out)
    active = (vol.dense(LO, SHAPE).abs().sum(0) > 0).double()
    x = vol.dense(LO, SHAPE)[None]
    for c in convs[:2]:
        x = F.conv3d(x, c.weight, c.bias, padding=1) * active
    x = F.conv3d(x, convs[2].weight, convs[2].bias, stride=2, padding=1)[0]
    idx = out.coords - LO // 2
    torch.testing.assert_close(out.features, x[:, idx[:, 0], idx[:, 1], idx[:, 2]].T, rtol=1e-10, atol=1e-10)


def test_sample_is_grid_sample_on_the_dense_volume():
    vol = _volume(n=120, channels=2, seed=5)
    dense = vol.dense(LO, SHAPE)
    g = torch.Generator().manual_seed(1)
    # points over the box, in metres: voxel i's centre is origin + size * (i + 0.5)
    u = torch.rand(500, 3, generator=g, dtype=torch.float64) * 9 - 4.5  # voxel-index units, box and margin
    points = torch.tensor(vol.origin, dtype=torch.float64) + vol.voxel_size * (u + 0.5)
    got = sample(vol, points)
    # grid_sample with align_corners=True: dense index j at normalised 2 j / (n - 1) - 1; order (z, y, x)
    j = u - LO.double()
    n = torch.tensor(SHAPE, dtype=torch.float64)
    grid = (2 * j / (n - 1) - 1).flip(1)[None, None, None]
    ref = F.grid_sample(dense[None], grid, mode="bilinear", padding_mode="zeros", align_corners=True)[0, :, 0, 0].T
    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
    got.sum().backward()  # differentiable in the features
    assert vol.features.grad is not None and vol.features.grad.abs().sum() > 0


def test_points_merge_into_voxels_by_the_mean_and_bad_inputs_are_named():
    pts = torch.tensor([[0.001, 0.001, 0.001], [0.004, 0.002, 0.003], [0.012, 0.0, 0.0]])
    feats = torch.tensor([[1.0], [3.0], [5.0]])
    vol = SparseVolume.from_points(pts, feats, 0.005)
    assert vol.coords.tolist() == [[0, 0, 0], [2, 0, 0]] and vol.features[:, 0].tolist() == [2.0, 5.0]
    with pytest.raises(ValueError, match=r"coords: expected shape \(N, 3\)"):
        SparseVolume(torch.zeros(4, 2, dtype=torch.int64), torch.zeros(4, 1), 0.01)
    with pytest.raises(ValueError, match="sorted"):
        SparseVolume(torch.tensor([[1, 0, 0], [0, 0, 0]]), torch.zeros(2, 1), 0.01)
    with pytest.raises(ValueError, match="expected 3 channels"):
        SparseConv3d(3, 4)(vol)
    with pytest.raises(ValueError, match="voxel indices must lie"):
        voxel_keys(torch.tensor([[1 << 22, 0, 0]]))
