"""The cheapest extraction resolution for a target error, found coarse to fine on the
field itself (``--target-error CM``).

Marching cubes places a surface within about a voxel of the field's own level set; a
finer grid moves it less and less. Extracting at a ladder of resolutions
(:data:`LADDER`: 64, 96, 128, 192, … each 1.5× the last, up to ``max_resolution``), the
change between two successive meshes (the symmetric mean surface distance, world
centimetres) estimates how far the coarser one still is from the field's surface; the
first pair that changes by no more than the target stops the ladder, and the finer
mesh of the pair is kept (it is already paid for and is closer still). The coarse rungs
are cheap (adaptive extraction's cost grows with the surface's area in voxels); what
the whole ladder costs against one extraction is measured in docs/BENCHMARKS.md.

What it bounds is the *extraction* error, not the method's error against the truth:
no resolution makes a network's surface closer to the person than the network puts
it; ``recon bench digitize --target-error`` measures both, and how often the estimate
holds against a finer reference extraction.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Optional

import numpy as np

from .errors import FieldError, InputError

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

    from .extract import Extraction, ExtractConfig
    from .field import Field

__all__ = ["LADDER", "ladder", "mesh_change_cm", "extract_to_target"]

#: Resolutions the search climbs (each about 1.5x the last).
LADDER = (64, 96, 128, 192, 256, 384, 512, 768, 1024)
#: Surface samples per mesh for the change between two meshes (seeded).
CHANGE_SAMPLES = 20_000


def ladder(max_resolution: int) -> list[int]:
    """The resolutions of :data:`LADDER` up to ``max_resolution`` (which ends it, if it
    is not on the ladder)."""
    if not isinstance(max_resolution, int) or max_resolution < LADDER[0]:
        raise InputError(f"max_resolution: expected an integer >= {LADDER[0]}, got {max_resolution!r}")
    steps = [r for r in LADDER if r < max_resolution]
    return steps + [max_resolution]


def mesh_change_cm(a: "trimesh.Trimesh", b: "trimesh.Trimesh", scale: float = 1.0,
                   samples: int = CHANGE_SAMPLES) -> float:
    """The symmetric mean surface distance between ``a`` and ``b`` (the mean of the two
    one-sided means over ``samples`` seeded area-uniform points), in centimetres of
    the world: ``scale`` world metres per field unit."""
    import trimesh

    from .meshquery import MeshQuery

    one_sided = []
    for src, dst in ((a, b), (b, a)):
        pts, _ = trimesh.sample.sample_surface(src, samples, seed=0)
        one_sided.append(float(np.mean(MeshQuery.from_trimesh(dst).distance(pts))))
    return 100.0 * scale * 0.5 * (one_sided[0] + one_sided[1])


def extract_to_target(field: "Field", config: "ExtractConfig", scale: float = 1.0) -> tuple["Extraction", dict]:
    """Climb the ladder until two successive meshes differ by at most
    ``config.target_error_cm``; ``(extraction, record)``, the record with the steps
    (resolution, seconds, change from the previous), the chosen resolution and whether
    the target was met (if not, the finest mesh is returned and the record says by how
    much it still changed). ``scale``: world metres per field unit."""
    from .extract import Extractor

    target = float(config.target_error_cm)
    steps: list[dict] = []
    previous: Optional["Extraction"] = None
    last_error: Optional[FieldError] = None
    t0 = time.perf_counter()
    chosen = None
    for r in ladder(config.max_resolution):
        one = dataclasses.replace(config, resolution=r, target_error_cm=None)
        try:
            result = Extractor(one).extract(field)
        except FieldError as exc:  # no surface yet at this resolution (a thin field): climb on
            steps.append({"resolution": r, "seconds": None, "change_cm": None, "note": str(exc).split(";")[0]})
            last_error = exc
            continue
        step = {"resolution": r, "seconds": result.stats.seconds, "faces": result.stats.faces, "change_cm": None}
        if previous is not None:
            step["change_cm"] = mesh_change_cm(previous.mesh, result.mesh, scale)
        steps.append(step)
        if step["change_cm"] is not None and step["change_cm"] <= target:
            chosen = result
            break
        previous = result
    met = chosen is not None
    if chosen is None:
        if previous is None:
            raise last_error  # no resolution up to the maximum found a surface
        chosen = previous
    record = {"target_error_cm": target, "max_resolution": config.max_resolution, "met": met,
              "chosen_resolution": chosen.stats.resolution, "steps": steps,
              "seconds": time.perf_counter() - t0}
    if not met:
        changes = [s["change_cm"] for s in steps if s["change_cm"] is not None]
        record["note"] = (f"target {target:g} cm not met by --max-resolution {config.max_resolution}: the mesh still "
                          f"changed by {changes[-1]:.3g} cm at its last step" if changes else
                          f"target {target:g} cm not checked: only one resolution up to {config.max_resolution} "
                          "found a surface")
    return chosen, record
