"""``recon bench table A.json B.json ...``: several ``recon bench digitize`` records as one
table and one chart of accuracy against time (PIFuHD's Table 1 on this toolkit's data).

The records must score the same views (the adaptive rows' ``(scan, view)`` pairs):
rows of a table are comparable only then, and a record of other views is refused by
name. Per record: the mean and its standard error over the views (the error bars) of
Normal, the normal angle, P2S and Chamfer; the mean F-score at each threshold; the
median seconds per image (adaptive extraction, and dense where the record has dense
rows); the peak resident memory while extracting (the largest over its rows); the
extraction resolution and the normal maps' source. The chart puts each record's mean
Chamfer (± its standard error) against its median seconds per image.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError

from .bench_compare import load_record

__all__ = ["BenchTableConfig", "table_rows", "run_bench_table"]

METRICS = ("normal", "normal_angle_deg", "p2s_cm", "chamfer_cm")


@dataclass
class BenchTableConfig:
    """Several benchmark records as one table (Markdown + JSON) and a Chamfer-vs-seconds chart."""

    records: tuple[Path, ...] = field(metadata={"help": "bench_digitize.json records of the same views",
                                                "positional": True, "metavar": "RECORD"})
    labels: tuple[str, ...] = field(default=(), metadata={"help": "one name per record (default: its folder's)"})
    output_dir: Path = field(default=Path("out/bench_table"), metadata={"help": "folder for table.md, table.json, "
                                                                               "table.png", "aliases": ("-o",)})
    force: bool = field(default=False, metadata={"help": "overwrite existing outputs"})


def _mean_sem(vals: list[float]) -> dict:
    n = len(vals)
    sem = statistics.stdev(vals) / math.sqrt(n) if n > 1 else None
    return {"mean": statistics.fmean(vals), "sem": sem, "n": n}


def table_rows(records: list[dict], labels: list[str]) -> list[dict]:
    """One summary row per record (module doc); :class:`InputError` unless every record
    scores the first one's views."""
    rows, views0 = [], None
    for record, label in zip(records, labels):
        ada = [r for r in record["rows"] if r.get("mode", "adaptive") == "adaptive"]
        den = [r for r in record["rows"] if r.get("mode") == "dense"]
        views = sorted((r["scan"], r["view"]) for r in ada)
        if views0 is None:
            views0 = views
        elif views != views0:
            raise InputError(f"record {label!r}: scores other views than {labels[0]!r} ({len(views)} vs "
                             f"{len(views0)} views; e.g. {sorted(set(views) ^ set(views0))[:2]}): a table compares "
                             f"records of the same views")
        row = {"label": label, "method": record.get("method"), "resolution": record.get("resolution"),
               "normal_source": record.get("normal_source", "predicted"), "views": len(ada),
               "checkpoint": record.get("checkpoint")}
        for m in METRICS:
            vals = [r[m] for r in ada if r.get(m) is not None]
            row[m] = _mean_sem(vals) if vals else None
        thresholds = sorted({t for r in ada for t in r.get("fscore", {})}, key=float)
        row["fscore"] = {t: statistics.fmean(r["fscore"][t] for r in ada if t in r["fscore"]) for t in thresholds}
        row["seconds_per_image"] = statistics.median(r["seconds"] for r in ada)
        row["dense_seconds_per_image"] = statistics.median(r["seconds"] for r in den) if den else None
        peaks = [r["peak_rss_mb"] for r in ada + den if r.get("peak_rss_mb")]  # records before it have none
        row["peak_rss_mb_max"] = max(peaks) if peaks else None
        rows.append(row)
    return rows


def _cell(stat: Optional[dict], spec: str) -> str:
    if stat is None:
        return "–"
    return f"{stat['mean']:{spec}}" + (f" ± {stat['sem']:{spec}}" if stat["sem"] is not None else "")


def markdown(rows: list[dict]) -> str:
    thresholds = list(rows[0]["fscore"]) if rows else []
    head = ["", "grid", "normals", "Normal", "angle (°)", "P2S (cm)", "Chamfer (cm)",
            *[f"F@{t}" for t in thresholds], "s / image", "dense s / image", "peak MB"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["label"], f"{r['resolution']}³", r["normal_source"], _cell(r["normal"], ".4f"),
                 _cell(r["normal_angle_deg"], ".1f"), _cell(r["p2s_cm"], ".2f"), _cell(r["chamfer_cm"], ".2f"),
                 *[f"{r['fscore'].get(t, float('nan')):.3f}" for t in thresholds], f"{r['seconds_per_image']:.2f}",
                 "–" if r["dense_seconds_per_image"] is None else f"{r['dense_seconds_per_image']:.1f}",
                 "–" if r["peak_rss_mb_max"] is None else f"{r['peak_rss_mb_max']:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _chart(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=120)
    for r in rows:
        c = r["chamfer_cm"]
        ax.errorbar([r["seconds_per_image"]], [c["mean"]], yerr=[c["sem"] or 0], fmt="o", capsize=3)
        ax.annotate(r["label"], (r["seconds_per_image"], c["mean"]), textcoords="offset points", xytext=(5, 4),
                    fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("seconds per image (median, adaptive extraction)")
    ax.set_ylabel("Chamfer (cm, mean ± s.e.)")
    ax.set_title("held-out views: accuracy against time")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def run_bench_table(cfg: BenchTableConfig) -> int:
    from recon.io import check_output_files, prepare_output_folder, write_json

    if not cfg.records:
        raise InputError("records: expected at least one bench_digitize.json")
    labels = list(cfg.labels) or [Path(p).parent.name for p in cfg.records]
    if len(labels) != len(cfg.records):
        raise InputError(f"labels: expected one per record ({len(cfg.records)}), got {len(labels)}")
    records = [load_record(p) for p in cfg.records]
    md, js, png = check_output_files(cfg.output_dir, ["table.md", "table.json", "table.png"], force=cfg.force)
    rows = table_rows(records, labels)
    prepare_output_folder(cfg.output_dir)
    text = markdown(rows)
    tmp = md.with_name(f".{md.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(md)
    write_json({"benchmark": "recon bench table", "records": [str(p) for p in cfg.records], "rows": rows}, js,
               force=cfg.force)
    _chart(rows, png)
    print(text, end="")
    print(f"wrote {md}, {js} and {png}")
    return 0
