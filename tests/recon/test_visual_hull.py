"""The visual hull of masks (recon.visual_hull.MaskHull) on an analytic scene: a ball
seen by cameras around it, whose silhouettes are exact discs."""

import numpy as np
import pytest
import torch

from recon.camera import PinholeCamera
from recon.visual_hull import MaskHull

RADIUS = 0.3


def _ring(n: int, size: int = 96) -> list:
    """n cameras on a ring of radius 3 m looking at the origin (y down, z forward)."""
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        centre = np.array([3 * np.sin(a), 0.0, -3 * np.cos(a)])
        z = -centre / np.linalg.norm(centre)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        K = np.array([[120.0, 0, size / 2], [0, 120.0, size / 2], [0, 0, 1]])
        cams.append(PinholeCamera(K=K, R=R, t=-R @ centre, width=size, height=size))
    return cams


def _silhouette(cam) -> np.ndarray:
    """The ball's exact mask: pixels whose centre ray passes within RADIUS of the origin."""
    v, u = np.mgrid[0:cam.height, 0:cam.width] + 0.5
    d = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], np.ones_like(u)], -1)
    d = d @ cam.R  # world directions
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    c = -cam.R.T @ cam.t
    closest = c - (d @ c)[..., None] * d  # the ray's nearest point to the origin
    return np.linalg.norm(closest, axis=-1) < RADIUS


def test_the_hull_holds_the_ball_and_tightens_with_more_cameras():
    g = torch.Generator().manual_seed(0)
    pts = (torch.rand(20000, 3, generator=g) * 1.4 - 0.7).double()
    r = pts.norm(dim=1)
    # points of the shell just outside the ball, where more views carve more
    d = torch.nn.functional.normalize(torch.randn(20000, 3, generator=g).double(), dim=1)
    shell = d * (RADIUS + 0.01 + 0.1 * torch.rand(20000, 1, generator=g).double())
    shares = []
    for n in (4, 8, 16):
        cams = _ring(n)
        hull = MaskHull(cams, [_silhouette(c) for c in cams])
        inside = hull.contains(pts)
        assert inside[r < RADIUS - 0.02].all()  # the object is always inside its hull
        assert not inside[r > RADIUS * 2 ** 0.5 + 0.02].any()  # two orthogonal views bound it already
        shares.append(float(hull.contains(shell).double().mean()))
    assert shares[0] > shares[1] > shares[2] > 0, shares


def test_dilation_grows_the_hull_and_unseen_points_are_not_carved():
    cams = _ring(4)
    masks = [_silhouette(c) for c in cams]
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.36, 0.0, 0.0], [0.0, 0.5, 0.0]], dtype=torch.float64)
    # (0.36, 0, 0) is about 3.6 px outside the silhouettes seen from the side cameras
    assert MaskHull(cams, masks).contains(pts).tolist() == [True, False, False]
    assert MaskHull(cams, masks, dilate_px=6).contains(pts)[1]
    # a point behind every camera but one: only that camera can carve it
    far = torch.tensor([[0.0, 2.0, 0.0]], dtype=torch.float64)  # above the ring, out of every image
    assert MaskHull(cams, masks).contains(far).item()
    with pytest.raises(ValueError, match="one mask per camera"):
        MaskHull(cams, masks[:2])
    with pytest.raises(ValueError, match="expected \\(96, 96\\)"):
        MaskHull(cams[:1], [np.zeros((10, 10), bool)])
