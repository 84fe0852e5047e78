"""Compare two models view by view on the same views: two `recon bench digitize` records
(bench_digitize.json, rows matched by scan and view) or two `recon bench level` records
(rows matched by level, margin, fill and floor; views in the record's order). Prints the
mean Chamfer of each, how many views B has better and worse, the paired mean difference
B − A with its standard error, and for benches the rows' mean F-scores; with
``--views-per-scan K``, a level record's per-scan means (its scans in order, K views each).

    python docs/diagnostics/compare_runs.py A.json B.json [--views-per-scan K]
"""

import argparse
import json
from pathlib import Path

import numpy as np


def _paired(a: np.ndarray, b: np.ndarray) -> dict:
    d = b - a
    return {"mean_a": float(a.mean()), "mean_b": float(b.mean()), "b_better": int((d < 0).sum()),
            "b_worse": int((d > 0).sum()), "mean_diff": float(d.mean()),
            "diff_standard_error": float(d.std(ddof=1) / np.sqrt(len(d)))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--views-per-scan", type=int, default=0)
    args = ap.parse_args()
    A, B = (json.loads(p.read_text()) for p in (args.a, args.b))
    out = {}
    if A.get("benchmark") == "recon bench digitize":
        ref = {(r["scan"], r["view"]): r for r in A["rows"]}
        missing = [(r["scan"], r["view"]) for r in B["rows"] if (r["scan"], r["view"]) not in ref]
        if missing:
            raise SystemExit(f"{args.b}: views not in {args.a}: {missing[:3]}")
        rows_a = [ref[(r["scan"], r["view"])] for r in B["rows"]]
        out["chamfer_cm"] = _paired(np.array([r["chamfer_cm"] for r in rows_a]),
                                    np.array([r["chamfer_cm"] for r in B["rows"]]))
        for name, rows in (("a", rows_a), ("b", B["rows"])):
            out[f"fscore_mean_{name}"] = {k: float(np.mean([r["fscore"][k] for r in rows])) for k in rows[0]["fscore"]}
    else:
        key = ("level", "depth_margin_m", "silhouette_fill", "silhouette_fill_floor")
        ref = {tuple(r[k] for k in key): r for r in A["rows"]}
        for r in B["rows"]:
            k = tuple(r[k] for k in key)
            if k not in ref:
                continue
            a, b = np.array(ref[k]["chamfer_cm"]), np.array(r["chamfer_cm"])
            rec = _paired(a, b)
            if args.views_per_scan:
                rec["per_scan_a"] = dict(zip(A["scans"], np.round(a.reshape(-1, args.views_per_scan).mean(1), 2).tolist()))
                rec["per_scan_b"] = dict(zip(B["scans"], np.round(b.reshape(-1, args.views_per_scan).mean(1), 2).tolist()))
            out[" ".join(f"{n}={v}" for n, v in zip(key, k))] = rec
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
