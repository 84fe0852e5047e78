"""The one reader of the single-image set layout on disk (what ``recon synth
single-image`` writes; ``eval.datasets`` is its writer)::

    DIR/<scan>/scan.ply, meta.json
    DIR/<scan>/views/y<yaw>_p<pitch>/view.json          (present once the view is complete)
        rgb_<R>.png, mask_<R>.png, normal_front_<R>.png, normal_back_<R>.png,
        depth_<R>.png, camera_<R>.json                    (one set per rendered size R)

Every consumer (training data, benchmarks, calibration) finds its files here, so the
names are written once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from .errors import InputError

__all__ = ["SetView", "KINDS", "file_name", "list_views", "scan_names", "view_resolutions", "pose_name"]

#: The per-size files of a view.
KINDS = ("rgb", "mask", "normal_front", "normal_back", "depth", "camera")


def file_name(kind: str, resolution: int) -> str:
    """The name of a view's ``kind`` file at size ``resolution`` (one of :data:`KINDS`)."""
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    return f"{kind}_{int(resolution)}{'.json' if kind == 'camera' else '.png'}"


@dataclass(frozen=True)
class SetView:
    """One finished view of a scan at one rendered size ``resolution``."""

    scan_dir: Path
    view_dir: Path
    resolution: int

    @property
    def scan(self) -> str:
        return self.scan_dir.name

    @property
    def view(self) -> str:
        return self.view_dir.name

    def file(self, kind: str) -> Path:
        """``kind``: one of :data:`KINDS`."""
        return self.view_dir / file_name(kind, self.resolution)

    @property
    def image(self) -> Path:
        return self.file("rgb")

    @property
    def mask(self) -> Path:
        return self.file("mask")

    @property
    def camera(self) -> Path:
        return self.file("camera")

    @property
    def gt(self) -> Path:
        """The scan's ground-truth mesh."""
        return self.scan_dir / "scan.ply"

    def load_camera(self):
        from .camera import load_camera

        return load_camera(self.camera)

    @property
    def subject_depth_m(self) -> float | None:
        """A photo-like (perspective) view's subject depth (m), recorded in its
        ``view.json`` for weak perspective; None for the other views."""
        import json

        path = self.view_dir / "view.json"
        photo = json.loads(path.read_text(encoding="utf-8")).get("photo") if path.is_file() else None
        return float(photo["subject_depth_m"]) if photo else None


def view_resolutions(view_dir: Path) -> list[int]:
    """The sizes R a view was rendered at (its ``rgb_<R>.png`` files), ascending."""
    out = []
    for p in Path(view_dir).glob("rgb_*.png"):
        tail = p.stem.split("_", 1)[1]
        if tail.isdigit():
            out.append(int(tail))
    return sorted(out)


def _resolution(view_dir: Path, wanted: int, exact: bool) -> int:
    have = view_resolutions(view_dir)
    if exact:
        if wanted not in have:
            raise InputError(f"view {view_dir}: no rgb_{wanted}.png (rendered at {have or 'no size'}; "
                             f"expected a view written by `recon synth single-image --resolutions {wanted}`)")
        return wanted
    if not have:
        raise InputError(f"view {view_dir}: no rgb_<R>.png (expected a view written by `recon synth single-image`)")
    bigger = [r for r in have if r >= wanted]
    return bigger[0] if bigger else have[-1]


def scan_names(root: Path) -> list[str]:
    """The scan folders of a set (those with a ``scan.ply``), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"single-image set {root}: no such folder (make one with `recon synth scans` and "
                         f"`recon synth single-image`)")
    return sorted(p.name for p in root.iterdir() if p.is_dir() and (p / "scan.ply").is_file())


def list_views(root: Path, resolution: int, scans: Optional[Sequence[str]] = None, *, exact: bool = False,
               views_per_scan: Optional[int] = None, view_step: int = 1) -> list[SetView]:
    """Every finished view (``view.json`` present) of the set ``root``, sorted by scan
    and view: of the scans named ``scans`` (default: all), every ``view_step``-th view
    of each, at most ``views_per_scan`` of them. ``exact``: the view must have been
    rendered at ``resolution``; otherwise the smallest size at least ``resolution`` is
    taken (else the largest)."""
    root = Path(root)
    names = scan_names(root)
    if scans is not None:
        unknown = sorted(set(scans) - set(names))
        if unknown:
            raise InputError(f"single-image set {root}: no scans {unknown} (it has {len(names)} scans)")
        names = [n for n in names if n in set(scans)]
    if view_step < 1 or (views_per_scan is not None and views_per_scan < 1):
        raise InputError(f"views: expected view_step >= 1 and views_per_scan >= 1, got {view_step}, {views_per_scan}")
    out = []
    for name in names:
        scan_dir = root / name
        done = sorted(v for v in (scan_dir / "views").glob("y*") if (v / "view.json").is_file())[::view_step]
        out += [SetView(scan_dir, v, _resolution(v, resolution, exact)) for v in done[:views_per_scan]]
    if not out:
        raise InputError(f"single-image set {root}: no finished views (expected <scan>/views/<view>/view.json)")
    return out


def pose_name(scan_dir: Path) -> str:
    """The pose of a synthetic scan (its ``meta.json`` spec: a preset's name, or the
    pose kind), or ``"unknown"`` for a scan that does not say."""
    try:
        pose = json.loads((Path(scan_dir) / "meta.json").read_text(encoding="utf-8"))["spec"]["pose"]
        return str(pose.get("name") or pose["kind"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return "unknown"
