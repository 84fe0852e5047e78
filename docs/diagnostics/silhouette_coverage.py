"""Does a reconstruction fill its input's silhouette? For each view: the share of the
GT mask that the reconstruction's own silhouette (seen from the input camera) misses,
the share of its silhouette outside the mask, and how the GT -> reconstruction error
splits between GT points whose pixel the reconstruction covers and those it misses.

    python docs/diagnostics/silhouette_coverage.py CHECKPOINT VIEWS_SET:SCAN:VIEW ... [--level L] [--margin M]

VIEWS_SET is a folder under data/pifu (e.g. heldout_views); each view is digitized at
256^3 from its rgb_512.png, mask_512.png and camera_512.json as `recon bench digitize` does.
"""

import argparse
from pathlib import Path

import numpy as np
import pifu
from eval.metrics import EvalConfig, evaluate_meshes, point_to_surface_distance, sample_surface
from pifu.image import read_mask
from recon.camera import load_camera
from recon.extract import ExtractConfig
from recon.io import read_mesh
from recon.render import render


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("views", nargs="+")
    ap.add_argument("--level", type=float, default=None)
    ap.add_argument("--margin", type=float, default=None)
    args = ap.parse_args()
    rec = pifu.load_reconstructor(args.checkpoint)
    for spec in args.views:
        set_name, scan, view = spec.split(":")
        vd = Path("data/pifu") / set_name / scan / "views" / view
        cam = load_camera(vd / "camera_512.json")
        mesh, _ = rec.digitize(vd / "rgb_512.png", vd / "mask_512.png", cam, extract=ExtractConfig(resolution=256),
                               colors=False, level=args.level, depth_margin_m=args.margin)
        gt = read_mesh(Path("data/pifu") / set_name / scan / "scan.ply")
        m = evaluate_meshes(mesh, gt, EvalConfig(normal=False, iou=False))
        mask = read_mask(vd / "mask_512.png", (cam.height, cam.width))
        sil = render(mesh, cam, ("mask",))["mask"]
        missed = mask & ~sil
        spill = sil & ~mask
        P, _ = sample_surface(gt, 100_000, seed=0)
        uv, _ = cam.project(P)
        px = np.clip(np.floor(uv).astype(int), 0, [cam.width - 1, cam.height - 1])
        covered = sil[px[:, 1], px[:, 0]]
        d = point_to_surface_distance(P, mesh)
        print(f"{spec}: Chamfer {m.chamfer_cm:.2f}, P2S {m.p2s_cm:.2f}, GT->recon {d.mean() * 100:.2f} cm; "
              f"mask missed {missed.sum() / mask.sum() * 100:.1f} %, silhouette outside the mask "
              f"{spill.sum() / max(sil.sum(), 1) * 100:.1f} %")
        for name, sel in (("covered", covered), ("missed", ~covered)):
            if sel.any():
                print(f"   GT points on {name:7s} pixels: {sel.mean() * 100:5.1f} % of the points, mean "
                      f"{d[sel].mean() * 100:5.2f} cm, {d[sel].sum() / d.sum() * 100:4.0f} % of the GT->recon sum")


if __name__ == "__main__":
    main()
