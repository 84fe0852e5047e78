"""Tests of recon.post: each test states a promise of the post-processing module."""

import dataclasses
import json
import typing

import numpy as np
import pytest
import trimesh

from recon import post
from recon.errors import InputError
from recon.post import PostConfig


# --------------------------------------------------------------------------- helpers


def icosphere(subdivisions: int = 3, radius: float = 1.0, center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return trimesh.Trimesh(m.vertices + np.asarray(center), m.faces, process=False)


def torus() -> trimesh.Trimesh:
    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=48, minor_sections=24)
    return trimesh.Trimesh(m.vertices, m.faces, process=False)


def with_colors(mesh: trimesh.Trimesh, seed: int = 0) -> trimesh.Trimesh:
    """Distinct RGBA per vertex (so each output colour can be traced to an input vertex)."""
    n = len(mesh.vertices)
    idx = np.arange(n)
    colors = np.stack([idx % 256, (idx // 256) % 256, (idx * 7 + seed) % 256, np.full(n, 255)], axis=1)
    return trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=colors.astype(np.uint8), process=False)


def concat(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    vs, fs, off = [], [], 0
    for m in meshes:
        vs.append(np.asarray(m.vertices))
        fs.append(np.asarray(m.faces) + off)
        off += len(m.vertices)
    return trimesh.Trimesh(np.vstack(vs), np.vstack(fs), process=False)


def n_components(mesh: trimesh.Trimesh) -> int:
    return post._face_components(np.asarray(mesh.faces), len(mesh.vertices))[0]


def closed(mesh: trimesh.Trimesh) -> bool:
    """trimesh's own check (edges shared by exactly two faces, consistent winding)."""
    fresh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    return bool(fresh.is_watertight)


def noisy_sphere(seed: int = 0, sigma: float = 0.03) -> trimesh.Trimesh:
    m = icosphere(4)
    rng = np.random.default_rng(seed)
    v = m.vertices * (1.0 + sigma * rng.standard_normal(len(m.vertices)))[:, None]
    return trimesh.Trimesh(v, m.faces, process=False)


def volume(mesh: trimesh.Trimesh) -> float:
    return float(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).volume)


# --------------------------------------------------------------------------- watertightness


STEPS = {
    "remove_duplicates": lambda m: post.remove_duplicates(m),
    "remove_small_components": lambda m: post.remove_small_components(m, min_faces=50, keep_largest=True),
    "close_holes": lambda m: post.close_holes(m, 30),
    "taubin": lambda m: post.smooth(m, "taubin", 10),
    "hc": lambda m: post.smooth(m, "hc", 5),
    "decimate": lambda m: post.decimate(m, max(4, len(m.faces) // 3)),
    "reorient": lambda m: post.reorient(m),
    "compute_normals": lambda m: post.compute_normals(m),
    "pipeline_default": lambda m: post.postprocess(m),
    "pipeline_all": lambda m: post.postprocess(
        m,
        PostConfig(
            min_component_faces=20,
            keep_largest=True,
            close_holes_max_edges=20,
            smooth="taubin",
            decimate_faces=max(4, len(m.faces) // 2),
        ),
    ),
}


@pytest.mark.parametrize("shape", ["icosphere", "torus"])
@pytest.mark.parametrize("step", sorted(STEPS))
def test_watertight_input_stays_watertight(shape, step):
    mesh = icosphere(3) if shape == "icosphere" else torus()
    assert closed(mesh)
    out, _ = STEPS[step](mesh)
    assert closed(out), f"{step} opened a watertight {shape}"
    assert volume(out) > 0
    # Genus is kept too (Euler characteristic: 2 for a sphere, 0 for a torus).
    euler = len(out.vertices) - len(trimesh.Trimesh(out.vertices, out.faces, process=False).edges_unique) + len(out.faces)
    assert euler == (2 if shape == "icosphere" else 0)


def test_steps_do_not_modify_their_input():
    mesh = with_colors(noisy_sphere())
    v, f, c = mesh.vertices.copy(), mesh.faces.copy(), mesh.visual.vertex_colors.copy()
    post.postprocess(mesh, PostConfig(smooth="hc", decimate_faces=1000, keep_largest=True, close_holes_max_edges=10))
    assert np.array_equal(mesh.vertices, v) and np.array_equal(mesh.faces, f)
    assert np.array_equal(mesh.visual.vertex_colors, c)


# --------------------------------------------------------------------------- dedup


def test_duplicate_and_degenerate_faces_removed_and_counted():
    sphere = icosphere(3)
    faces = np.asarray(sphere.faces)
    n = len(faces)
    injected = np.vstack(
        [
            faces,
            faces[:5],  # exact duplicates
            faces[5:8][:, ::-1],  # duplicates with the opposite winding
            [[0, 0, 1], [2, 3, 3]],  # degenerate: repeated index (zero area)
        ]
    )
    mesh = trimesh.Trimesh(sphere.vertices, injected, process=False)
    assert not closed(mesh)
    out, rep = post.remove_duplicates(mesh)
    assert len(out.faces) == n and closed(out)
    assert rep.details["duplicate_faces_removed"] == 8
    assert rep.details["degenerate_faces_removed"] == 2
    assert rep.faces_before == n + 10 and rep.faces_after == n
    assert rep.vertices_after == len(sphere.vertices)


def test_duplicate_vertices_merged_keeps_closed_and_colours():
    sphere = with_colors(icosphere(2))
    v = np.asarray(sphere.vertices)
    f = np.asarray(sphere.faces).copy()
    # Split vertex 0 in two coincident copies: faces around it use either copy,
    # so the surface is open until they are merged again.
    around = np.flatnonzero((f == 0).any(axis=1))[:2]
    v2 = np.vstack([v, v[:1]])
    f[around] = np.where(f[around] == 0, len(v), f[around])
    colors = np.vstack([sphere.visual.vertex_colors, sphere.visual.vertex_colors[:1]])
    mesh = trimesh.Trimesh(v2, f, vertex_colors=colors, process=False)
    assert not closed(mesh)
    out, rep = post.remove_duplicates(mesh)
    assert rep.details["duplicate_vertices_merged"] == 1
    assert len(out.vertices) == len(v) and closed(out)
    assert np.array_equal(out.visual.vertex_colors, sphere.visual.vertex_colors)


def test_dedup_is_noop_on_welded_mesh():
    mesh = with_colors(torus())
    out, rep = post.remove_duplicates(mesh)
    assert np.array_equal(out.vertices, mesh.vertices) and np.array_equal(out.faces, mesh.faces)
    assert np.array_equal(out.visual.vertex_colors, mesh.visual.vertex_colors)
    assert all(rep.details[k] == 0 for k in ("duplicate_vertices_merged", "degenerate_faces_removed", "duplicate_faces_removed"))


def test_dedup_never_opens_a_closed_surface():
    """Two closed boxes whose vertex sets are separate but touch along an edge (as float
    rounding can make distinct marching-cubes vertices coincide): merging the
    coincident vertices would give that edge four faces. The step keeps the closed
    surface as it was and says so."""
    a = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    b = trimesh.creation.box(bounds=[[1, 1, 0], [2, 2, 1]])
    mesh = trimesh.Trimesh(np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + len(a.vertices)]),
                           process=False)
    assert closed(mesh)
    merged = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    merged.merge_vertices()
    assert not closed(merged)  # what a blind merge makes of it
    out, rep = post.remove_duplicates(mesh)
    assert closed(out) and np.array_equal(out.faces, mesh.faces) and np.array_equal(out.vertices, mesh.vertices)
    assert rep.details["reverted"] and rep.details["duplicate_vertices_merged"] == 0
    assert any("would have opened the closed surface" in n for n in rep.notes)


# --------------------------------------------------------------------------- components


def body_with_specks() -> trimesh.Trimesh:
    """A big sphere (1280 faces) and three tiny spheres (80 faces each) far away."""
    specks = [icosphere(1, radius=0.05, center=(3.0 + i, 0.0, 0.0)) for i in range(3)]
    return concat(icosphere(3), *specks)


@pytest.mark.parametrize(
    "kwargs",
    [dict(min_faces=100), dict(min_area_fraction=0.01), dict(keep_largest=True)],
    ids=["by_face_count", "by_area_fraction", "keep_largest"],
)
def test_small_components_removed(kwargs):
    mesh = with_colors(body_with_specks())
    assert n_components(mesh) == 4
    out, rep = post.remove_small_components(mesh, **kwargs)
    assert n_components(out) == 1 and closed(out)
    assert len(out.faces) == 1280 and len(out.vertices) == 642
    assert rep.details["components_before"] == 4 and rep.details["components_removed"] == 3
    assert rep.details["faces_removed"] == 240
    # The kept sphere was first: its vertices and their colours are kept as they were.
    assert np.array_equal(out.vertices, mesh.vertices[:642])
    assert np.array_equal(out.visual.vertex_colors, mesh.visual.vertex_colors[:642])


def test_component_thresholds_are_respected():
    mesh = body_with_specks()
    out, rep = post.remove_small_components(mesh, min_faces=80)  # specks have exactly 80: kept
    assert n_components(out) == 4 and rep.details["components_removed"] == 0
    out, _ = post.remove_small_components(mesh, min_faces=81)
    assert n_components(out) == 1
    speck_fraction = icosphere(1, radius=0.05).area / mesh.area
    out, _ = post.remove_small_components(mesh, min_area_fraction=speck_fraction * 0.9)
    assert n_components(out) == 4
    out, _ = post.remove_small_components(mesh, min_area_fraction=speck_fraction * 1.1)
    assert n_components(out) == 1


def test_components_never_removes_everything():
    out, rep = post.remove_small_components(body_with_specks(), min_faces=10_000)
    assert n_components(out) == 1 and len(out.faces) == 1280
    assert any("largest was kept" in n for n in rep.notes)


def test_pipeline_removes_components():
    out, rep = post.postprocess(body_with_specks(), PostConfig(min_component_area_fraction=0.05))
    assert n_components(out) == 1
    assert rep.step("remove_small_components").details["components_removed"] == 3


# --------------------------------------------------------------------------- holes


def holed_sphere(patch_center: int = 0):
    """Icosphere with three separate single-face holes and one 6-edge hole (faces
    around a valence-6 vertex removed); the vertex in the patch is left unreferenced."""
    sphere = icosphere(3)
    f = np.asarray(sphere.faces)
    valence = np.bincount(f.ravel())
    v6 = int(np.flatnonzero(valence == 6)[patch_center])
    patch = np.flatnonzero((f == v6).any(axis=1))
    patch_verts = np.unique(f[patch])
    # Single faces far from the patch and from each other (no shared vertices).
    singles = []
    for i in range(len(f)):
        if np.isin(f[i], patch_verts).any() or any(np.isin(f[i], f[j]).any() for j in singles):
            continue
        singles.append(i)
        if len(singles) == 3:
            break
    keep = np.ones(len(f), dtype=bool)
    keep[patch] = False
    keep[singles] = False
    return trimesh.Trimesh(sphere.vertices, f[keep], process=False)


def test_close_holes_makes_watertight():
    mesh = with_colors(holed_sphere())
    assert not closed(mesh)
    out, rep = post.close_holes(mesh, max_edges=10)
    assert closed(out)
    assert rep.details["holes_before"] == 4 and rep.details["holes_after"] == 0
    assert rep.details["holes_closed"] == 4
    # 3 triangles + a hexagon filled with 4 triangles; no vertex added, colours kept.
    assert rep.details["faces_added"] == 3 + 4
    assert np.array_equal(out.vertices, mesh.vertices)
    assert np.array_equal(out.visual.vertex_colors, mesh.visual.vertex_colors)
    # Then the full pipeline orients the fills outward as well.
    out2, _ = post.postprocess(mesh, PostConfig(close_holes_max_edges=10))
    assert closed(out2) and volume(out2) > 0


def test_close_holes_leaves_larger_holes_open():
    out, rep = post.close_holes(holed_sphere(), max_edges=5)  # the 6-edge hole is too big
    assert rep.details["holes_before"] == 4 and rep.details["holes_after"] == 1
    assert not closed(out)
    assert any("left open" in n for n in rep.notes)


def test_close_holes_on_non_manifold_is_skipped_with_note():
    sphere = holed_sphere()
    f = np.asarray(sphere.faces)
    # A third face on an existing edge makes the mesh non-manifold.
    v = np.vstack([sphere.vertices, [[3.0, 3.0, 3.0]]])
    mesh = trimesh.Trimesh(v, np.vstack([f, [[f[0, 0], f[0, 1], len(v) - 1]]]), process=False)
    out, rep = post.close_holes(mesh, max_edges=10)
    assert out is mesh
    assert any("holes not closed" in n for n in rep.notes)


# --------------------------------------------------------------------------- smoothing


@pytest.mark.parametrize("method,iterations", [("taubin", 10), ("hc", 10)])
def test_smoothing_reduces_noise_and_keeps_volume(method, iterations):
    mesh = with_colors(noisy_sphere())
    out, rep = post.smooth(mesh, method, iterations)
    radius_std = lambda m: float(np.linalg.norm(m.vertices, axis=1).std())
    assert radius_std(out) < 0.5 * radius_std(mesh)
    rel = volume(out) / volume(mesh) - 1.0
    assert abs(rel) < 0.03
    assert rep.details["volume_rel_change"] == pytest.approx(rel, abs=1e-9)
    assert len(out.vertices) == len(mesh.vertices) and np.array_equal(out.faces, mesh.faces)
    assert np.array_equal(out.visual.vertex_colors, mesh.visual.vertex_colors)


def test_smoothing_beats_plain_laplacian_on_volume():
    # The reason for Taubin/HC: a plain Laplacian (MeshLab's) with as many passes
    # shrinks the sphere by several per cent, ours by far less than one.
    import pymeshlab

    mesh = noisy_sphere(seed=1)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
    ms.apply_coord_laplacian_smoothing(stepsmoothnum=10)
    plain = volume(trimesh.Trimesh(ms.current_mesh().vertex_matrix(), mesh.faces, process=False)) / volume(mesh) - 1
    assert plain < -0.04
    for method in ("taubin", "hc"):
        _, rep = post.smooth(mesh, method, 10)
        assert abs(rep.details["volume_rel_change"]) < 0.01, method


def test_hc_parameters_change_strength_and_isolated_vertices_stay():
    mesh = noisy_sphere(seed=2)
    v = np.vstack([mesh.vertices, [[5.0, 5.0, 5.0]]])  # an unreferenced vertex
    mesh = trimesh.Trimesh(v, mesh.faces, process=False)
    std = lambda m: float(np.linalg.norm(m.vertices[:-1], axis=1).std())
    strong, _ = post.smooth(mesh, "hc", 10, hc_alpha=0.0)
    weak, _ = post.smooth(mesh, "hc", 10, hc_alpha=0.5)
    assert std(strong) < std(weak) < std(mesh)
    assert np.array_equal(strong.vertices[-1], [5.0, 5.0, 5.0]) and np.isfinite(strong.vertices).all()


# --------------------------------------------------------------------------- decimation


@pytest.mark.parametrize("shape,target", [("icosphere", 400), ("torus", 1000)])
def test_decimation_reaches_target_and_stays_watertight(shape, target):
    mesh = with_colors(icosphere(3) if shape == "icosphere" else torus())
    out, rep = post.decimate(mesh, target)
    assert abs(len(out.faces) - target) <= 0.02 * target
    assert closed(out) and volume(out) > 0
    assert abs(rep.details["volume_rel_change"]) < 0.05
    # Colours: one per vertex, each one an input vertex's colour (not interpolated).
    colors = out.visual.vertex_colors
    assert colors.shape == (len(out.vertices), 4)
    input_colors = {tuple(c) for c in mesh.visual.vertex_colors}
    assert all(tuple(c) in input_colors for c in colors)


def test_aggressive_decimation_keeps_topology():
    # Without topology preservation MeshLab turns this torus into a non-manifold
    # lump at 30 faces; with it, genus and closedness survive.
    out, _ = post.decimate(torus(), 30)
    fresh = trimesh.Trimesh(out.vertices, out.faces, process=False)
    assert fresh.is_watertight and len(fresh.vertices) - len(fresh.edges_unique) + len(fresh.faces) == 0
    assert len(out.faces) <= 40


def test_decimation_target_at_or_above_face_count_is_noop():
    mesh = icosphere(2)
    out, rep = post.decimate(mesh, len(mesh.faces))
    assert out is mesh and any("nothing to do" in n for n in rep.notes)


# --------------------------------------------------------------------------- orientation


def test_reorient_all_flipped():
    sphere = icosphere(3)
    mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[:, ::-1], process=False)
    assert volume(mesh) < 0
    out, rep = post.reorient(mesh)
    assert volume(out) > 0 and closed(out)
    assert rep.details["faces_flipped"] == len(mesh.faces)
    assert rep.details["volume_after"] == pytest.approx(-rep.details["volume_before"])


def test_reorient_random_subset_flipped():
    sphere = icosphere(3)
    f = np.asarray(sphere.faces).copy()
    flip = np.random.default_rng(0).random(len(f)) < 0.4
    f[flip] = f[flip][:, ::-1]
    mesh = with_colors(trimesh.Trimesh(sphere.vertices, f, process=False))
    assert not mesh.is_winding_consistent
    out, rep = post.reorient(mesh)
    assert out.is_winding_consistent and closed(out)
    assert volume(out) == pytest.approx(sphere.volume)
    # Exactly the flipped faces were flipped back, as the report says.
    assert rep.details["faces_flipped"] == int(flip.sum())
    assert np.array_equal(np.sort(out.faces, axis=1), np.sort(f, axis=1))
    assert np.array_equal(out.visual.vertex_colors, mesh.visual.vertex_colors)


def test_reorient_keeps_cavity_inward_and_separate_bodies_outward():
    outer = icosphere(3, radius=1.0)
    inner = icosphere(2, radius=0.5)  # a cavity inside the outer sphere, wrongly outward
    apart = icosphere(2, radius=0.3, center=(3.0, 0.0, 0.0))
    apart = trimesh.Trimesh(apart.vertices, apart.faces[:, ::-1], process=False)  # inward
    outer_flipped = trimesh.Trimesh(outer.vertices, outer.faces[:, ::-1], process=False)
    mesh = concat(outer_flipped, inner, apart)
    out, rep = post.reorient(mesh)
    n_outer, n_inner = len(outer.faces), len(inner.faces)
    vols = [
        post._signed_volume(out.vertices, out.faces[s])
        for s in (slice(0, n_outer), slice(n_outer, n_outer + n_inner), slice(n_outer + n_inner, None))
    ]
    assert vols[0] > 0 and vols[1] < 0 and vols[2] > 0
    assert volume(out) == pytest.approx(outer.volume - inner.volume + abs(apart.volume))
    assert rep.details["components_flipped"] == 3


def test_reorient_falls_back_on_non_manifold():
    sphere = icosphere(2)
    f = np.asarray(sphere.faces)[:, ::-1]
    v = np.vstack([sphere.vertices, [[0.0, 0.0, 0.0]]])
    mesh = trimesh.Trimesh(v, np.vstack([f, [[f[0, 0], f[0, 1], len(v) - 1]]]), process=False)
    out, rep = post.reorient(mesh)
    assert rep.details["method"] == "trimesh.fix_winding"
    assert post._signed_volume(out.vertices, out.faces[:-1]) > 0


# --------------------------------------------------------------------------- pipeline, colours, normals


def test_default_pipeline_keeps_welded_mesh_and_colours():
    mesh = with_colors(torus())
    out, rep = post.postprocess(mesh)
    assert [s.name for s in rep.steps] == ["remove_duplicates", "reorient", "compute_normals"]
    assert np.array_equal(out.vertices, mesh.vertices) and np.array_equal(out.faces, mesh.faces)
    assert np.array_equal(out.visual.vertex_colors, mesh.visual.vertex_colors)
    # Vertex normals stored and pointing outward (away from the torus' core circle).
    assert "vertex_normals" in out._cache
    v = out.vertices
    core = np.c_[v[:, :2] / np.linalg.norm(v[:, :2], axis=1, keepdims=True), np.zeros(len(v))]
    assert (np.einsum("ij,ij->i", out.vertex_normals, v - core) > 0).all()


def test_full_pipeline_colours_survive():
    mesh = with_colors(concat(noisy_sphere(), icosphere(1, radius=0.05, center=(3.0, 0, 0))))
    cfg = PostConfig(keep_largest=True, close_holes_max_edges=10, smooth="hc", smooth_iterations=3, decimate_faces=2000)
    out, rep = post.postprocess(mesh, cfg)
    assert [s.name for s in rep.steps] == [
        "remove_duplicates", "remove_small_components", "close_holes", "smooth", "decimate", "reorient", "compute_normals",
    ]
    colors = out.visual.vertex_colors
    assert out.visual.kind == "vertex" and colors.shape == (len(out.vertices), 4)
    input_colors = {tuple(c) for c in mesh.visual.vertex_colors[: len(icosphere(4).vertices)]}
    assert all(tuple(c) in input_colors for c in colors)
    assert closed(out) and volume(out) > 0 and abs(len(out.faces) - 2000) <= 40


def test_report_is_json_and_summary_readable():
    out, rep = post.postprocess(body_with_specks(), PostConfig(keep_largest=True, smooth="taubin"))
    d = json.loads(json.dumps(rep.to_dict()))
    assert [s["name"] for s in d["steps"]] == [s.name for s in rep.steps]
    comp = d["steps"][1]
    assert comp["name"] == "remove_small_components" and comp["details"]["components_removed"] == 3
    assert comp["faces_before"] == 1520 and comp["faces_after"] == 1280
    assert d["config"]["keep_largest"] is True
    text = rep.summary()
    assert "removed 3 of 4 components" in text and "taubin" in text


def test_empty_mesh_returned_unchanged():
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
    out, rep = post.postprocess(empty, PostConfig(smooth="taubin", decimate_faces=10, keep_largest=True))
    assert out is empty and rep.steps == [] and "empty mesh" in rep.notes[0]
    for step in STEPS.values():
        out, _ = step(empty)
        assert len(out.faces) == 0


def test_textured_input_note():
    m = icosphere(1)
    m.visual = trimesh.visual.ColorVisuals(m, face_colors=[255, 0, 0, 255])
    _, rep = post.postprocess(m)
    assert any("face colours" in n for n in rep.notes)


# --------------------------------------------------------------------------- config and errors


def test_config_fields_have_help_and_simple_types():
    allowed = {bool, int, float, str, typing.Optional[int], typing.Optional[float]}
    hints = typing.get_type_hints(PostConfig)
    for f in dataclasses.fields(PostConfig):
        assert f.metadata.get("help"), f.name
        t = hints[f.name]
        assert t in allowed or (typing.get_origin(t) is typing.Literal and all(isinstance(a, str) for a in typing.get_args(t)))
    assert typing.get_args(hints["smooth"]) == ("none", "taubin", "hc")
    default = PostConfig()
    assert default.remove_duplicates and default.reorient and default.smooth == "none"
    assert default.min_component_faces is None and default.decimate_faces is None and not default.keep_largest


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(min_component_faces=-1), r"min_component_faces \(--min-component-faces\).*>= 1.*-1"),
        (dict(min_component_faces=2.5), r"min_component_faces.*integer"),
        (dict(min_component_area_fraction=0.0), r"min_component_area_fraction.*\(0, 1\)"),
        (dict(min_component_area_fraction=1.5), r"min_component_area_fraction.*\(0, 1\).*1\.5"),
        (dict(close_holes_max_edges=-3), r"close_holes_max_edges.*>= 3"),
        (dict(close_holes_max_edges=2), r"close_holes_max_edges.*>= 3"),
        (dict(smooth="laplace"), r"smooth.*none, taubin, hc.*'laplace'"),
        (dict(smooth_iterations=0), r"smooth_iterations.*>= 1"),
        (dict(smooth_iterations=-5), r"smooth_iterations.*>= 1"),
        (dict(taubin_lambda=1.5), r"taubin_lambda.*\(0, 1\)"),
        (dict(taubin_mu=0.2), r"taubin_mu.*\(-1, 0\)"),
        (dict(taubin_lambda=0.6, taubin_mu=-0.5), r"taubin_mu.*-taubin_lambda"),
        (dict(decimate_faces=3), r"decimate_faces.*>= 4.*3"),
        (dict(decimate_faces=-100), r"decimate_faces.*>= 4"),
        (dict(keep_largest="yes"), r"keep_largest.*True or False"),
        (dict(reorient=1), r"reorient.*True or False"),
        (dict(hc_alpha=1.0), r"hc_alpha.*\[0, 1\)"),
        (dict(hc_beta=0.0), r"hc_beta.*\(0, 1\]"),
    ],
)
def test_bad_config_raises_input_error(kwargs, match):
    with pytest.raises(InputError, match=match):
        PostConfig(**kwargs)


def test_config_revalidated_by_postprocess():
    cfg = PostConfig()
    cfg.decimate_faces = 2  # changed after construction
    with pytest.raises(InputError, match="decimate_faces"):
        post.postprocess(icosphere(1), cfg)


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda m: post.remove_small_components(m, min_faces=0), "min_component_faces"),
        (lambda m: post.remove_small_components(m, min_area_fraction=-0.1), "min_component_area_fraction"),
        (lambda m: post.close_holes(m, 0), "close_holes_max_edges"),
        (lambda m: post.smooth(m, "gaussian"), "smooth"),
        (lambda m: post.smooth(m, "taubin", iterations=-1), "smooth_iterations"),
        (lambda m: post.decimate(m, 0), "decimate_faces"),
        (lambda m: post.postprocess(m, {"smooth": "hc"}), "config must be a PostConfig"),
    ],
)
def test_bad_step_parameters_raise_input_error(call, match):
    with pytest.raises(InputError, match=match):
        call(icosphere(1))


def test_bad_mesh_raises_input_error():
    m = icosphere(1)
    v = m.vertices.copy()
    v[3] = np.nan
    with pytest.raises(InputError, match="finite"):
        post.postprocess(trimesh.Trimesh(v, m.faces, process=False))
    with pytest.raises(InputError, match="index vertices"):
        post.reorient(trimesh.Trimesh(m.vertices[:10], m.faces, process=False))
    with pytest.raises(InputError, match="trimesh.Trimesh"):
        post.smooth(np.zeros((3, 3)), "taubin")
