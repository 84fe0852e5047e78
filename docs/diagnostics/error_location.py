"""Where a reconstruction's error lies: of its vertices more than 5 cm from the GT scan,
which share lies outside the scan's silhouette, in front of it or behind it along the
camera's axis; the error by height band; and the depth range of both meshes per
tenth of the scan's height (camera frame, top first).

    python docs/diagnostics/error_location.py RECONSTRUCTION.ply GT.ply CAMERA.json
"""

import sys

import numpy as np
import open3d as o3d

from recon.camera import load_camera
from recon.io import read_mesh


def scene_of(mesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def main(pred_path: str, gt_path: str, camera_path: str) -> None:
    pred, gt, cam = read_mesh(pred_path), read_mesh(gt_path), load_camera(camera_path)
    scene = scene_of(gt)
    V = np.asarray(pred.vertices, np.float64)
    d = scene.compute_distance(o3d.core.Tensor(V.astype(np.float32))).numpy()
    # the GT's first and last surface along the camera axis through each vertex
    back_off = 5.0
    rays = np.concatenate([V - cam.forward * back_off, np.repeat(cam.forward[None], len(V), 0)], 1)
    hits = scene.list_intersections(o3d.core.Tensor(rays.astype(np.float32)))
    t, split = hits["t_hit"].numpy(), hits["ray_splits"].numpy()
    first, last = np.full(len(V), np.nan), np.full(len(V), np.nan)
    has = split[1:] > split[:-1]
    first[has] = t[split[:-1][has]] - back_off  # > 0: the vertex lies in front of the GT
    last[has] = t[split[1:][has] - 1] - back_off  # < 0: the vertex lies behind the GT
    far = d > 0.05
    print(f"{pred_path}: {len(V)} vertices, mean reconstruction -> GT {d.mean() * 100:.2f} cm; "
          f"{far.mean() * 100:.1f} % lie > 5 cm off and carry {d[far].sum() / d.sum() * 100:.0f} % of the sum")
    where = {"outside the GT silhouette": ~has, "in front of the GT": has & (first > 0),
             "behind the GT": has & (last < 0), "within the GT's depth interval": has & (first <= 0) & (last >= 0)}
    for name, m in where.items():
        mm = m & far
        print(f"  far and {name:31s}: {mm.sum() / max(far.sum(), 1) * 100:5.1f} % of far vertices, "
              f"{d[mm].sum() / d.sum() * 100:5.1f} % of the sum")
    y, (lo, hi) = V[:, 1], gt.bounds[:, 1]
    for k in range(5):
        b = (y >= lo + (hi - lo) * k / 5) & (y < lo + (hi - lo) * (k + 1) / 5)
        print(f"  height fifth {k} (0 = bottom): {far[b].mean() * 100:5.1f} % far, mean {d[b].mean() * 100:.2f} cm, "
              f"{d[b].sum() / d.sum() * 100:.0f} % of the sum")
    pc, gc = cam.world_to_camera(V), cam.world_to_camera(np.asarray(gt.vertices))
    lo, hi = gc[:, 1].min(), gc[:, 1].max()  # camera y points down: band 0 is the top
    print(f"  GT camera depth range {gc[:, 2].min():.2f} .. {gc[:, 2].max():.2f} m; per tenth of the height:")
    for k in range(10):
        a, b = lo + (hi - lo) * k / 10, lo + (hi - lo) * (k + 1) / 10
        g, p = gc[(gc[:, 1] >= a) & (gc[:, 1] < b)], pc[(pc[:, 1] >= a) & (pc[:, 1] < b)]
        fmt = lambda q: f"z {q[:, 2].min():.2f} .. {q[:, 2].max():.2f}" if len(q) else "-"  # noqa: E731
        print(f"    tenth {k}: GT {fmt(g)}, reconstruction {fmt(p)}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
