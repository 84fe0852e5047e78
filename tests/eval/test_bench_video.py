"""The visual-hull baseline of recon bench video on an analytic case: a sphere seen by a
ring of cameras."""

import numpy as np
import torch
import trimesh

from eval.bench_video import VisualHullField
from recon.camera import ring_rig
from recon.field import Bounds
from recon.render import Renderer


def test_the_visual_hull_holds_the_object_and_nothing_far_from_it():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    sphere.apply_translation([0.0, 0.9, 0.0])
    cams = ring_rig(4, radius=3.0, height=1.2, target=(0.0, 0.9, 0.0), width=96, image_height=96)
    masks = [Renderer(sphere).render(c, ("mask",))["mask"] for c in cams]
    hull = VisualHullField(cams, masks, Bounds((-1, 0, -1), (1, 2, 1)))
    g = torch.Generator().manual_seed(0)
    inside = torch.tensor([0.0, 0.9, 0.0]) + (torch.rand(500, 3, generator=g) - 0.5) * 0.3  # well inside the ball
    assert (hull(inside) == 1).all()
    far = torch.tensor([[0.0, 0.9, 0.0]]) + torch.tensor([[0.6, 0, 0], [0, 0.6, 0], [0, 0, -0.6], [0.5, 0.5, 0.5]])
    assert (hull(far) == 0).all()
    # a point the masks cannot rule out: outside the ball but inside every silhouette (a corner between views)
    corner = torch.tensor([[0.24, 0.9, 0.24]])
    assert float(np.linalg.norm(corner[0].numpy() - [0, 0.9, 0])) > 0.3 and hull(corner).item() == 1
