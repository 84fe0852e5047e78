"""Front, back and thickness of a reconstruction against its GT scan, along the rays of
an orthographic camera (256² rays over the camera's image; medians over the rays that
meet both meshes).

    python docs/diagnostics/mesh_depth.py RECONSTRUCTION.ply GT.ply CAMERA.json
"""

import json
import sys

import numpy as np
import open3d as o3d

from recon.camera import camera_from_dict
from recon.io import read_mesh


def first_and_last_hit(mesh, cam, rays: int = 256):
    """Camera depth (m) of the first and the last surface along each pixel ray."""
    R, t = np.asarray(cam.R), np.asarray(cam.t)
    v = np.asarray(mesh.vertices) @ R.T + t  # camera frame: z forward
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    u = (np.arange(rays) + 0.5) / rays * cam.width
    X, Y = np.meshgrid((u - cam.cx) / cam.scale, (u - cam.cy) / cam.scale)
    far = 10.0
    o = np.stack([X.ravel(), Y.ravel(), np.full(X.size, -far)], 1)
    d = np.tile([0.0, 0.0, 1.0], (len(o), 1))
    front = scene.cast_rays(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)))["t_hit"].numpy() - far
    o[:, 2] = far
    back = far - scene.cast_rays(o3d.core.Tensor(np.hstack([o, -d]).astype(np.float32)))["t_hit"].numpy()
    return front, back


def main(rec_path: str, gt_path: str, cam_path: str) -> None:
    cam = camera_from_dict(json.loads(open(cam_path).read()))
    rf, rb = first_and_last_hit(read_mesh(rec_path), cam)
    gf, gb = first_and_last_hit(read_mesh(gt_path), cam)
    both = np.isfinite(rf) & np.isfinite(gf)
    cm = lambda a, b: float(np.median(a[both] - b[both]) * 100)  # noqa: E731
    print(f"rays on the GT {np.isfinite(gf).sum()}, on the reconstruction {np.isfinite(rf).sum()}, both {both.sum()}")
    print(f"front: reconstruction - GT {cm(rf, gf):+.2f} cm (negative: nearer the camera)")
    print(f"back: reconstruction - GT {cm(rb, gb):+.2f} cm (positive: farther)")
    print(f"thickness: reconstruction {cm(rb, rf):.2f} cm, GT {cm(gb, gf):.2f} cm")


if __name__ == "__main__":
    main(*sys.argv[1:4])
