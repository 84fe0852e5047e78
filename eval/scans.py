"""Synthetic clothed-human scans: the ground truth the toolkit trains and judges on.

No licensed scans exist here, so ground truth is made: an anny body (:mod:`recon.body`)
in a pose, dressed in procedural garments and hair (:mod:`eval.garments`), combined
into **one watertight, manifold, outward-oriented mesh with per-vertex albedo**,
deterministic from a :class:`ScanSpec` (and :func:`random_scan_spec` draws a whole spec
from one seed). Saved as ``<folder>/scan.ply`` + ``<folder>/meta.json``.

Public API
----------
* :class:`PoseSpec`, :class:`ScanSpec` (with :class:`~eval.garments.Garment`,
  :class:`~eval.garments.Hair`), :class:`Scan`;
* :func:`generate_scan` ``(spec) -> Scan``; :func:`random_scan_spec` ``(seed) -> ScanSpec``;
* :func:`save_scan` ``(scan, folder, force=False)``, :func:`load_scan` ``(folder)``;
* :func:`mesh_report` ``(mesh) -> dict``: watertight / winding / edge- and
  vertex-manifold / volume / components checks (used on every generated scan).

How the mesh is combined (and why)
----------------------------------
The body is kept **exact**: the anny mesh itself (27k triangles, ~7 mm edges, with the
eyeballs), so fingers, ears, lips and the nose keep all the detail the model has. Each
garment piece is a closed solid given as an implicit field in its own small bounding
box (see :mod:`eval.garments`), extracted with :func:`recon.extract.extract` (adaptive)
at ``voxel_size`` (:data:`DEFAULT_VOXEL_SIZE` = 5 mm; the piece's resolution is its
longest side / voxel, blocks of ~8 cells), which makes it watertight and manifold by
construction; it is then simplified by manifold3d to within ``voxel / 12`` (0.4 mm:
marching cubes' flat regions collapse 3-6x). The body, its eyeballs and all pieces
are unioned exactly with **manifold3d** (``Manifold.batch_boolean``), whose output is
manifold by guarantee; the largest connected component is kept (this drops the
tongue, which floats inside the closed mouth, and fills enclosed cavities such as the
space behind closed lips). Edges are then split to at most :data:`COLOUR_EDGE` (8 mm)
so that patterns are sampled densely enough (geometry unchanged). The union also tells,
per output triangle, which input it came from (``run_original_id``), which decides the
colour: a vertex takes the colour of the topmost layer among its triangles (garment
over body, jacket over t-shirt, hair over all). Every scan is checked by
:func:`mesh_report` (watertight, winding-consistent, edge- and vertex-manifold, one
component, positive volume) before it is returned.

Thin parts stay intact because shells are at least three voxels thick (two-voxel walls
were measured to perforate: a skirt at 5 mm voxels with 1 cm walls had genus ~70, with
1.5 cm walls genus 0); at the default voxel a skirt's wall is therefore 1.5 cm thick.

Measured (this 2-core CPU, anny model already built, one process): a typical outfit
(top, bottoms, shoes, hair; 3-5 pieces) takes **3-7 s** per scan at the default 5 mm
(most of it in the extraction), ~1.3-1.5x that at 4 mm; the coarse
:data:`TINY_VOXEL_SIZE` (12 mm, tests) takes 0.5-2 s. Outputs have ~170-420k faces.

Alternatives measured: one implicit union of the body SDF (``recon.field.MeshField``)
and all garment fields extracted over the whole body is slower and blurrier: the body
alone takes ~6 s at resolution 512 (4.3 mm voxels) and rounds off fingers and the face;
keeping them needs ~1-2 mm voxels (1000-2000 points along the height), tens of seconds
per scan. Extracting only the garments, each in its own box, and a boolean union
(0.4-1.4 s) is several times cheaper and keeps the body bit-exact.

Albedo
------
Skin: one of :data:`~eval.garments.SKIN_TONES` (random specs pick tones weighted by
the phenotype's ancestry mix) with a faint low-frequency variation; eyes: sclera,
iris, pupil. Garments: base colour and a pattern (solid, stripes, checks, dots)
evaluated at pattern coordinates that follow the body across poses; hair: colour
with strand shading. Colours are uint8 RGBA (alpha 255) in
``mesh.visual.vertex_colors``.

Determinism
-----------
Everything is a function of the spec: random poses, folds, flutes and pattern phases
come from generators seeded by ``(spec.seed, garment index, purpose)``, so adding a
garment does not change the others. The same spec gives bit-identical vertices, faces
and colours (tests check it); ``meta.json`` differs only in its timings.

On disk
-------
``scan.ply`` (binary PLY: float32 positions, uint8 RGBA colours, world metres, Y up,
subject facing +Z, feet near y = 0; shoes' soles may reach a few mm below) and
``meta.json``: ``format``, the full ``spec`` (round-trips through
:meth:`ScanSpec.from_dict`), and for readers ``seed``, ``phenotype``, ``pose`` (spec,
name and the resolved axis-angle rotations per bone), ``garments``, ``hair``,
``skin_tone``, ``resolution`` (voxel size, simplification tolerance, colour edge and
each piece's grid resolution, spacing, bounds and cost), ``body_model`` (name,
version, topology, frame, the posed joints), ``recon_version``, ``mesh`` (the checks
of :func:`mesh_report`) and ``timings`` (seconds per stage). ``meta.json`` is written **last**: a folder
without it is an incomplete item (:func:`load_scan` refuses it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from eval.garments import (
    GARMENT_COLOURS,
    GARMENT_TYPES,
    HAIR_COLOURS,
    HAIR_STYLES,
    PATTERNS,
    SKIN_TONES,
    BodySurface,
    Garment,
    Hair,
    body_colours,
    build_pieces,
    piece_colours,
)
from recon.body import (
    PRESET_NAMES,
    AnnyBody,
    Phenotype,
    Pose,
    preset_pose,
    random_pose,
    walk_pose,
)
from recon.checks import is_int, is_number
from recon.errors import FieldError, InputError, OutputExistsError, ReconError, require

__all__ = [
    "FORMAT",
    "DEFAULT_VOXEL_SIZE",
    "TINY_VOXEL_SIZE",
    "POSE_KINDS",
    "GARMENT_TYPES",
    "HAIR_STYLES",
    "PATTERNS",
    "PoseSpec",
    "ScanSpec",
    "Scan",
    "generate_scan",
    "random_scan_spec",
    "save_scan",
    "load_scan",
    "mesh_report",
    "Garment",
    "Hair",
]

FORMAT = "recon.synthetic-scan/1"
#: Voxel size (m) of the garment extraction for quality scans.
DEFAULT_VOXEL_SIZE = 0.005
#: Voxel size (m) of the fast, coarse setting used by tests (``tiny=True``).
TINY_VOXEL_SIZE = 0.012
#: Garment meshes are simplified (manifold3d) to within ``voxel_size / SIMPLIFY_FRACTION``.
SIMPLIFY_FRACTION = 12.0
#: After the union, edges are split to at most this length (m) so that colours and
#: patterns are sampled densely enough (geometry unchanged).
COLOUR_EDGE = 0.008
POSE_KINDS: tuple[str, ...] = ("preset", "walk", "random", "rotations")

_SCAN_FILE = "scan.ply"
_META_FILE = "meta.json"


# --------------------------------------------------------------------------------------
# Specs
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PoseSpec:
    """How the body is posed.

    * ``kind="preset"``: :func:`recon.body.preset_pose` ``name`` (``rest``, ``a-pose``,
      ``t-pose``);
    * ``kind="walk"``: frame ``frame`` of :func:`recon.body.walk_cycle` ``(frames,
      stride=stride)``;
    * ``kind="random"``: :func:`recon.body.random_pose` with generator seed ``seed``
      and ``scale`` (self-intersecting samples are rejected for the scan's phenotype);
    * ``kind="rotations"``: explicit ``rotations`` (bone -> axis-angle, radians).
    """

    kind: str = "preset"
    name: str = "a-pose"
    frame: int = 0
    frames: int = 30
    stride: float = 1.0
    seed: int = 0
    scale: float = 0.6
    rotations: Mapping[str, Sequence[float]] | None = None

    def __post_init__(self) -> None:
        if self.kind not in POSE_KINDS:
            raise InputError(f"pose kind: unknown {self.kind!r}; valid kinds: {', '.join(POSE_KINDS)}")
        if self.kind == "preset" and self.name not in PRESET_NAMES:
            raise InputError(f"pose: unknown preset {self.name!r}; valid presets: {', '.join(PRESET_NAMES)}")
        if not (is_int(self.frames) and self.frames >= 1):
            raise InputError(f"pose: frames must be a positive integer, got {self.frames!r}")
        if not (is_int(self.frame) and 0 <= self.frame < self.frames):
            raise InputError(f"pose: frame must be an integer in [0, {self.frames - 1}], got {self.frame!r}")
        if not (is_number(self.stride) and 0.0 <= self.stride <= 2.0):
            raise InputError(f"pose: stride must be in [0, 2], got {self.stride!r}")
        if not is_int(self.seed):
            raise InputError(f"pose: seed must be an integer, got {self.seed!r}")
        if not (is_number(self.scale) and 0.0 <= self.scale <= 1.0):
            raise InputError(f"pose: scale must be in [0, 1], got {self.scale!r}")
        if self.kind == "rotations":
            if not isinstance(self.rotations, Mapping):
                raise InputError("pose: kind 'rotations' needs a mapping bone -> axis-angle in 'rotations'")
            Pose(self.rotations)  # validates the values (bone names are checked when posing)
            object.__setattr__(
                self, "rotations", {str(k): [float(x) for x in np.asarray(v).ravel()] for k, v in self.rotations.items()}
            )
        elif self.rotations is not None:
            raise InputError(f"pose: 'rotations' is only used with kind 'rotations', not {self.kind!r}")
        object.__setattr__(self, "stride", float(self.stride))
        object.__setattr__(self, "scale", float(self.scale))

    def resolve(self, body: AnnyBody, phenotype: Phenotype) -> Pose:
        """The :class:`recon.body.Pose` this spec names."""
        if self.kind == "preset":
            return preset_pose(self.name)
        if self.kind == "walk":  # frame k of walk_cycle(frames, stride), without the other frames
            pose = walk_pose(2.0 * math.pi * self.frame / self.frames, stride=self.stride)
            return Pose(pose.rotations, name=f"walk {self.frame}/{self.frames}")
        if self.kind == "random":
            return random_pose(np.random.default_rng(self.seed), body, phenotype, scale=self.scale)
        return Pose(self.rotations or {}, name="rotations")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind}
        if self.kind == "preset":
            d["name"] = self.name
        elif self.kind == "walk":
            d.update(frame=self.frame, frames=self.frames, stride=self.stride)
        elif self.kind == "random":
            d.update(seed=self.seed, scale=self.scale)
        else:
            d["rotations"] = dict(self.rotations or {})
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | str) -> "PoseSpec":
        if isinstance(d, str):
            return cls("preset", name=d)
        if not isinstance(d, Mapping):
            raise InputError(f"pose: expected a mapping or a preset name, got {d!r}")
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise InputError(f"pose: unknown field(s) {unknown}; valid: {', '.join(f.name for f in dataclasses.fields(cls))}")
        return cls(**d)


def _as_garment(g: Any) -> Garment:
    if isinstance(g, Garment):
        return g
    if isinstance(g, str):
        return Garment(g)
    if isinstance(g, Mapping):
        return Garment.from_dict(g)
    raise InputError(
        f"garment: expected a Garment, a type name or a mapping, got {type(g).__name__}; "
        f"valid garments: {', '.join(GARMENT_TYPES)}"
    )


@dataclasses.dataclass(frozen=True)
class ScanSpec:
    """Everything a synthetic scan is made from (and nothing else).

    ``seed`` drives every random choice inside generation (folds, flutes, pattern
    phases); ``phenotype`` (:class:`recon.body.Phenotype` or mapping), ``pose``
    (:class:`PoseSpec`, a mapping or a preset name), ``garments`` (:class:`Garment`,
    type names or mappings), ``hair`` (:class:`Hair`, a style name, or None for none),
    ``skin_tone`` and ``eye_colour`` (sRGB), ``voxel_size`` (m, garment extraction;
    :data:`DEFAULT_VOXEL_SIZE`, or :data:`TINY_VOXEL_SIZE` for fast tests).
    """

    seed: int = 0
    phenotype: Phenotype = dataclasses.field(default_factory=Phenotype)
    pose: PoseSpec = dataclasses.field(default_factory=PoseSpec)
    garments: tuple[Garment, ...] = ()
    hair: Hair | None = None
    skin_tone: tuple[int, int, int] = SKIN_TONES[2]
    eye_colour: tuple[int, int, int] = (80, 60, 40)
    voxel_size: float = DEFAULT_VOXEL_SIZE

    def __post_init__(self) -> None:
        if not is_int(self.seed) or self.seed < 0:
            raise InputError(f"seed: expected a non-negative integer, got {self.seed!r}")
        ph = self.phenotype
        if isinstance(ph, Mapping):
            ph = Phenotype.from_dict(ph)
        elif not isinstance(ph, Phenotype):
            raise InputError(f"phenotype: expected a Phenotype or a mapping, got {type(ph).__name__}")
        object.__setattr__(self, "phenotype", ph)
        pose = self.pose
        if not isinstance(pose, PoseSpec):
            pose = PoseSpec.from_dict(pose)
        object.__setattr__(self, "pose", pose)
        if isinstance(self.garments, (str, Mapping, Garment)) or not isinstance(self.garments, Sequence):
            raise InputError(
                f"garments: expected a list of garments, got {type(self.garments).__name__}; "
                f"valid garments: {', '.join(GARMENT_TYPES)}"
            )
        object.__setattr__(self, "garments", tuple(_as_garment(g) for g in self.garments))
        hair = self.hair
        if isinstance(hair, str):
            hair = Hair(hair)
        elif isinstance(hair, Mapping):
            hair = Hair.from_dict(hair)
        elif hair is not None and not isinstance(hair, Hair):
            raise InputError(f"hair: expected a Hair, a style name or None, got {type(hair).__name__}")
        object.__setattr__(self, "hair", hair)
        from eval.garments import _check_rgb

        object.__setattr__(self, "skin_tone", _check_rgb("skin_tone", self.skin_tone))
        object.__setattr__(self, "eye_colour", _check_rgb("eye_colour", self.eye_colour))
        if not (is_number(self.voxel_size) and 0.001 <= float(self.voxel_size) <= 0.03):
            raise InputError(f"voxel_size: expected metres in [0.001, 0.03], got {self.voxel_size!r}")
        object.__setattr__(self, "voxel_size", float(self.voxel_size))

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "phenotype": self.phenotype.to_dict(),
            "pose": self.pose.to_dict(),
            "garments": [g.to_dict() for g in self.garments],
            "hair": None if self.hair is None else self.hair.to_dict(),
            "skin_tone": list(self.skin_tone),
            "eye_colour": list(self.eye_colour),
            "voxel_size": self.voxel_size,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ScanSpec":
        if not isinstance(d, Mapping):
            raise InputError(f"scan spec: expected a mapping, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise InputError(f"scan spec: unknown field(s) {unknown}; valid: {', '.join(sorted(names))}")
        kw = dict(d)
        for key in ("skin_tone", "eye_colour"):
            if key in kw:
                kw[key] = tuple(kw[key])
        return cls(**kw)


@dataclasses.dataclass
class Scan:
    """A generated (or loaded) scan: ``mesh`` (trimesh, uint8 RGBA vertex colours),
    ``meta`` (what ``meta.json`` holds), ``spec``; ``body`` is the posed body
    (:class:`recon.body.PosedBody`) when generated in this process, else None."""

    mesh: Any
    meta: dict[str, Any]
    spec: ScanSpec
    body: Any = None


# --------------------------------------------------------------------------------------
# Mesh checks
# --------------------------------------------------------------------------------------


def mesh_report(mesh) -> dict[str, Any]:
    """Topology checks of a triangle mesh (``trimesh.Trimesh`` or anything with
    ``vertices`` and ``faces``), computed on vertex indices (no merging):

    * ``watertight``: every undirected edge is used by exactly two faces (trimesh's
      definition of ``is_watertight``);
    * ``winding_consistent``: every directed edge occurs at most once, i.e. the two
      faces at an edge traverse it in opposite directions (trimesh's
      ``is_winding_consistent`` on a watertight mesh);
    * ``edge_manifold``: both of the above;
    * ``vertex_manifold``: around every vertex the faces form a single fan (the link of
      the vertex is one cycle: no two cones touching at a vertex);
    * ``volume_m3`` (signed; > 0 for outward faces), ``components`` (face-connected),
      ``euler`` (V - E + F; 2 per sphere-like component), ``unreferenced_vertices``,
      ``degenerate_faces`` (zero area)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    F = np.asarray(mesh.faces, dtype=np.int64)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    n = len(V)
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    src = np.concatenate([a, b, c])
    dst = np.concatenate([b, c, a])
    dkey = np.sort(src * n + dst)
    ukey = np.sort(np.minimum(src, dst) * n + np.maximum(src, dst))
    starts = np.flatnonzero(np.r_[True, ukey[1:] != ukey[:-1]])
    ucount = np.diff(np.r_[starts, len(ukey)])
    watertight = bool(len(F) > 0 and (ucount == 2).all())
    winding = bool(len(F) > 0 and not (dkey[1:] == dkey[:-1]).any())
    # vertex links: node (v, w) = "w is a neighbour of v"; face (a, b, c) joins (a,b)-(a,c) etc.
    lsrc = np.concatenate([a * n + b, b * n + c, c * n + a])
    ldst = np.concatenate([a * n + c, b * n + a, c * n + b])
    keys, inv = np.unique(np.concatenate([lsrc, ldst]), return_inverse=True)
    m = len(keys)
    g = coo_matrix((np.ones(len(lsrc), np.int8), (inv[: len(lsrc)], inv[len(lsrc) :])), shape=(m, m))
    n_links = connected_components(g, directed=False)[0] if m else 0
    referenced = np.unique(F)
    vertex_manifold = bool(len(F) > 0 and n_links == len(referenced))
    gf = coo_matrix((np.ones(2 * len(F), np.int8), (np.r_[a, b], np.r_[b, c])), shape=(n, n))
    labels = connected_components(gf, directed=False)[1]
    tri = V[F]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    volume = float(np.einsum("ij,ij->i", tri[:, 0], cross).sum() / 6.0)
    return {
        "vertices": int(n),
        "faces": int(len(F)),
        "watertight": watertight,
        "winding_consistent": winding,
        "edge_manifold": bool(watertight and winding),
        "vertex_manifold": vertex_manifold,
        "volume_m3": volume,
        "components": int(len(np.unique(labels[referenced]))) if len(referenced) else 0,
        "euler": int(len(referenced) - len(starts) + len(F)),
        "unreferenced_vertices": int(n - len(referenced)),
        "degenerate_faces": int((np.einsum("ij,ij->i", cross, cross) <= 0).sum()),
    }


def _is_good(report: Mapping[str, Any]) -> bool:
    return bool(
        report["watertight"]
        and report["winding_consistent"]
        and report["edge_manifold"]
        and report["vertex_manifold"]
        and report["volume_m3"] > 0
        and report["components"] == 1
    )


# --------------------------------------------------------------------------------------
# Generation
# --------------------------------------------------------------------------------------


def _to_manifold(m3, vertices: np.ndarray, faces: np.ndarray, what: str):
    mesh = m3.Mesh(
        vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    man = m3.Manifold(mesh)
    if man.status() != m3.Error.NoError:
        raise ReconError(f"synthetic scan: {what} is not a closed manifold mesh ({man.status()})")
    return man.as_original()


def _recon_version() -> str:
    try:
        from importlib.metadata import version

        return version("recon")
    except Exception:  # noqa: BLE001 - metadata missing in odd installs; not worth failing
        return "unknown"


def _anny_version() -> str:
    try:
        from importlib.metadata import version

        return version("anny")
    except Exception:  # noqa: BLE001
        return "unknown"


def generate_scan(spec: ScanSpec, *, body_model: AnnyBody | None = None) -> Scan:
    """Generate the scan of ``spec`` (see the module docstring). Raises
    :class:`~recon.errors.InputError` for a bad spec (phenotype/pose out of range,
    unknown garments) and :class:`~recon.errors.ReconError` if the result fails the
    checks of :func:`mesh_report` (never returns a broken mesh)."""
    from recon.extract import extract

    if not isinstance(spec, ScanSpec):
        raise InputError(f"generate_scan: expected a ScanSpec, got {type(spec).__name__}")
    m3 = require("manifold3d", "synthetic scans (mesh booleans)")
    trimesh = require("trimesh", "synthetic scans")
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    t0 = time.perf_counter()
    body_model = body_model or AnnyBody()
    pose = spec.pose.resolve(body_model, spec.phenotype)
    posed = body_model.pose(spec.phenotype, pose)
    surf = BodySurface(posed)
    timings["body"] = time.perf_counter() - t0

    h = spec.voxel_size
    simplify_tol = h / SIMPLIFY_FRACTION
    colour_edge = max(COLOUR_EDGE, h)
    t0 = time.perf_counter()
    pieces = build_pieces(
        surf, spec.garments, spec.hair, seed=spec.seed, min_thickness=3.0 * h, inner=max(0.006, 3.0 * h)
    )
    timings["garment_setup"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    manifolds = []
    owners: dict[int, int] = {}  # manifold original id -> piece rank (0 = body)
    body_mesh = trimesh.Trimesh(posed.vertices, posed.faces, process=False)
    for part in body_mesh.split(only_watertight=False):
        man = _to_manifold(m3, part.vertices, part.faces, "the body mesh")
        owners[man.original_id()] = 0
        manifolds.append(man)
    piece_info = []
    for rank, piece in enumerate(pieces, start=1):
        size = float(piece.field.bounds.size.max())
        res = max(16, int(math.ceil(size / h)) + 1)
        tp = time.perf_counter()
        # blocks of ~8 cells (at most ~res/8): the fastest setting here; pieces are single
        # connected solids, so the adaptive limit (isolated parts under one block) does not bite
        try:
            ext = extract(piece.field, resolution=res, coarse_resolution=max(8, res // 8), progress=False)
        except FieldError as exc:
            raise ReconError(f"synthetic scan: garment piece {piece.name} has no surface ({exc})") from exc
        man = _to_manifold(m3, ext.mesh.vertices, ext.mesh.faces, f"piece {piece.name}")
        man = man.simplify(simplify_tol).as_original()
        owners[man.original_id()] = rank
        manifolds.append(man)
        piece_info.append(
            {
                "name": piece.name,
                "layer": piece.layer,
                "grid_resolution": res,
                "spacing_m": ext.stats.spacing_m,
                "bounds": piece.field.bounds.to_dict(),
                "evaluations": ext.stats.evaluations,
                "faces": int(len(ext.mesh.faces)),
                "faces_simplified": int(man.num_tri()),
                "seconds": time.perf_counter() - tp,
            }
        )
    timings["garment_extraction"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    union = m3.Manifold.batch_boolean(manifolds, m3.OpType.Add) if len(manifolds) > 1 else manifolds[0]
    parts = union.decompose()
    volumes = [p.volume() for p in parts]
    keep = int(np.argmax(volumes))
    out = parts[keep].refine_to_length(colour_edge)
    dropped = [float(v) for i, v in enumerate(volumes) if i != keep]
    mg = out.to_mesh()
    V = np.asarray(mg.vert_properties, dtype=np.float64)[:, :3]
    F = np.asarray(mg.tri_verts, dtype=np.int64)
    run_index = np.asarray(mg.run_index, dtype=np.int64) // 3  # run_index counts triangle corners
    run_ids = np.asarray(mg.run_original_id, dtype=np.int64)
    face_rank = np.zeros(len(F), dtype=np.int64)
    for i, oid in enumerate(run_ids):
        if int(oid) not in owners:
            raise ReconError(f"synthetic scan: union output refers to an unknown input ({oid})")
        face_rank[run_index[i] : run_index[i + 1]] = owners[int(oid)]
    timings["union"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    vrank = np.zeros(len(V), dtype=np.int64)
    np.maximum.at(vrank, F.ravel(), np.repeat(face_rank, 3))
    cl = surf.closest(V, everything=True)
    rest = surf.interp(surf.R, cl)
    rgb = np.zeros((len(V), 3))
    sel = vrank == 0
    if sel.any():
        sub = {k: v[sel] for k, v in cl.items()}
        rgb[sel] = body_colours(surf, sub, spec.skin_tone, spec.eye_colour, spec.seed)
    for rank, piece in enumerate(pieces, start=1):
        sel = vrank == rank
        if sel.any():
            rgb[sel] = piece_colours(piece, V[sel], rest[sel], spec.seed, rank)
    colours = np.empty((len(V), 4), dtype=np.uint8)
    colours[:, :3] = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
    colours[:, 3] = 255
    mesh = trimesh.Trimesh(vertices=V, faces=F, vertex_colors=colours, process=False)
    timings["colour"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    report = mesh_report(mesh)
    timings["checks"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    if not _is_good(report):
        raise ReconError(f"synthetic scan (seed {spec.seed}): the combined mesh failed its checks: {report}")
    report["dropped_components"] = len(dropped)
    report["dropped_volume_m3"] = float(sum(abs(v) for v in dropped))

    meta = {
        "format": FORMAT,
        "seed": spec.seed,
        "spec": spec.to_dict(),
        "phenotype": spec.phenotype.to_dict(),
        "pose": {"spec": spec.pose.to_dict(), "name": pose.name, "rotations": pose.to_dict()},
        "garments": [g.to_dict() for g in spec.garments],
        "hair": None if spec.hair is None else spec.hair.to_dict(),
        "skin_tone": list(spec.skin_tone),
        "resolution": {
            "voxel_size_m": h,
            "simplify_tolerance_m": simplify_tol,
            "colour_edge_m": colour_edge,
            "pieces": piece_info,
        },
        "body_model": {
            "name": body_model.name,
            "version": _anny_version(),
            "topology": body_model.topology,
            "frame": "world: metres, +Y up, facing +Z, lowest body vertex at y = 0",
            "height_m": posed.height,
            "joints": {n: [float(x) for x in j] for n, j in zip(posed.joint_names, posed.joints)},
        },
        "recon_version": _recon_version(),
        "mesh": report,
        "timings": timings,
    }
    return Scan(mesh=mesh, meta=meta, spec=spec, body=posed)


# --------------------------------------------------------------------------------------
# Random specs
# --------------------------------------------------------------------------------------


def _pick(rng: np.random.Generator, items: Sequence[Any], p: Sequence[float] | None = None) -> Any:
    if p is not None:
        p = np.asarray(p, float) / np.sum(p)
    return items[int(rng.choice(len(items), p=p))]


def _random_garment(rng: np.random.Generator, gtype: str, avoid: tuple[int, int, int] | None = None) -> Garment:
    colours = [c for c in GARMENT_COLOURS if c != avoid]
    colour = _pick(rng, colours)
    pattern = _pick(rng, PATTERNS, [0.5, 0.2, 0.15, 0.15])
    alt = _pick(rng, [c for c in GARMENT_COLOURS if c != colour])
    scale = float(rng.uniform(0.025, 0.08))
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    params: dict[str, float] = {}
    if gtype == "t-shirt":
        params = dict(sleeve=u(0.2, 0.8), hem=u(-0.2, 0.0), neckline=u(0.0, 0.08), fold_amplitude=u(0.001, 0.005))
    elif gtype == "long-sleeve":
        params = dict(sleeve=u(1.75, 1.95), hem=u(-0.2, 0.0), neckline=u(0.0, 0.06), fold_amplitude=u(0.001, 0.005))
    elif gtype == "leggings":
        params = dict(length=u(1.8, 2.0), waist=u(0.05, 0.2))
    elif gtype == "shorts":
        params = dict(length=u(0.3, 0.9), waist=u(0.05, 0.2), fold_amplitude=u(0.002, 0.006))
    elif gtype == "skirt":
        params = dict(length=u(0.5, 1.8), waist=u(0.08, 0.25), ease=u(0.01, 0.03), flare=u(0.0, 0.15),
                      flutes=float(rng.integers(0, 16)), flute_amplitude=u(0.0, 0.012))  # fmt: skip
    elif gtype == "dress":
        params = dict(sleeve=u(0.0, 0.6), length=u(0.8, 1.8), waist=u(0.15, 0.3), ease=u(0.01, 0.03),
                      flare=u(0.03, 0.2), flutes=float(rng.integers(4, 16)), flute_amplitude=u(0.0, 0.015),
                      neckline=u(0.02, 0.12))  # fmt: skip
    elif gtype == "wide-trousers":
        params = dict(flare=u(0.02, 0.1), ease=u(0.008, 0.025), length=u(1.97, 2.05), waist=u(0.05, 0.2))
    elif gtype == "jacket":
        params = dict(hem=u(0.1, 0.5), ease=u(0.02, 0.05), flare=u(0.0, 0.06), sleeve=u(1.8, 1.95),
                      thickness=u(0.006, 0.012), waist=u(0.2, 0.35))  # fmt: skip
    elif gtype == "shoes":
        params = dict(height=u(1.85, 1.97))
        pattern = "solid"
    return Garment(gtype, colour=colour, pattern=pattern, pattern_colour=alt, pattern_scale=scale, params=params)


def random_scan_spec(seed: int, *, voxel_size: float | None = None, tiny: bool = False) -> ScanSpec:
    """A random, plausible :class:`ScanSpec`, deterministic in ``seed``.

    Phenotype: any adult (gender, age 18-~75, muscle, weight, height, proportions
    mostly mid-range), ancestry from a Dirichlet draw; skin tone weighted by it. Pose:
    40% a preset (a-pose, t-pose, rest), 30% a frame of the walk cycle, 30% a random
    pose (scale 0.3-0.7). Outfit: a dress (15%) or a top (t-shirt, long-sleeve) and
    bottoms (leggings, shorts, skirt, wide trousers), a jacket over it (20%), shoes
    (70%); hair short, long, bun or none. ``tiny`` (or ``voxel_size``) sets the
    extraction voxel (default :data:`DEFAULT_VOXEL_SIZE`)."""
    if not is_int(seed) or seed < 0:
        raise InputError(f"seed: expected a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), 314159])
    anc = rng.dirichlet([1.0, 1.0, 1.0])
    gender = float(rng.uniform(0, 1))
    phenotype = Phenotype(
        gender=gender,
        age=float(rng.uniform(0.77, 0.84)),
        muscle=float(rng.uniform(0.2, 0.8)),
        weight=float(rng.uniform(0.2, 0.8)),
        height=float(rng.uniform(0.3, 0.7)),
        proportions=float(rng.uniform(0.3, 0.7)),
        cupsize=float(rng.uniform(0.3, 0.7)),
        firmness=float(rng.uniform(0.3, 0.7)),
        african=float(anc[0]),
        asian=float(anc[1]),
        caucasian=float(anc[2]),
    )
    # skin: darker tones with african ancestry, mid with asian, light with caucasian
    centre = anc[0] * 7.5 + anc[1] * 3.0 + anc[2] * 1.0
    w = np.exp(-0.5 * ((np.arange(len(SKIN_TONES)) - centre) / 1.3) ** 2)
    skin = _pick(rng, SKIN_TONES, w)
    r = rng.uniform()
    if r < 0.4:
        pose = PoseSpec("preset", name=_pick(rng, ["a-pose", "t-pose", "rest"], [0.5, 0.2, 0.3]))
    elif r < 0.7:
        pose = PoseSpec("walk", frame=int(rng.integers(0, 30)), frames=30, stride=float(rng.uniform(0.5, 1.2)))
    else:
        pose = PoseSpec("random", seed=int(rng.integers(0, 2**31 - 1)), scale=float(rng.uniform(0.3, 0.7)))
    garments: list[Garment] = []
    if rng.uniform() < 0.15:
        garments.append(_random_garment(rng, "dress"))
    else:
        top = _random_garment(rng, _pick(rng, ["t-shirt", "long-sleeve"]))
        bottom_type = _pick(rng, ["leggings", "shorts", "skirt", "wide-trousers"], [0.3, 0.2, 0.25, 0.25])
        garments += [top, _random_garment(rng, bottom_type, avoid=top.colour)]
    if rng.uniform() < 0.2:
        garments.append(_random_garment(rng, "jacket", avoid=garments[0].colour))
    if rng.uniform() < 0.7:
        garments.append(_random_garment(rng, "shoes"))
    style = _pick(rng, list(HAIR_STYLES) + [None], [0.4, 0.25 + 0.2 * gender, 0.1 + 0.1 * gender, 0.1])
    hair = None
    if style is not None:
        colour = _pick(rng, HAIR_COLOURS)
        hp: dict[str, float] = {"thickness": float(rng.uniform(0.006, 0.018))}
        if style == "long":
            hp.update(length=float(rng.uniform(0.12, 0.32)), volume=float(rng.uniform(0.0, 0.03)))
        hair = Hair(style, colour=colour, params=hp)
    eye = _pick(rng, [(80, 55, 35), (60, 90, 130), (70, 100, 60), (40, 30, 25)])
    if voxel_size is None:
        voxel_size = TINY_VOXEL_SIZE if tiny else DEFAULT_VOXEL_SIZE
    return ScanSpec(
        seed=int(seed), phenotype=phenotype, pose=pose, garments=tuple(garments), hair=hair,
        skin_tone=skin, eye_colour=eye, voxel_size=voxel_size,
    )  # fmt: skip


# --------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------


def save_scan(scan: Scan, folder: str | pathlib.Path, *, force: bool = False) -> pathlib.Path:
    """Write ``folder/scan.ply`` then ``folder/meta.json`` (both atomically, meta last,
    so a folder without ``meta.json`` is never a complete item). ``folder`` is created
    if missing (its parent must exist). An existing ``scan.ply`` or ``meta.json`` is
    refused with :class:`~recon.errors.OutputExistsError` unless ``force``; with
    ``force`` the old ``meta.json`` is removed first. Returns the folder."""
    from recon.io import write_json, write_mesh

    if not isinstance(scan, Scan):
        raise InputError(f"save_scan: expected a Scan, got {type(scan).__name__}")
    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"scan folder {folder} exists and is not a folder")
    if not folder.parent.is_dir():
        raise InputError(
            f"cannot write scan folder {folder}: its parent {folder.parent} does not exist "
            "(recon does not create parent folders; create it first)"
        )
    ply, meta = folder / _SCAN_FILE, folder / _META_FILE
    existing = [p.name for p in (ply, meta) if p.exists()]
    if existing and not force:
        raise OutputExistsError(
            f"scan folder {folder} already holds {', '.join(existing)}; pass --force (force=True) to overwrite"
        )
    folder.mkdir(exist_ok=True)
    if force and meta.exists():
        meta.unlink()  # the item is incomplete until the new meta.json lands
    write_mesh(scan.mesh, ply, force=force)
    write_json(scan.meta, meta, force=force)
    return folder


def load_scan(folder: str | pathlib.Path) -> Scan:
    """Read a scan written by :func:`save_scan`. A folder without ``meta.json`` is an
    incomplete item and raises :class:`~recon.errors.InputError`."""
    from recon.io import read_mesh

    folder = pathlib.Path(folder)
    meta_path, ply = folder / _META_FILE, folder / _SCAN_FILE
    if not folder.is_dir():
        raise InputError(f"scan folder {folder} does not exist or is not a folder")
    if not meta_path.is_file():
        raise InputError(f"scan folder {folder} has no {_META_FILE}: an incomplete or foreign item")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {meta_path}: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(f"{meta_path}: expected format {FORMAT!r}, found {meta.get('format') if isinstance(meta, dict) else meta!r}")
    if not ply.is_file():
        raise InputError(f"scan folder {folder} has {_META_FILE} but no {_SCAN_FILE}")
    mesh = read_mesh(ply)
    expected = meta.get("mesh", {}).get("vertices")
    if expected is not None and expected != len(mesh.vertices):
        raise InputError(f"{ply}: expected {expected} vertices (meta.json), found {len(mesh.vertices)}")
    return Scan(mesh=mesh, meta=meta, spec=ScanSpec.from_dict(meta["spec"]))
