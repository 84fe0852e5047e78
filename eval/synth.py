"""``recon synth scans``: many synthetic scans, in parallel and resumable.

Scan ``i`` of a run with seed ``S`` is ``random_scan_spec(S + i)`` written to
``DIR/scan_<i>``; a scan folder is complete once its ``meta.json`` exists (written
last by :func:`eval.scans.save_scan`), so an interrupted run resumes where it
stopped and never mistakes a half-written scan for a finished one.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError
from recon.parallel import worker_context

__all__ = ["ScanSetConfig", "write_scan_set", "scan_folder_name"]


@dataclass
class ScanSetConfig:
    """How many synthetic scans to make, and how."""

    count: int = field(default=10, metadata={"help": "number of scans"})
    seed: int = field(default=0, metadata={"help": "seed of scan 0 (scan i uses seed + i)"})
    workers: int = field(default=2, metadata={"help": "worker processes"})
    tiny: bool = field(default=False, metadata={"help": "coarse garments (fast; for tests and demos)"})
    voxel_size: Optional[float] = field(
        default=None, metadata={"help": "garment extraction voxel in metres (default: the scans module's)"}
    )

    def validate(self) -> None:
        if self.count < 1:
            raise InputError(f"count: expected at least 1 scan, got {self.count}")
        if self.seed < 0:
            raise InputError(f"seed: expected a non-negative integer, got {self.seed}")
        if self.workers < 1:
            raise InputError(f"workers: expected at least 1, got {self.workers}")


def scan_folder_name(index: int) -> str:
    return f"scan_{index:05d}"


def _make_scan(seed: int, folder: str, tiny: bool, voxel_size: Optional[float]) -> dict:
    from eval.scans import generate_scan, random_scan_spec, save_scan

    spec = random_scan_spec(seed, tiny=tiny, voxel_size=voxel_size)
    scan = generate_scan(spec)
    save_scan(scan, folder, force=True)  # only incomplete folders get here
    return {"folder": folder, "seconds": scan.meta.get("timings", {}).get("total")}


def write_scan_set(out_dir: Path, cfg: ScanSetConfig, *, progress: bool = True) -> dict:
    """Generate ``cfg.count`` scans into ``out_dir`` (created if its parent exists)."""
    cfg.validate()
    from recon.io import prepare_output_folder

    out_dir = prepare_output_folder(out_dir)
    jobs = []
    for i in range(cfg.count):
        folder = out_dir / scan_folder_name(i)
        if not (folder / "meta.json").is_file():
            jobs.append((cfg.seed + i, str(folder), cfg.tiny, cfg.voxel_size))
    from tqdm import tqdm

    bar = tqdm(total=cfg.count, initial=cfg.count - len(jobs), desc="scans", unit="scan", disable=not progress)
    seconds = []
    try:
        if cfg.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                seconds.append(_make_scan(*job)["seconds"])
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=min(cfg.workers, len(jobs)), mp_context=worker_context()) as pool:
                for fut in as_completed([pool.submit(_make_scan, *job) for job in jobs]):
                    seconds.append(fut.result()["seconds"])
                    bar.update(1)
    finally:
        bar.close()
    return {"scans": cfg.count, "written": len(jobs), "skipped": cfg.count - len(jobs), "seconds": seconds}
