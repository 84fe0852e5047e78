"""The Field contract: what every method hands to the shared extraction stack.

A field maps world points to scalar values, ``values = field(points)``:

* ``points``: ``torch.Tensor`` of shape ``(N, 3)``, float32, world metres, on
  ``field.device``;
* ``values``: ``torch.Tensor`` of shape ``(N,)``, any float dtype.

Each field carries what extraction needs to know and must never guess:

* ``bounds``: the axis-aligned box in which the surface lies (:class:`Bounds`);
* ``kind``: occupancy (in [0, 1], level 0.5), density (>= 0), or signed distance;
* ``level``: the iso-value of the surface;
* ``inside_above``: whether "inside" means values above the level (occupancy,
  density) or below it (signed distance: negative inside).

Use :func:`evaluate` to evaluate a field on many points: chunked, without
gradients, on the field's device, with a progress bar on long evaluations and a
clear error on NaN/inf values. The built-in fields (sphere, box, torus, capsules,
soft occupancy and triangle meshes) are used by tests, demos and benchmarks.
"""

from __future__ import annotations

import enum
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .checks import positive
from .errors import FieldError, InputError
from .meshquery import MeshQuery

__all__ = [
    "Bounds",
    "FieldKind",
    "Field",
    "evaluate",
    "SphereField",
    "BoxField",
    "TorusField",
    "CapsulesField",
    "SoftOccupancyField",
    "MeshField",
    "BUILTIN_FIELDS",
    "field_from_spec",
]


class FieldKind(str, enum.Enum):
    """What a field's values mean; decides the default level and which side is inside."""

    OCCUPANCY = "occupancy"  # in [0, 1], inside above the level (0.5)
    DENSITY = "density"  # >= 0 (NeRF-style), inside above a chosen level
    SIGNED_DISTANCE = "signed_distance"  # metres, negative inside, level 0

    @property
    def inside_above(self) -> bool:
        return self is not FieldKind.SIGNED_DISTANCE


@dataclass(frozen=True)
class Bounds:
    """Axis-aligned box ``[lo, hi]`` in world metres."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = np.asarray(self.lo, dtype=np.float64)
        hi = np.asarray(self.hi, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,):
            raise InputError(f"bounds: expected lo and hi of 3 values each, got {lo.shape} and {hi.shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise InputError(f"bounds: expected finite values, got lo={lo.tolist()} hi={hi.tolist()}")
        if not (hi > lo).all():
            bad = [ax for ax, ok in zip("xyz", hi > lo) if not ok]
            raise InputError(
                f"bounds: expected hi > lo on every axis (a box of positive volume), but axis "
                f"{', '.join(bad)} has lo={lo.tolist()} hi={hi.tolist()} "
                f"({'zero-volume' if (hi >= lo).all() else 'inverted'} box)"
            )
        object.__setattr__(self, "lo", tuple(float(v) for v in lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in hi))

    @classmethod
    def around(cls, points: np.ndarray, margin: float = 0.1) -> "Bounds":
        """The bounding box of ``points`` (M, 3) grown by ``margin`` × its largest extent on
        every side (so the surface does not touch the box)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            raise InputError("bounds: cannot build a box around zero points")
        lo, hi = points.min(0), points.max(0)
        pad = margin * float((hi - lo).max())
        return cls(tuple(lo - pad), tuple(hi + pad))

    @property
    def size(self) -> np.ndarray:
        return np.asarray(self.hi) - np.asarray(self.lo)

    @property
    def center(self) -> np.ndarray:
        return (np.asarray(self.hi) + np.asarray(self.lo)) / 2

    def cube(self) -> "Bounds":
        """The smallest cube with the same centre that contains this box."""
        half = float(self.size.max()) / 2
        return Bounds(tuple(self.center - half), tuple(self.center + half))

    def to_dict(self) -> dict:
        return {"lo": list(self.lo), "hi": list(self.hi)}


class Field:
    """Base class of implicit fields (see the module docstring for the contract).

    Subclasses implement :meth:`forward` on a ``(N, 3)`` float32 tensor. They set
    ``bounds``, ``kind`` and optionally ``level`` (default: 0.5 for occupancy, 0 for
    signed distance; density fields must give one)."""

    kind: FieldKind = FieldKind.OCCUPANCY
    device: torch.device = torch.device("cpu")

    def __init__(self, bounds: Bounds, kind: FieldKind, level: float | None = None) -> None:
        self.bounds = bounds
        self.kind = FieldKind(kind)
        if level is None:
            if self.kind is FieldKind.DENSITY:
                raise InputError("level: a density field needs an explicit level (densities have no natural one)")
            level = 0.5 if self.kind is FieldKind.OCCUPANCY else 0.0
        level = float(level)
        if not math.isfinite(level):
            raise InputError(f"level: expected a finite number, got {level}")
        self.level = level

    @property
    def inside_above(self) -> bool:
        """True when points with values above the level are inside."""
        return self.kind.inside_above

    def forward(self, points: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"points: expected shape (N, 3), got {tuple(points.shape)}")
        return self.forward(points)

    def describe(self) -> dict:
        """A JSON-friendly description (for stats records and logs)."""
        return {
            "type": type(self).__name__,
            "kind": self.kind.value,
            "level": self.level,
            "inside_above": self.inside_above,
            "bounds": self.bounds.to_dict(),
        }


def evaluate(
    field: Field,
    points: np.ndarray | torch.Tensor,
    *,
    chunk_size: int = 1 << 18,
    progress: bool | None = None,
    desc: str = "evaluating field",
) -> np.ndarray:
    """Evaluate ``field`` at ``points`` (N, 3) world metres; returns float32 values (N,).

    Works in chunks of ``chunk_size`` points under ``torch.no_grad()`` on
    ``field.device``. ``progress=None`` shows a bar only for long evaluations (more
    than 16 chunks) on an interactive terminal. Raises :class:`FieldError` when the
    field returns NaN or inf, naming how many and where."""
    if chunk_size < 1:
        raise InputError(f"chunk_size: expected a positive integer, got {chunk_size}")
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"points: expected shape (N, 3), got {points.shape}")
    n = len(points)
    out = np.empty(n, dtype=np.float32)
    n_chunks = (n + chunk_size - 1) // chunk_size
    if progress is None:
        progress = n_chunks > 16 and sys.stderr.isatty()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=desc, unit="pt", unit_scale=True, leave=False)
    device = getattr(field, "device", torch.device("cpu"))
    try:
        with torch.no_grad():
            for start in range(0, n, chunk_size):
                chunk = torch.from_numpy(np.ascontiguousarray(points[start : start + chunk_size], dtype=np.float32))
                values = field(chunk.to(device))
                if values.shape != (len(chunk),):
                    raise FieldError(
                        f"{type(field).__name__} returned values of shape {tuple(values.shape)} for "
                        f"{len(chunk)} points; expected ({len(chunk)},)"
                    )
                out[start : start + len(chunk)] = values.detach().float().cpu().numpy()
                if bar is not None:
                    bar.update(len(chunk))
    finally:
        if bar is not None:
            bar.close()
    bad = ~np.isfinite(out)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise FieldError(
            f"{type(field).__name__} returned {int(bad.sum())} non-finite values (NaN or inf) out of {n}; "
            f"first at point {points[first].tolist()} (value {out[first]}). Expected finite values everywhere "
            f"in the bounds."
        )
    return out


# --------------------------------------------------------------------------- built-in fields


def _vec3(name: str, value: Sequence[float]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise InputError(f"{name}: expected 3 finite numbers, got {value!r}")
    return arr


def _padded(lo: np.ndarray, hi: np.ndarray, margin: float = 0.1) -> Bounds:
    pad = margin * float((hi - lo).max())
    return Bounds(tuple(lo - pad), tuple(hi + pad))


class SphereField(Field):
    """Signed distance to a sphere (exact)."""

    def __init__(self, center=(0.0, 0.0, 0.0), radius: float = 0.5, bounds: Bounds | None = None):
        self.center = _vec3("center", center)
        self.radius = positive("radius", radius)
        super().__init__(bounds or _padded(self.center - radius, self.center + radius), FieldKind.SIGNED_DISTANCE)
        self._c = torch.tensor(self.center, dtype=torch.float32)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return torch.linalg.norm(points - self._c.to(points.device), dim=1) - self.radius


class BoxField(Field):
    """Signed distance to an axis-aligned box with half extents ``half_size`` (exact)."""

    def __init__(self, center=(0.0, 0.0, 0.0), half_size=(0.4, 0.3, 0.2), bounds: Bounds | None = None):
        self.center = _vec3("center", center)
        self.half_size = _vec3("half_size", half_size)
        if (self.half_size <= 0).any():
            raise InputError(f"half_size: expected positive values, got {self.half_size.tolist()}")
        super().__init__(
            bounds or _padded(self.center - self.half_size, self.center + self.half_size), FieldKind.SIGNED_DISTANCE
        )
        self._c = torch.tensor(self.center, dtype=torch.float32)
        self._h = torch.tensor(self.half_size, dtype=torch.float32)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        q = (points - self._c.to(points.device)).abs() - self._h.to(points.device)
        outside = torch.linalg.norm(q.clamp(min=0), dim=1)
        inside = q.max(dim=1).values.clamp(max=0)
        return outside + inside


class TorusField(Field):
    """Signed distance to a torus around the Y axis (ring radius ``major``, tube ``minor``)."""

    def __init__(self, center=(0.0, 0.0, 0.0), major: float = 0.35, minor: float = 0.12, bounds: Bounds | None = None):
        self.center = _vec3("center", center)
        self.major = positive("major", major)
        self.minor = positive("minor", minor)
        if self.minor >= self.major:
            raise InputError(f"minor: expected minor < major for a ring torus, got minor={minor} major={major}")
        ext = np.array([major + minor, minor, major + minor])
        super().__init__(bounds or _padded(self.center - ext, self.center + ext), FieldKind.SIGNED_DISTANCE)
        self._c = torch.tensor(self.center, dtype=torch.float32)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        # Lengths by vector_norm, as in the other built-in fields, never torch.sqrt: on CPU
        # torch's float32 sqrt runs through MKL's VML in 2048-element pieces across
        # threads, and in rare runs under load the second thread's pieces came back with
        # 2^-12 relative error (the extraction flake of issue 2; docs/EXTRACTION.md).
        p = points - self._c.to(points.device)
        ring = torch.linalg.vector_norm(p[:, [0, 2]], dim=1) - self.major
        return torch.linalg.vector_norm(torch.stack([ring, p[:, 1]], 1), dim=1) - self.minor


class CapsulesField(Field):
    """Union of capsules (segments ``a``–``b`` with radius ``r``): a stick figure.

    The union's value is the minimum of the capsule distances: exact outside, a
    lower bound on the depth inside, which is all extraction needs."""

    def __init__(self, segments: np.ndarray, radii: np.ndarray, bounds: Bounds | None = None):
        seg = np.asarray(segments, dtype=np.float64)
        rad = np.asarray(radii, dtype=np.float64).reshape(-1)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3):
            raise InputError(f"segments: expected shape (K, 2, 3), got {seg.shape}")
        if len(rad) != len(seg) or (rad <= 0).any():
            raise InputError(f"radii: expected {len(seg)} positive values, got {rad.tolist()}")
        self.segments, self.radii = seg, rad
        lo = (seg.min(axis=1) - rad[:, None]).min(0)
        hi = (seg.max(axis=1) + rad[:, None]).max(0)
        super().__init__(bounds or _padded(lo, hi), FieldKind.SIGNED_DISTANCE)
        self._a = torch.tensor(seg[:, 0], dtype=torch.float32)
        self._b = torch.tensor(seg[:, 1], dtype=torch.float32)
        self._r = torch.tensor(rad, dtype=torch.float32)

    @classmethod
    def stick_figure(cls, height: float = 1.8) -> "CapsulesField":
        """A crude human of ``height`` metres, Y up, feet at y=0: torso, head, arms, legs."""
        s = height / 1.8
        j = {  # joint positions for a 1.8 m figure in an A-pose
            "pelvis": (0, 0.95, 0), "neck": (0, 1.45, 0), "head": (0, 1.62, 0.02),
            "l_sh": (0.18, 1.42, 0), "l_el": (0.38, 1.18, 0), "l_wr": (0.52, 0.95, 0.05),
            "r_sh": (-0.18, 1.42, 0), "r_el": (-0.38, 1.18, 0), "r_wr": (-0.52, 0.95, 0.05),
            "l_hip": (0.1, 0.92, 0), "l_kn": (0.12, 0.5, 0.02), "l_an": (0.13, 0.08, 0), "l_toe": (0.14, 0.04, 0.15),
            "r_hip": (-0.1, 0.92, 0), "r_kn": (-0.12, 0.5, 0.02), "r_an": (-0.13, 0.08, 0), "r_toe": (-0.14, 0.04, 0.15),
        }  # fmt: skip
        bones = [
            ("pelvis", "neck", 0.14), ("neck", "head", 0.1), ("l_sh", "r_sh", 0.06),
            ("l_sh", "l_el", 0.05), ("l_el", "l_wr", 0.04), ("r_sh", "r_el", 0.05), ("r_el", "r_wr", 0.04),
            ("l_hip", "l_kn", 0.07), ("l_kn", "l_an", 0.05), ("l_an", "l_toe", 0.04),
            ("r_hip", "r_kn", 0.07), ("r_kn", "r_an", 0.05), ("r_an", "r_toe", 0.04),
        ]  # fmt: skip
        seg = np.array([[j[a], j[b]] for a, b, _ in bones], dtype=np.float64) * s
        rad = np.array([r for _, _, r in bones]) * s
        return cls(seg, rad)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        a, b, r = (t.to(points.device) for t in (self._a, self._b, self._r))
        ab = b - a  # (K, 3)
        ap = points[:, None, :] - a[None]  # (N, K, 3)
        t = ((ap * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-12)).clamp(0, 1)
        d = torch.linalg.norm(ap - t[..., None] * ab, dim=-1) - r  # (N, K)
        return d.min(dim=1).values


class SoftOccupancyField(Field):
    """Occupancy ``sigmoid(-sdf / width)`` of a signed-distance field: a smooth,
    low-contrast occupancy like a network's output (values stay near 0.5 within
    several ``width`` of the surface, which is what breaks lossy octrees)."""

    def __init__(self, sdf: Field, width: float = 0.05):
        if sdf.kind is not FieldKind.SIGNED_DISTANCE:
            raise InputError(f"sdf: expected a signed-distance field, got a {sdf.kind.value} field")
        self.sdf = sdf
        self.width = positive("width", width)
        super().__init__(sdf.bounds, FieldKind.OCCUPANCY, level=0.5)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(-(self.sdf(points) - self.sdf.level) / self.width)


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh, negative when its faces point inward."""
    v = np.asarray(vertices, np.float64)[np.asarray(faces)]
    v = v - v.reshape(-1, 3).mean(0)  # about the centroid: less cancellation far from the origin
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


class MeshField(Field):
    """Signed distance to a triangle mesh (:meth:`recon.meshquery.MeshQuery.signed_distance`):
    the sign from libigl's fast winding number (inside where the winding number exceeds
    0.5, robust to small holes and self-intersections), the distance from open3d's
    ray-casting scene (exact point-to-triangle distance, float32)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, bounds: Bounds | None = None, *, name: str = "mesh"):
        self.notes: list[str] = []
        vertices, faces = np.asarray(vertices), np.asarray(faces)
        if len(faces) and _signed_volume(vertices, faces) < 0:
            # inside-out (every face wound inward): its winding number is -1 inside, so the
            # "inside" test would find nothing; the surface is the same, with faces turned
            faces = faces[:, ::-1]
            self.notes.append(f"{name}: the mesh is inside-out (its faces point inward, signed volume < 0); "
                              "its faces were turned around")
        self._query = MeshQuery(vertices, faces, name=name)
        self.vertices, self.faces = self._query.vertices, self._query.faces
        super().__init__(bounds or Bounds.around(self.vertices, 0.1), FieldKind.SIGNED_DISTANCE)

    @classmethod
    def from_file(cls, path: str | Path, bounds: Bounds | None = None) -> "MeshField":
        from .io import read_mesh

        mesh = read_mesh(path)
        return cls(mesh.vertices, mesh.faces, bounds, name=str(path))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        q = points.detach().cpu().numpy().astype(np.float32)
        return torch.from_numpy(self._query.signed_distance(q)).to(points.device)


BUILTIN_FIELDS = ("sphere", "box", "torus", "capsules")


def field_from_spec(spec: str, bounds: Bounds | None = None) -> Field:
    """A field from a CLI spec: ``sphere``, ``box``, ``torus``, ``capsules`` (a stick
    figure, 1.8 m, Y up) or ``mesh:PATH`` (signed distance to a mesh file)."""
    name, _, arg = spec.partition(":")
    if name == "mesh":
        if not arg:
            raise InputError("--field: expected mesh:PATH with the path of an OBJ/PLY/GLB file, got 'mesh:'")
        return MeshField.from_file(arg, bounds)
    builders = {
        "sphere": lambda: SphereField(bounds=bounds),
        "box": lambda: BoxField(bounds=bounds),
        "torus": lambda: TorusField(bounds=bounds),
        "capsules": lambda: CapsulesField.stick_figure() if bounds is None else _with_bounds(CapsulesField.stick_figure(), bounds),
    }
    if name not in builders or arg:
        raise InputError(
            f"--field: expected one of {', '.join(BUILTIN_FIELDS)} or mesh:PATH, got {spec!r}"
        )
    return builders[name]()


def _with_bounds(field: Field, bounds: Bounds) -> Field:
    field.bounds = bounds
    return field
