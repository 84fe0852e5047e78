"""How far a scan's bounding-box centre lies from its surface median, in the depth of
each view of a single-image set (what the depth convention of a set has to absorb).

    python docs/diagnostics/centre_offset.py SET_DIR [RESOLUTION]
"""

import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from recon.camera import camera_from_dict
from recon.io import read_mesh


def main(root: str, res: int = 512) -> None:
    off = []
    for sd in sorted(p for p in Path(root).iterdir() if (p / "scan.ply").is_file()):
        mesh = read_mesh(sd / "scan.ply")
        pts, _ = trimesh.sample.sample_surface(mesh, 20_000, seed=0)
        box_centre = mesh.bounds.mean(0)
        for vd in sorted((sd / "views").glob("y*")):
            cam = camera_from_dict(json.loads((vd / f"camera_{res}.json").read_text()))
            depth = lambda X: np.asarray(X, np.float64) @ np.asarray(cam.R)[2] + np.asarray(cam.t)[2]  # noqa: E731
            off.append(np.median(depth(pts)) - depth(box_centre[None])[0])
    off = np.array(off) * 100
    a = np.abs(off)
    print(f"{len(off)} views: surface median depth - box centre depth: std {off.std():.2f} cm; "
          f"|.| median {np.median(a):.2f}, p90 {np.percentile(a, 90):.2f}, max {a.max():.2f} cm")


if __name__ == "__main__":
    main(sys.argv[1], *map(int, sys.argv[2:3]))
