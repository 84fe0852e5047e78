"""Tests of eval.scans / eval.garments: synthetic clothed-human scans.

Scans are generated at the coarse ``TINY_VOXEL_SIZE`` (about 0.5-1.5 s each) except
one at the default setting; each is generated once per module and shared. With
anny's disk cache warm the file takes well under two minutes on 2 cores."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from eval.garments import GARMENT_TYPES, HAIR_STYLES, BodySurface, Garment, Hair
from eval.scans import (
    DEFAULT_VOXEL_SIZE,
    TINY_VOXEL_SIZE,
    PoseSpec,
    Scan,
    ScanSpec,
    generate_scan,
    load_scan,
    mesh_report,
    random_scan_spec,
    save_scan,
)
from recon.body import AnnyBody
from recon.errors import InputError, OutputExistsError

SEEDS = (0, 1)


def _pose(seed: int) -> PoseSpec:
    # seed 0: A-pose; seed 1: a walk frame with the legs apart and the arms swinging
    return PoseSpec() if seed == 0 else PoseSpec("walk", frame=7)


_CACHE: dict = {}


def _scan(garments=(), hair=None, seed=0, voxel=TINY_VOXEL_SIZE, pose=None, **kw) -> Scan:
    key = (tuple(repr(g) for g in garments), repr(hair), seed, voxel, repr(pose), repr(sorted(kw.items())))
    if key not in _CACHE:
        spec = ScanSpec(
            seed=seed, garments=tuple(garments), hair=hair, voxel_size=voxel,
            pose=_pose(seed) if pose is None else pose, **kw,
        )  # fmt: skip
        _CACHE[key] = generate_scan(spec)
    return _CACHE[key]


@pytest.fixture(scope="module", autouse=True)
def _warm_model():
    AnnyBody().pose()  # builds (or loads) anny once for the module
    yield
    _CACHE.clear()


def _body_volume(scan: Scan) -> float:
    return float(trimesh.Trimesh(scan.body.vertices, scan.body.faces, process=False).volume)


def assert_good(scan: Scan) -> None:
    """One watertight, winding-consistent, manifold, outward mesh with RGBA colours."""
    mesh = scan.mesh
    assert isinstance(mesh, trimesh.Trimesh)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0
    rep = mesh_report(mesh)
    assert rep["watertight"] and rep["winding_consistent"] and rep["edge_manifold"], rep
    assert rep["vertex_manifold"], rep
    assert rep["components"] == 1, rep
    assert rep["unreferenced_vertices"] == 0, rep
    assert rep["volume_m3"] == pytest.approx(mesh.volume, rel=1e-6)
    colours = np.asarray(mesh.visual.vertex_colors)
    assert colours.dtype == np.uint8 and colours.shape == (len(mesh.vertices), 4)
    assert (colours[:, 3] == 255).all()
    assert len(np.unique(colours[:, :3], axis=0)) > 10
    assert scan.meta["mesh"]["faces"] == len(mesh.faces)


def _distance_to_body(scan: Scan, points: np.ndarray) -> np.ndarray:
    surf = BodySurface(scan.body)
    return surf.closest(points, everything=True)["dist"]


def _near(colours: np.ndarray, rgb, tol: float = 0.12) -> np.ndarray:
    """Colours within ``tol`` (relative, shading included) of ``rgb``."""
    c = colours[:, :3].astype(float)
    ref = np.asarray(rgb, float)
    return (np.abs(c - ref) <= tol * np.maximum(ref, 40.0)).all(1)


# ------------------------------------------------------------------------------ topology


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("garment", GARMENT_TYPES)
def test_every_garment_alone_is_watertight_manifold_and_adds_volume(garment, seed):
    scan = _scan([Garment(garment, colour=(200, 30, 30))], seed=seed)
    assert_good(scan)
    assert scan.mesh.volume > _body_volume(scan) + 1e-4  # the garment adds cloth
    colours = np.asarray(scan.mesh.visual.vertex_colors)
    assert _near(colours, (200, 30, 30)).mean() > 0.05  # the garment's colour shows
    assert scan.meta["garments"][0]["type"] == garment


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("style", HAIR_STYLES)
def test_every_hair_style_is_watertight_manifold(style, seed):
    scan = _scan(hair=Hair(style, colour=(140, 105, 70)), seed=seed)
    assert_good(scan)
    colours = np.asarray(scan.mesh.visual.vertex_colors)
    hair = _near(colours, (140, 105, 70), tol=0.2)
    assert hair.any()
    # hair sits on top of the head: above the eyes, or behind the head for long hair
    eye_y = float(scan.body.joint("eye.L")[1])
    assert np.median(scan.mesh.vertices[hair, 1]) > eye_y - (0.15 if style == "long" else 0.0)


@pytest.mark.parametrize("seed", (3, 4, 5))
def test_random_outfits_are_watertight_manifold(seed):
    spec = random_scan_spec(seed, tiny=True)
    scan = generate_scan(spec)
    assert_good(scan)
    assert len(spec.garments) >= 1
    assert scan.mesh.volume > _body_volume(scan)


def test_combined_outfit_layers_and_colours():
    outfit = [
        Garment("t-shirt", colour=(200, 170, 60), pattern="stripes", pattern_colour=(20, 40, 70)),
        Garment("skirt", colour=(150, 30, 40)),
        Garment("jacket", colour=(60, 110, 60)),
        Garment("shoes", colour=(30, 30, 35)),
    ]
    scan = _scan(outfit, hair=Hair("bun", colour=(200, 170, 110)), seed=1, skin_tone=(126, 84, 58))
    assert_good(scan)
    colours = np.asarray(scan.mesh.visual.vertex_colors)
    for rgb in [(150, 30, 40), (60, 110, 60), (30, 30, 35), (200, 170, 110), (126, 84, 58)]:
        assert _near(colours, rgb).mean() > 0.003, rgb
    # the jacket covers the t-shirt's body; its stripes survive only at the neck, if at all
    assert _near(colours, (60, 110, 60)).sum() > _near(colours, (200, 170, 60)).sum()


def test_body_detail_is_kept_exactly():
    """The body is unioned as the exact anny mesh: bare hands and the face keep their
    vertices (fingers and facial detail are not re-sampled). Inner mouth and eyelid
    surfaces hidden by the eyeballs or closed lips are filled, so only the face's
    front-facing skin away from the eyes is checked."""
    scan = _scan([Garment("t-shirt", colour=(200, 30, 30))], seed=0)
    body = scan.body
    names = body.joint_names
    w = np.asarray(body.skinning_weights)
    pick = lambda prefixes: w[:, [i for i, n in enumerate(names) if n.startswith(prefixes)]].sum(1) > 0.9  # noqa: E731
    normals = trimesh.Trimesh(body.vertices, body.faces, process=False).vertex_normals
    eyes = np.minimum(*(np.linalg.norm(body.vertices - body.joint(f"eye.{s}"), axis=1) for s in "LR"))
    hands = pick(("finger", "metacarpal"))
    face = pick(("head",)) & (body.vertices[:, 2] > body.joint("head")[2] + 0.05) & (normals[:, 2] > 0.5) & (eyes > 0.025)
    tree = cKDTree(scan.mesh.vertices)
    for sel, fraction in ((hands, 0.99), (face, 0.9)):
        assert sel.sum() > 500
        d, _ = tree.query(body.vertices[sel])
        assert (d < 1e-6).mean() > fraction


# ------------------------------------------------------------------------------ shapes


def _slab(scan: Scan, lo: float, hi: float) -> np.ndarray:
    v = scan.mesh.vertices
    return v[(v[:, 1] > lo) & (v[:, 1] < hi)]


def test_loose_garments_stand_off_the_body_tight_ones_do_not():
    tight = _scan([Garment("leggings", colour=(200, 30, 30))], seed=0)  # the scans of the test above
    skirt = _scan([Garment("skirt", colour=(200, 30, 30))], seed=0)
    wide = _scan([Garment("wide-trousers", colour=(200, 30, 30))], seed=0)
    jacket = _scan([Garment("jacket", colour=(200, 30, 30))], seed=0)
    surf = BodySurface(tight.body)
    # just above the skirt's hem (default length 1.1: below the knee)
    hem = surf.posed_leg_y(Garment("skirt").params["length"])
    d_tight = _distance_to_body(tight, _slab(tight, hem + 0.01, hem + 0.08))
    d_skirt = _distance_to_body(skirt, _slab(skirt, hem + 0.01, hem + 0.08))
    assert d_tight.max() < 0.02  # leggings follow the legs (offset + folds + voxel error)
    assert d_skirt.max() > 0.06  # the skirt spans the gap between the legs
    assert d_skirt.max() > 3 * d_tight.max()
    # wide trousers flare below the knee: just above the ankle they stand off
    ankle = float(tight.body.joint("foot.L")[1])
    d_tight = _distance_to_body(tight, _slab(tight, ankle + 0.03, ankle + 0.1))
    d_wide = _distance_to_body(wide, _slab(wide, ankle + 0.03, ankle + 0.1))
    assert d_tight.max() < 0.02
    assert d_wide.max() > 0.04
    # the jacket's hem stands off the hips
    jhem = surf.posed_leg_y(Garment("jacket").params["hem"])
    d_jacket = _distance_to_body(jacket, _slab(jacket, jhem + 0.01, jhem + 0.05))
    assert np.percentile(d_jacket, 90) > 0.02
    # and loose garments hold more volume than tight ones
    assert skirt.mesh.volume > tight.mesh.volume - 0.002  # leggings cover more skin, skirts hold air
    assert wide.mesh.volume > tight.mesh.volume


def test_garment_parameters_change_the_shape():
    short = _scan([Garment("t-shirt", colour=(200, 30, 30))], seed=0)  # default sleeve 0.45
    long_ = _scan([Garment("t-shirt", colour=(200, 30, 30), params={"sleeve": 1.9})], seed=0)
    assert long_.mesh.volume > short.mesh.volume
    knee = _scan([Garment("skirt", colour=(200, 30, 30))], seed=0)  # default length 1.1
    maxi = _scan([Garment("skirt", colour=(200, 30, 30), params={"length": 1.8})], seed=0)
    assert maxi.mesh.volume > knee.mesh.volume
    assert maxi.meta["garments"][0]["params"]["length"] == 1.8


# ------------------------------------------------------------------------------ determinism


def test_generation_is_deterministic_by_seed():
    a = generate_scan(random_scan_spec(7, tiny=True))
    b = generate_scan(random_scan_spec(7, tiny=True))
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.mesh.visual.vertex_colors, b.mesh.visual.vertex_colors)
    strip = lambda m: {k: v for k, v in m.items() if k not in ("timings", "resolution")}  # noqa: E731
    assert strip(a.meta) == strip(b.meta)
    c = generate_scan(random_scan_spec(8, tiny=True))
    assert len(c.mesh.vertices) != len(a.mesh.vertices) or not np.array_equal(c.mesh.vertices, a.mesh.vertices)
    assert random_scan_spec(7) == random_scan_spec(7)
    assert random_scan_spec(7).to_dict() != random_scan_spec(8).to_dict()


def test_the_seed_changes_folds_but_not_the_outfit():
    a = _scan([Garment("t-shirt", colour=(200, 30, 30))], seed=0)
    b = _scan([Garment("t-shirt", colour=(200, 30, 30))], seed=10, pose=PoseSpec())
    assert a.spec.pose == b.spec.pose
    assert not np.array_equal(a.mesh.vertices, b.mesh.vertices)  # other fold phases
    assert abs(a.mesh.volume - b.mesh.volume) < 0.002


def test_random_specs_cover_poses_and_garments():
    specs = [random_scan_spec(s) for s in range(40)]
    kinds = {s.pose.kind for s in specs}
    assert kinds == {"preset", "walk", "random"}
    types = {g.type for s in specs for g in s.garments}
    assert set(GARMENT_TYPES) <= types
    assert {s.hair.style for s in specs if s.hair is not None} == set(HAIR_STYLES)
    assert all(s.voxel_size == DEFAULT_VOXEL_SIZE for s in specs)
    assert random_scan_spec(3, tiny=True).voxel_size == TINY_VOXEL_SIZE
    for s in specs[:5]:
        assert ScanSpec.from_dict(json.loads(json.dumps(s.to_dict()))) == s


# ------------------------------------------------------------------------------ default setting


def test_default_setting_scan_is_watertight_manifold():
    scan = _scan(
        [Garment("t-shirt", pattern="checks"), Garment("leggings", colour=(30, 30, 35))],
        hair=Hair("short"),
        seed=2,
        voxel=DEFAULT_VOXEL_SIZE,
        pose=PoseSpec("walk", frame=12),
    )
    assert_good(scan)
    res = scan.meta["resolution"]
    assert res["voxel_size_m"] == DEFAULT_VOXEL_SIZE
    assert all(p["spacing_m"] <= DEFAULT_VOXEL_SIZE + 1e-9 for p in res["pieces"])
    assert scan.meta["mesh"]["euler"] == 2  # a sphere-like surface: no spurious handles


# ------------------------------------------------------------------------------ files


def test_save_load_round_trip(tmp_path):
    scan = _scan([Garment("t-shirt", pattern="dots"), Garment("shorts")], hair=Hair("long"), seed=1)
    folder = save_scan(scan, tmp_path / "scan_0")
    assert (folder / "scan.ply").is_file() and (folder / "meta.json").is_file()
    back = load_scan(folder)
    assert np.array_equal(np.asarray(back.mesh.vertices), np.asarray(scan.mesh.vertices, np.float32).astype(float))
    assert np.array_equal(back.mesh.faces, scan.mesh.faces)
    assert np.array_equal(back.mesh.visual.vertex_colors, scan.mesh.visual.vertex_colors)
    assert back.spec == scan.spec
    assert back.meta == json.loads(json.dumps(scan.meta))
    meta = json.loads((folder / "meta.json").read_text())
    for key in ("seed", "phenotype", "pose", "garments", "hair", "resolution", "body_model", "recon_version", "timings"):
        assert key in meta, key
    assert meta["body_model"]["name"] == "anny" and "version" in meta["body_model"]
    assert set(meta["pose"]) >= {"name", "rotations", "spec"}
    assert meta["phenotype"] == scan.spec.phenotype.to_dict()
    # regenerating from the saved spec gives the same mesh
    again = generate_scan(back.spec)
    assert np.array_equal(again.mesh.vertices, scan.mesh.vertices)


def test_save_refuses_to_overwrite_without_force(tmp_path):
    scan = _scan([Garment("shoes")], seed=0)
    folder = save_scan(scan, tmp_path / "s")
    with pytest.raises(OutputExistsError, match="force"):
        save_scan(scan, folder)
    save_scan(scan, folder, force=True)
    assert load_scan(folder).spec == scan.spec
    with pytest.raises(InputError, match="parent"):
        save_scan(scan, tmp_path / "missing" / "s")


def test_interrupted_save_never_looks_complete(tmp_path, monkeypatch):
    import recon.io

    scan = _scan([Garment("shoes")], seed=0)
    folder = save_scan(scan, tmp_path / "s")

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(recon.io, "write_json", boom)
    with pytest.raises(KeyboardInterrupt):
        save_scan(scan, folder, force=True)  # overwriting: the old meta.json goes first
    assert (folder / "scan.ply").is_file() and not (folder / "meta.json").exists()
    with pytest.raises(InputError, match="incomplete"):
        load_scan(folder)
    with pytest.raises(KeyboardInterrupt):
        save_scan(scan, tmp_path / "fresh")
    with pytest.raises(InputError, match="incomplete"):
        load_scan(tmp_path / "fresh")
    with pytest.raises(InputError, match="does not exist"):
        load_scan(tmp_path / "nowhere")


# ------------------------------------------------------------------------------ bad input


def test_unknown_garment_names_the_valid_ones():
    with pytest.raises(InputError, match="unknown garment 'cape'") as info:
        ScanSpec(garments=["t-shirt", "cape"])
    for name in GARMENT_TYPES:
        assert name in str(info.value)
    with pytest.raises(InputError, match="unknown garment"):
        Garment("cape")
    with pytest.raises(InputError, match="valid garments"):
        ScanSpec(garments="skirt")  # a single name, not a list


def test_bad_garment_parameters_are_rejected():
    with pytest.raises(InputError, match="valid parameters: .*length"):
        Garment("skirt", params={"lenght": 1.0})
    with pytest.raises(InputError, match="'length'.* must be in"):
        Garment("skirt", params={"length": 5.0})
    with pytest.raises(InputError, match="pattern"):
        Garment("skirt", pattern="paisley")
    with pytest.raises(InputError, match="RGB"):
        Garment("skirt", colour=(300, 0, 0))
    with pytest.raises(InputError, match="valid hair styles"):
        Hair("mohawk")
    with pytest.raises(InputError, match="voxel_size"):
        ScanSpec(voxel_size=0.5)


def test_bad_phenotype_and_pose_are_rejected_before_work():
    with pytest.raises(InputError, match="height"):
        ScanSpec(phenotype={"height": 1.5})
    with pytest.raises(InputError, match="age"):
        ScanSpec(phenotype={"age": 0.1})  # a child: adults only
    with pytest.raises(InputError, match="valid presets"):
        PoseSpec("preset", name="dab")
    with pytest.raises(InputError, match="frame"):
        PoseSpec("walk", frame=30, frames=30)
    with pytest.raises(InputError, match="valid kinds"):
        PoseSpec("dance")
    with pytest.raises(InputError, match="unknown bone"):
        generate_scan(ScanSpec(pose=PoseSpec("rotations", rotations={"tail": [0.0, 0.0, 0.1]})))
    with pytest.raises(InputError, match="ScanSpec"):
        generate_scan({"seed": 1})


# ------------------------------------------------------------------------------ the checker


def test_mesh_report_on_known_meshes():
    box = trimesh.creation.box()
    rep = mesh_report(box)
    assert rep["watertight"] and rep["winding_consistent"] and rep["vertex_manifold"]
    assert rep["euler"] == 2 and rep["components"] == 1 and rep["volume_m3"] == pytest.approx(1.0)
    # two tetrahedra touching at one vertex: watertight, but that vertex is not manifold
    a = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    v = np.vstack([a.vertices, -a.vertices[1:]])
    f = np.vstack([a.faces, np.where(a.faces == 0, 0, a.faces + 3)[:, ::-1]])
    pinched = trimesh.Trimesh(v, f, process=False)
    rep = mesh_report(pinched)
    assert rep["watertight"] and rep["winding_consistent"] and not rep["vertex_manifold"]
    # a missing face: not watertight; a flipped face: not winding-consistent
    assert not mesh_report(trimesh.Trimesh(box.vertices, box.faces[1:], process=False))["watertight"]
    flipped = box.faces.copy()
    flipped[0] = flipped[0, ::-1]
    rep = mesh_report(trimesh.Trimesh(box.vertices, flipped, process=False))
    assert rep["watertight"] and not rep["winding_consistent"]
