"""How well does the segmentation fallback find the person? For each view of a
single-image set: the IoU with the GT mask of GrabCut seeded by a model of the
background (`recon digitize`'s fallback) and by the centred box alone, the seed used and
the seconds, summarised by the view's background (`scene`: plain or textured).

    python docs/diagnostics/segmentation_iou.py VIEWS --resolution R [--scans N] [--views-per-scan K] -o OUT.json

VIEWS is a single-image set (`recon synth single-image`); the first N scans (sorted), and
of each scan's views (sorted by name) every (count // K)-th, K of them.
"""

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
from pifu.image import read_image, read_mask
from pifu.segment import segment_person


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("views", type=Path)
    ap.add_argument("--resolution", type=int, required=True)
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--views-per-scan", type=int, default=4)
    ap.add_argument("-o", "--output", type=Path, required=True)
    args = ap.parse_args()
    rows = []
    for scan in sorted(p for p in args.views.iterdir() if (p / "views").is_dir())[: args.scans]:
        names = sorted(p.name for p in (scan / "views").iterdir())
        for view in names[:: max(1, len(names) // args.views_per_scan)][: args.views_per_scan]:
            vd = scan / "views" / view
            rgb, _ = read_image(vd / f"rgb_{args.resolution}.png")
            gt = read_mask(vd / f"mask_{args.resolution}.png", rgb.shape[:2])
            row = {"scan": scan.name, "view": view, "scene": json.loads((vd / "view.json").read_text())["background"]}
            for seed in ("background", "box"):
                t = time.perf_counter()
                seg = segment_person(rgb, seed=seed)
                row[seed] = {"iou": float((seg.mask & gt).sum() / max((seg.mask | gt).sum(), 1)), "seed": seg.seed,
                             "seconds": time.perf_counter() - t}
            rows.append(row)
    summary = {}
    for kind in ("all", "plain", "textured"):
        sel = [r for r in rows if kind == "all" or r["scene"] == kind]
        if not sel:
            continue
        summary[kind] = {"views": len(sel)}
        for seed in ("background", "box"):
            ious = [r[seed]["iou"] for r in sel]
            summary[kind][seed] = {"iou_mean": float(np.mean(ious)), "iou_median": float(np.median(ious)),
                                   "below_0.8": sum(i < 0.8 for i in ious), "below_0.9": sum(i < 0.9 for i in ious),
                                   "seconds_median": statistics.median(r[seed]["seconds"] for r in sel)}
    summary["seeds_used"] = {s: sum(r["background"]["seed"] == s for r in rows)
                             for s in ("smooth backdrop", "frame colours", "box")}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps({"views": str(args.views), "resolution": args.resolution, "summary": summary,
                                       "rows": rows}, indent=1))
    for kind in ("all", "plain", "textured"):
        if kind in summary:
            s = summary[kind]
            print(f"{kind} ({s['views']} views): " + "; ".join(
                f"{seed}: IoU {s[seed]['iou_mean']:.3f} (median {s[seed]['iou_median']:.3f}), "
                f"{s[seed]['below_0.8']} below 0.8, {s[seed]['seconds_median']:.2f} s" for seed in ("background", "box")))
    print(f"seeds used: {summary['seeds_used']}")
    worst = sorted(rows, key=lambda r: r["background"]["iou"])[:5]
    print("worst (background seed): " + ", ".join(f"{r['scan']} {r['view']} {r['background']['iou']:.3f}" for r in worst))


if __name__ == "__main__":
    main()
