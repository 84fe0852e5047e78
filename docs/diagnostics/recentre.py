"""Would moving each reconstruction to the set's depth convention help? The turntable
cameras look at the scan's subject centre (``eval.datasets.subject_centre``: the median
of its surface in x and z, the middle of its box in y), and that point's depth is the
``z_center`` training and inference assume. This moves each benched mesh along the
camera's axis so that its *own* subject centre lies at that depth (no ground truth
needed: the look-at point is the camera's) and scores it again with the evaluator;
and, the frame-free variant, so that the median camera depth of its surface lies there.

    python docs/diagnostics/recentre.py BENCH_DIR VIEWS_DIR

``BENCH_DIR`` is a ``recon bench digitize --keep-meshes`` output (its
``bench_digitize.json`` and ``meshes/``); ``VIEWS_DIR`` the set it benched.
"""

import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from eval.datasets import subject_centre
from eval.metrics import EvalConfig, evaluate_meshes
from recon.camera import load_camera
from recon.io import read_mesh


def main(bench_dir: str, views_dir: str) -> None:
    bench = Path(bench_dir)
    rows = [r for r in json.loads((bench / "bench_digitize.json").read_text())["rows"] if r["mode"] == "adaptive"]
    cfg = EvalConfig(iou=False, normal=False)
    gts, out = {}, []
    for r in rows:
        view = Path(views_dir) / r["scan"] / "views" / r["view"]
        mesh = read_mesh(bench / "meshes" / f"{r['scan']}_{r['view']}.ply")
        gt = gts.setdefault(r["scan"], read_mesh(Path(views_dir) / r["scan"] / "scan.ply"))
        cam = load_camera(next(view.glob("camera_*.json")))
        axis = np.asarray(cam.R)[2] / np.linalg.norm(np.asarray(cam.R)[2])
        look_at = np.asarray(json.loads((view / "view.json").read_text())["look_at_m"])
        shift = float(axis @ (look_at - subject_centre(mesh)))
        pts, _ = trimesh.sample.sample_surface(mesh, 20_000, seed=0)
        shift_median = float(axis @ look_at - np.median(pts @ axis))
        v0 = mesh.vertices.copy()
        before = r["chamfer_cm"]  # the bench's own score of this mesh (the same samples: the evaluator is seeded)
        row = [before]
        for s in (shift, shift_median):
            mesh.vertices = v0 + s * axis
            row += [evaluate_meshes(mesh, gt, cfg).chamfer_cm, s * 100]
        out.append(row)
        print(f"{r['scan']}/{r['view']} ({r['pose']}): Chamfer {before:.3f} cm; "
              f"subject centre {row[2]:+.1f} cm -> {row[1]:.3f}; depth median {row[4]:+.1f} cm -> {row[3]:.3f}",
              flush=True)
    a = np.array(out)
    print(f"{len(a)} views: mean Chamfer {a[:, 0].mean():.3f} cm")
    for name, k in (("subject centre", 1), ("depth median", 3)):
        d = a[:, k] - a[:, 0]
        print(f"  recentred by the {name}: {a[:, k].mean():.3f} cm (paired difference {d.mean():+.3f} +- "
              f"{d.std(ddof=1) / np.sqrt(len(d)):.3f} cm; better on {(d < 0).sum()}, worse on {(d > 0).sum()}); "
              f"mean |shift| {np.abs(a[:, k + 1]).mean():.1f} cm, largest {np.abs(a[:, k + 1]).max():.1f} cm")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
