"""How much of a reconstruction's error is the depth-mirrored body: the front/back
ambiguity of an orthographic image (a body and its mirror in depth have the same
silhouette). For each view, the reconstruction's mean distance to the GT scan and to
the nearer of the scan and its depth mirror (reflected about the middle of its depth
range along the camera's axis), and which share of the vertices more than 5 cm off the
scan lie within 3 cm of the mirror.

    python docs/diagnostics/depth_mirror.py CHECKPOINT SET:SCAN:VIEW [SET:SCAN:VIEW ...]

``SET`` is a folder under data/pifu (a `recon synth single-image` set), e.g.
``train_views:scan_00000:y040.0_p+00.0``; each view is digitized at 128³ with its mask
and camera (``recon digitize``), from its largest rendered image.
"""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import open3d as o3d

from recon.camera import load_camera
from recon.io import read_mesh


def distances(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def main(checkpoint: str, specs: list[str]) -> None:
    recon = str(Path(sys.executable).parent / "recon")
    for spec in specs:
        set_name, scan, view = spec.split(":")
        scan_dir = Path("data/pifu") / set_name / scan
        view_dir = scan_dir / "views" / view
        res = max(int(p.stem.split("_")[1]) for p in view_dir.glob("rgb_*.png"))
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "pred.ply"
            subprocess.run([recon, "digitize", str(view_dir / f"rgb_{res}.png"), "--mask", str(view_dir / f"mask_{res}.png"),
                            "--camera", str(view_dir / f"camera_{res}.json"), "--checkpoint", checkpoint,
                            "-o", str(out), "--resolution", "128", "--force"], check=True, capture_output=True)
            pred = read_mesh(out)
        cam, gt = load_camera(view_dir / f"camera_{res}.json"), read_mesh(scan_dir / "scan.ply")
        G, P = cam.world_to_camera(np.asarray(gt.vertices)), cam.world_to_camera(np.asarray(pred.vertices))
        mirror = G.copy()
        mirror[:, 2] = G[:, 2].min() + G[:, 2].max() - G[:, 2]
        faces = np.asarray(gt.faces)
        d_gt = distances(G, faces, P)
        d_mirror = distances(mirror, faces[:, ::-1], P)
        far = d_gt > 0.05
        pose = json.loads((scan_dir / "meta.json").read_text())["spec"]["pose"]
        print(f"{spec} ({pose.get('name') or pose['kind']}): reconstruction -> GT {100 * d_gt.mean():.2f} cm, "
              f"-> nearer of GT and its depth mirror {100 * np.minimum(d_gt, d_mirror).mean():.2f} cm; "
              f"{100 * far.mean():.0f} % of vertices > 5 cm off, of which {100 * (d_mirror[far] < 0.03).mean():.0f} % "
              "lie within 3 cm of the mirror", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
