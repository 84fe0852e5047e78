"""How much of a single-image reconstruction's Chamfer is its placement in depth: per
view, the Chamfer as digitized and after the best shift along the camera's axis
(-12..12 cm in 1 cm steps), an oracle no method has.

    python docs/diagnostics/depth_shift.py CHECKPOINT SET_DIR SCANS VIEWS_PER_SCAN
"""

import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from eval.metrics import point_to_surface_distance
from pifu.digitize import load
from recon.camera import camera_from_dict
from recon.extract import ExtractConfig
from recon.io import read_mesh


def chamfer_cm(pred, gt, pred_pts: np.ndarray, gt_pts: np.ndarray, shift: np.ndarray) -> float:
    """The evaluator's Chamfer (mean of the two point-to-surface directions) with the
    prediction moved by ``shift`` (3,) m: its samples move, the GT's meet it moved back."""
    return (point_to_surface_distance(pred_pts + shift, gt).mean()
            + point_to_surface_distance(gt_pts - shift, pred).mean()) / 2 * 100


def main(checkpoint: str, root: str, scans: int, views: int) -> None:
    rec = load(checkpoint)
    rows = []
    for sd in sorted(p for p in Path(root).iterdir() if (p / "scan.ply").is_file())[:scans]:
        gt = read_mesh(sd / "scan.ply")
        g, _ = trimesh.sample.sample_surface(gt, 20_000, seed=0)
        for vd in sorted((sd / "views").glob("y*"))[:views]:
            cam = camera_from_dict(json.loads((vd / "camera_512.json").read_text()))
            mesh, _ = rec.digitize(vd / "rgb_512.png", vd / "mask_512.png", cam,
                                   extract=ExtractConfig(resolution=128), colors=False)
            p, _ = trimesh.sample.sample_surface(mesh, 20_000, seed=0)
            axis = np.asarray(cam.R)[2]
            shifts = np.arange(-12, 13) / 100
            c = [chamfer_cm(mesh, gt, p, g, s * axis) for s in shifts]
            k = int(np.argmin(c))
            rows.append((c[12], c[k], shifts[k] * 100))
            print(f"{sd.name}/{vd.name}: Chamfer {c[12]:.2f} cm; best shift {shifts[k] * 100:+.0f} cm -> {c[k]:.2f}")
    r = np.array(rows)
    print(f"mean Chamfer {r[:, 0].mean():.2f} cm -> {r[:, 1].mean():.2f} cm with the best shift "
          f"(mean |shift| {np.abs(r[:, 2]).mean():.1f} cm)")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
