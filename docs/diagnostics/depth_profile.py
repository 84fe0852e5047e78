"""How a PIFu model uses depth on one view: mean occupancy at fixed distances from the
true front surface, and the predicted vs true thickness of the subject along the rays.

    python docs/diagnostics/depth_profile.py CHECKPOINT VIEW_DIR [VIEW_DIR ...]

VIEW_DIR is a view of a single-image set (``<set>/<scan>/views/<view>``); its scan is
the GT. Every 4th pixel of the network's crop, 257 depths across the view cube.
"""

import json
import sys
from pathlib import Path

import igl
import numpy as np
import torch

from pifu.digitize import load, prepare_image
from pifu.image import load_subject
from recon.camera import camera_from_dict
from recon.io import read_mesh


def main(checkpoint: str, views: list[str]) -> None:
    rec = load(checkpoint)
    for vd in map(Path, views):
        res = min(int(p.stem.split("_")[1]) for p in vd.glob("rgb_*.png"))
        cam = camera_from_dict(json.loads((vd / f"camera_{res}.json").read_text()))
        prep = prepare_image(load_subject(vd / f"rgb_{res}.png", vd / f"mask_{res}.png"), rec.config, cam)
        fld, fr = rec.field(prep, 0.5), prep.frame
        scan = read_mesh(vd.parent.parent / "scan.ply")
        xs = (np.arange(2, fr.size, 4) + 0.5) / fr.size * 2 - 1
        zs = np.linspace(-1, 1, 257)
        X, Y, Z = np.meshgrid(xs, xs, zs, indexing="ij")
        cam_pts = fr.normalized_to_camera(np.stack([X, Y, Z], -1).reshape(-1, 3))
        with torch.no_grad():
            occ = fld(torch.tensor(cam_pts, dtype=torch.float32)).numpy().reshape(X.shape)
        V, F = np.asarray(scan.vertices, np.float64), np.asarray(scan.faces, np.int64)
        gt = (igl.fast_winding_number(V, F, fr.camera_to_world(cam_pts)) > 0.5).reshape(X.shape)
        dz_cm = (zs[1] - zs[0]) * fr.metres_per_unit * 100
        rays = gt.any(2)
        line = [f"{vd}: GT thickness {np.median(gt.sum(2)[rays]) * dz_cm:.1f} cm (median over rays)"]
        for level in (0.5, 0.6, 0.7, 0.8):
            line.append(f"level {level}: {np.median((occ > level).sum(2)[rays]) * dz_cm:.1f} cm")
        print("; ".join(line))
        ii, jj = np.nonzero(rays)
        first = np.argmax(gt, 2)[rays]
        for off_cm in (-12, -8, -5, -3, -1, 0, 2, 5):
            kk = np.clip(first + int(round(off_cm / dz_cm)), 0, len(zs) - 1)
            print(f"  {off_cm:+d} cm from the true front surface: mean occupancy {occ[ii, jj, kk].mean():.2f}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
