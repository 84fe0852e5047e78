"""``recon synth scans``: many synthetic scans, in parallel and resumable.

Scan ``i`` of a run with seed ``S`` is ``random_scan_spec(S + i)`` written to
``DIR/scan_<i>``; a scan folder is complete once its ``meta.json`` exists (written
last by :func:`eval.scans.save_scan`), so an interrupted run resumes where it
stopped and never mistakes a half-written scan for a finished one.

``DIR/synth.json`` records the settings that make the scans (seed, tiny, voxel size):
a run into a folder made with other settings is refused (``--force`` redoes every
scan), so one folder never mixes two sets. A larger ``--count`` extends a set.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from recon.errors import InputError
from recon.parallel import ExecutorConfig, run_jobs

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
        from eval.scans import random_scan_spec

        random_scan_spec(self.seed, tiny=self.tiny, voxel_size=self.voxel_size)  # the workers' own checks, up front

    def record(self) -> dict:
        """What decides the scans' content (the count only decides how many)."""
        return {"seed": self.seed, "tiny": self.tiny, "voxel_size": self.voxel_size}


def scan_folder_name(index: int) -> str:
    return f"scan_{index:05d}"


def _make_scan(seed: int, folder: str, tiny: bool, voxel_size: Optional[float]) -> dict:
    from eval.scans import generate_scan, random_scan_spec, save_scan

    spec = random_scan_spec(seed, tiny=tiny, voxel_size=voxel_size)
    scan = generate_scan(spec)
    save_scan(scan, folder, force=True)  # only incomplete folders get here
    return {"folder": folder, "seconds": scan.meta.get("timings", {}).get("total")}


SET_RECORD = "synth.json"

#: What one scan build needs (a worker measured ~0.9 GB): Ray schedules by it.
SCAN_MEMORY_GB = 1.0


_REMEDY = "pass --force to redo every scan, or write to another folder"


def _check_same_set(out_dir: Path, cfg: ScanSetConfig) -> None:
    """Refuse to resume a folder whose scans were made with other settings: those in its
    record, and the seed in each finished scan's ``meta.json`` (folders from before the
    record have only these)."""
    from recon.io import check_set_record

    check_set_record(out_dir, SET_RECORD, cfg.record(), "scan folder", _REMEDY)
    for meta in sorted(out_dir.glob("scan_*/meta.json")):
        index = meta.parent.name.removeprefix("scan_")
        seed = json.loads(meta.read_text()).get("seed") if index.isdigit() else None
        if isinstance(seed, int) and seed != cfg.seed + int(index):
            raise InputError(f"scan folder {out_dir}: made with seed {seed - int(index)} ({meta.parent.name} has seed "
                             f"{seed}; this run: {cfg.seed}); expected the same settings to resume ({_REMEDY})")


def write_scan_set(out_dir: Path, cfg: ScanSetConfig, *, progress: bool = True, force: bool = False,
                   executor: ExecutorConfig | None = None) -> dict:
    """Generate ``cfg.count`` scans into ``out_dir`` (created if its parent exists).
    Every setting is checked before the folder is created; finished scans are kept unless
    ``force``, and a folder made with other settings is refused (module doc)."""
    cfg.validate()
    from recon.errors import Interrupted
    from recon.io import prepare_output_folder, remove_stale_temporaries, write_json

    if Path(out_dir).is_dir() and not force:
        _check_same_set(Path(out_dir), cfg)
    out_dir = prepare_output_folder(out_dir)
    write_json(cfg.record(), out_dir / SET_RECORD, force=True)
    jobs = []
    for i in range(cfg.count):
        folder = out_dir / scan_folder_name(i)
        remove_stale_temporaries(folder)  # left by a kill mid-write
        if force or not (folder / "meta.json").is_file():
            jobs.append((cfg.seed + i, str(folder), cfg.tiny, cfg.voxel_size))
    from tqdm import tqdm

    bar = tqdm(total=cfg.count, initial=cfg.count - len(jobs), desc="scans", unit="scan", disable=not progress)
    seconds: list = []
    try:
        run_jobs(_make_scan, jobs, workers=cfg.workers, executor=executor, memory_gb=SCAN_MEMORY_GB,
                 on_result=lambda r: (seconds.append(r["seconds"]), bar.update(1)))
    except KeyboardInterrupt:
        # counted on disk: a job may finish writing after the signal, before its result arrives
        done = sum((out_dir / scan_folder_name(i) / "meta.json").is_file() for i in range(cfg.count))
        raise Interrupted(f"{done} of {cfg.count} scans are complete in {out_dir}; the same command resumes the "
                          "rest") from None
    finally:
        bar.close()
    return {"scans": cfg.count, "written": len(jobs), "skipped": cfg.count - len(jobs), "seconds": seconds}
