"""What every stress curve of ``recon bench stress`` shares: the point record, the
checks of each output, where a curve breaks, the chart and the table.

A **curve** is one kind of degradation (a mask grown by N pixels, a camera pitched by
N degrees, pose noise of N cm on a video) measured at a list of **levels** ordered by
severity, the first being the clean reference (0 px, 0°, no noise). A **point** is one
(curve, level, method): its items (held-out views or video frames) each digitized or
meshed and scored against the GT scan, every output checked for a crash, a
non-finite vertex and an empty mesh. A curve **breaks** at its first level whose
mean Chamfer is at least twice the reference's (:data:`BREAK_FACTOR`), and **fails**
at its first level where any item crashed or gave a NaN or empty mesh.

Points are written one file each (``points/<curve>/<method>/<level>.json``) as they
finish, so a long run resumes where it stopped and a curve can be extended.
"""

from __future__ import annotations

import json
import math
import statistics
import textwrap
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

__all__ = ["BREAK_FACTOR", "FORMAT", "check_mesh", "noisy_mask", "signed_distance", "mask_boundary", "point_summary", "curve_summary", "break_level",
           "point_path", "read_point", "write_point", "chart_curves", "curves_markdown"]

FORMAT = "recon-bench-stress/1"
#: A curve breaks where its mean Chamfer reaches this multiple of the reference's.
BREAK_FACTOR = 2.0
#: What an item's output can fail by.
FAILURES = ("crash", "refused", "nan", "empty")
#: The per-item figures a point averages (those an item has).
SCORES = ("chamfer_cm", "p2s_cm", "normal", "fscore_1cm", "psnr_db", "seconds")


def check_mesh(mesh) -> Optional[str]:
    """``"empty"`` for a mesh without faces, ``"nan"`` for one with a non-finite
    vertex, else None."""
    if mesh is None or len(getattr(mesh, "faces", ())) == 0:
        return "empty"
    if not np.isfinite(np.asarray(mesh.vertices)).all():
        return "nan"
    return None


#: Smallest correlation length (px) of mask noise, and its share of the image side.
MASK_NOISE_MIN_PX, MASK_NOISE_SIDE_SHARE = 8.0, 0.05


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """Pixels' signed distance (px) to the mask's boundary: positive inside, the boundary at 0."""
    from scipy import ndimage

    return np.where(mask, ndimage.distance_transform_edt(mask) - 0.5, 0.5 - ndimage.distance_transform_edt(~mask))


def mask_boundary(mask: np.ndarray) -> np.ndarray:
    """The mask's pixels that touch the outside (4-neighbourhood)."""
    from scipy import ndimage

    return mask & ~ndimage.binary_erosion(mask, border_value=1)


def noisy_mask(mask: np.ndarray, amplitude_px: float, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """``(mask, rms)``: ``mask`` with its boundary moved along its normal by a smooth
    random displacement, white noise blurred by a Gaussian of ``max(8 px, 5 % of the
    image side)`` and scaled so that its RMS over the boundary pixels is
    ``amplitude_px`` (``mask = sd + d > 0``, ``sd`` the signed pixel distance), and
    that RMS. An amplitude of 0 or an empty mask returns the mask as it is."""
    from scipy import ndimage

    edge = mask_boundary(mask)
    if amplitude_px <= 0 or not edge.any():
        return mask, 0.0
    scale = max(MASK_NOISE_MIN_PX, MASK_NOISE_SIDE_SHARE * max(mask.shape))
    d = ndimage.gaussian_filter(rng.standard_normal(mask.shape), scale, mode="wrap")
    d *= amplitude_px / float(np.sqrt(np.mean(d[edge] ** 2)))
    return signed_distance(mask) + d > 0, float(np.sqrt(np.mean(d[edge] ** 2)))


def point_summary(curve: str, method: str, level: Any, label: str, items: Sequence[dict]) -> dict:
    """One point from its item rows: each row has ``failure`` (None, ``"crash"``,
    ``"refused"`` (the method refused the input by name), ``"nan"`` or ``"empty"``;
    with ``error`` for a crash or refusal) and, when it has none, the
    :data:`SCORES` it measured. Means over the items without failure; a point whose
    items all failed has no scores (None)."""
    ok = [r for r in items if r.get("failure") is None]
    failures = {kind: sum(r.get("failure") == kind for r in items) for kind in FAILURES}
    out: dict[str, Any] = {"curve": curve, "method": method, "level": level, "label": label,
                           "items": len(items), "failures": failures}
    for key in SCORES:
        values = [float(r[key]) for r in ok if r.get(key) is not None and math.isfinite(float(r[key]))]
        if key == "seconds":
            out["seconds_median"] = statistics.median(values) if values else None
        else:
            out[key] = statistics.fmean(values) if values else None
    out["errors"] = sorted({r["error"] for r in items if r.get("error")})[:5]
    out["rows"] = list(items)
    return out


def break_level(points: Sequence[dict], factor: float = BREAK_FACTOR) -> dict:
    """Where a curve (its points in severity order, the reference first) breaks:
    ``{"reference_chamfer_cm", "breaks_at", "fails_at"}``, each level or None. A point
    without scores (every item failed) counts as broken."""
    if not points:
        return {"reference_chamfer_cm": None, "breaks_at": None, "fails_at": None}
    ref = points[0].get("chamfer_cm")
    breaks = fails = None
    for p in points:
        if fails is None and any(p["failures"].values()):
            fails = p["level"]
        if breaks is None and p is not points[0]:
            c = p.get("chamfer_cm")
            if c is None or (ref is not None and c >= factor * ref):
                breaks = p["level"]
    return {"reference_chamfer_cm": ref, "breaks_at": breaks, "fails_at": fails}


def curve_summary(curve: str, method: str, unit: str, points: Sequence[dict]) -> dict:
    """A curve's record: its points (without their rows) and where it breaks."""
    slim = [{k: v for k, v in p.items() if k not in ("rows", "settings")} for p in points]
    return {"curve": curve, "method": method, "unit": unit, "points": slim, **break_level(points)}


def _level_name(level: Any) -> str:
    return str(level).replace("/", "_").replace(" ", "_")


def point_path(root: Path, curve: str, method: str, level: Any) -> Path:
    return Path(root) / "points" / curve / method / f"{_level_name(level)}.json"


def read_point(root: Path, curve: str, method: str, level: Any, settings: dict) -> Optional[dict]:
    """The point a previous run finished with the same ``settings``, else None."""
    path = point_path(root, curve, method, level)
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec if rec.get("settings") == settings else None


def write_point(root: Path, point: dict, settings: dict) -> None:
    from recon.io import write_json

    path = point_path(root, point["curve"], point["method"], point["level"])
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json({**point, "settings": settings}, path, force=True)


def chart_curves(curves: Sequence[dict], path: Path, title: str) -> None:
    """One panel per curve: mean Chamfer against level for each method, the
    reference's 2× line dashed, failed points marked with a cross."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(c["curve"] for c in curves))
    cols = min(4, len(names)) or 1
    rows = math.ceil(len(names) / cols) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.1 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        for c in (c for c in curves if c["curve"] == name):
            labels = [p["label"] for p in c["points"]]
            x = np.arange(len(labels))
            y = [np.nan if p.get("chamfer_cm") is None else p["chamfer_cm"] for p in c["points"]]
            (line,) = ax.plot(x, y, marker="o", ms=3, label=c["method"])
            bad = [i for i, p in enumerate(c["points"]) if any(p["failures"].values())]
            if bad:
                ax.plot(x[bad], [y[i] if np.isfinite(y[i]) else 0 for i in bad], "x", color=line.get_color(), ms=8)
            if c.get("reference_chamfer_cm"):
                ax.axhline(BREAK_FACTOR * c["reference_chamfer_cm"], color=line.get_color(), ls="--", lw=0.8)
            ax.set_xticks(x, labels, fontsize=7, rotation=30)
        ax.set_title(textwrap.fill(f"{name} ({c['unit']})" if c.get("unit") else name, 44), fontsize=8)
        ax.set_ylabel("Chamfer (cm)", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v: Any, digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def curves_markdown(curves: Sequence[dict]) -> str:
    """A table a curve: Chamfer (and PSNR where measured) at each level, failures, and
    where it breaks."""
    out = []
    for c in curves:
        psnr = any(p.get("psnr_db") is not None for p in c["points"])
        out.append(f"**{c['curve']}** ({c['method']}; {c['unit']}): breaks at {_fmt(c['breaks_at'])}, "
                   f"fails at {_fmt(c['fails_at'])}\n")
        head = "| level | items | failed | Chamfer (cm) | P2S (cm) | Normal | F@1 cm |" + (" PSNR (dB) |" if psnr else "")
        out.append(head)
        out.append("|" + "---|" * (head.count("|") - 1))
        for p in c["points"]:
            failed = sum(p["failures"].values())
            cells = [p["label"], str(p["items"]), str(failed), _fmt(p.get("chamfer_cm")), _fmt(p.get("p2s_cm")),
                     _fmt(p.get("normal"), 3), _fmt(p.get("fscore_1cm"), 3)] + ([_fmt(p.get("psnr_db"))] if psnr else [])
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)
