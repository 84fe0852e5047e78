"""Where a PIFu model's predicted front depth map is wrong: mean absolute error (cm) by
quarter of the subject's height, top to bottom, on unaugmented views of a training set.

    python docs/diagnostics/depth_map_error.py CHECKPOINT SET_DIR SCAN [SCAN ...]

(views 0, 4 and 9 of each scan: with 18 yaws, 0°, 80° and 180°)
"""

import sys

import numpy as np
import torch

from pifu.checkpoint import load_model
from pifu.data import SamplingConfig, SingleImageDataset


def main(checkpoint: str, root: str, scans: list[str]) -> None:
    model, info = load_model(checkpoint)
    size = model.cfg.image_size // model.cfg.encoder.downsample
    sampling = SamplingConfig(points_per_view=512, sigmas_m=(0.05, 0.01), cache_points=100_000)
    for scan in scans:
        ds = SingleImageDataset(root, model.cfg.image_size, model.cfg.margin, sampling, None, scans=[scan],
                                depth_map_size=size)
        for i in (0, 4, 9):
            it = ds.item(i, 0)
            with torch.no_grad():
                pred = model.central_depth_maps(model.encode(it["image"][None]))[-1][0, 0].numpy()
            true = it["depth"][0].numpy()
            seen = np.isfinite(true)
            err = np.abs(pred - true) * it["metres_per_unit"] * 100
            rows = np.flatnonzero(seen.any(1))
            bands = np.array_split(np.arange(rows.min(), rows.max() + 1), 4)
            print(f"{scan} {ds.views[i].view_dir.name}: front depth error by quarter of height (top to bottom) "
                  + " ".join(f"{err[b][seen[b]].mean():.1f}" for b in bands) + " cm")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
