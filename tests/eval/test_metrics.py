"""Tests of eval.metrics: analytic cases, reference implementations, bad input, IO."""

from __future__ import annotations

import argparse
import csv
import json
import math

import numpy as np
import pytest
import trimesh

from eval import metrics
from eval.heatmap import heatmap_colours
from eval.metrics import EvalConfig, evaluate_files, evaluate_folders, evaluate_meshes
from recon import io
from recon.errors import InputError

FAST = dict(iou=False, normal=False)


def _mesh(m: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(m.vertices, np.float64), np.asarray(m.faces), process=False)


def _sphere(radius: float, subdivisions: int = 4, center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return trimesh.Trimesh(m.vertices + np.asarray(center), m.faces, process=False)


def _ellipsoid(subdivisions: int = 3) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return trimesh.Trimesh(m.vertices * [0.3, 0.9, 0.15] + [0.0, 0.9, 0.0], m.faces, process=False)


def _bumpy(seed: int = 0, amplitude: float = 0.01) -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    """A GT sphere and a prediction whose vertices are displaced radially by noise."""
    gt = _sphere(0.5, 3, (0.1, 1.0, -0.2))
    rng = np.random.default_rng(seed)
    c = np.array([0.1, 1.0, -0.2])
    r = gt.vertices - c
    pred = trimesh.Trimesh(c + r * (1 + amplitude * rng.standard_normal((len(r), 1)) / 0.5), gt.faces, process=False)
    return pred, gt


def _rotate_y(m: trimesh.Trimesh, deg: float, about=None) -> trimesh.Trimesh:
    a = math.radians(deg)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    c = m.vertices.mean(0) if about is None else np.asarray(about)
    return trimesh.Trimesh((m.vertices - c) @ R.T + c, m.faces, process=False)


# --------------------------------------------------------------------------------------
# Analytic reference cases
# --------------------------------------------------------------------------------------


def test_concentric_spheres_distances_and_iou():
    gt, pred = _sphere(1.0, 5), _sphere(0.97, 5)
    r = evaluate_meshes(pred, gt, EvalConfig(normal=False))
    # radius gap 3 cm; icosphere facets deviate from the sphere by < 0.02 cm at this subdivision
    assert r.p2s_cm == pytest.approx(3.0, abs=0.03)
    assert r.p2s_gt_to_pred_cm == pytest.approx(3.0, abs=0.03)
    assert r.chamfer_cm == pytest.approx(0.5 * (r.p2s_cm + r.p2s_gt_to_pred_cm))
    assert r.fscore[2.0] == 0.0 and r.fscore[0.5] == 0.0
    # pred inside gt: IoU = volume ratio of the two meshes (exact polyhedral volumes)
    assert r.iou == pytest.approx(pred.volume / gt.volume, abs=0.006)
    assert r.samples["volume_gt_m3"] == pytest.approx(gt.volume, rel=0.01)


def test_mesh_against_itself_is_all_zero():
    gt = _ellipsoid()
    r = evaluate_meshes(gt, gt.copy(), EvalConfig(normal_resolution=128))
    assert r.chamfer_cm < 1e-5 and r.p2s_cm < 1e-5 and r.p2s_gt_to_pred_cm < 1e-5
    assert all(v == 1.0 for v in r.fscore.values())
    assert r.iou == 1.0
    assert r.normal == 0.0 and r.normal_angle_deg == 0.0 and r.silhouette_iou == 1.0
    assert not r.aligned and not r.empty_prediction and r.warnings == []


def test_plate_translated_along_its_normal():
    # a flat, finely triangulated open square in the plane z = 0
    n = 20
    xs, ys = np.meshgrid(np.linspace(-0.5, 0.5, n + 1), np.linspace(-0.5, 0.5, n + 1))
    V = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    gt = trimesh.Trimesh(V, F, process=False)
    pred = trimesh.Trimesh(V + [0, 0, 0.007], F, process=False)
    r = evaluate_meshes(pred, gt, EvalConfig(**FAST))
    assert r.p2s_cm == pytest.approx(0.7, abs=1e-4)
    assert r.p2s_gt_to_pred_cm == pytest.approx(0.7, abs=1e-4)
    assert r.fscore[0.5] == 0.0 and r.fscore[1.0] == 1.0 and r.fscore[2.0] == 1.0


def test_open3d_matches_libigl_within_a_micrometre():
    gt = _mesh(trimesh.creation.torus(major_radius=0.4, minor_radius=0.12, major_sections=48, minor_sections=24))
    gt.vertices += [3.0, 1.0, -2.0]  # away from the origin: float32 must not hurt
    rng = np.random.default_rng(1)
    on, _ = metrics.sample_surface(gt, 5000, seed=3)
    pts = np.concatenate(
        [on, on + rng.normal(0, 0.02, on.shape), gt.vertices.mean(0) + rng.uniform(-1, 1, (5000, 3))]
    )
    fast = metrics.point_to_surface_distance(pts, gt, backend="open3d")
    ref = metrics.point_to_surface_distance(pts, gt, backend="igl")
    assert np.abs(fast - ref).max() < 1e-6


def _slow_closest_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """PIFuHD-style slow reference: the algorithm of ``trimesh.proximity.closest_point``
    (which needs the optional ``rtree`` package): candidate triangles within the
    nearest-vertex distance, trimesh's exact point-triangle closest point, minimum.
    Unlike trimesh, no tie rule (trimesh treats squared distances within 1e-8 m² as
    ties and may then return a farther triangle, by up to 0.1 mm)."""
    from scipy.spatial import cKDTree

    tri = np.asarray(mesh.triangles)
    centroid = tri.mean(1)
    reach = np.linalg.norm(tri - centroid[:, None], axis=2).max()
    bound, _ = cKDTree(mesh.vertices).query(points)  # >= the surface distance
    candidates = cKDTree(centroid).query_ball_point(points, bound + reach + 1e-9)
    counts = np.array([len(c) for c in candidates])
    pair_point = np.repeat(np.arange(len(points)), counts)
    pair_tri = np.concatenate([np.asarray(c, np.int64) for c in candidates])
    closest = trimesh.triangles.closest_point(tri[pair_tri], points[pair_point])
    dist = np.linalg.norm(closest - points[pair_point], axis=1)
    return np.minimum.reduceat(dist, np.concatenate([[0], np.cumsum(counts)[:-1]]))


def test_slow_pifuhd_style_reference_matches_on_identical_samples():
    """PIFuHD's evaluator: closest point on the other surface per sample, mean, x100."""
    pred, gt = _bumpy()
    cfg = EvalConfig(samples=10_000, seed=7, **FAST)
    r = evaluate_meshes(pred, gt, cfg)
    # the evaluator's samples: streams 1 (prediction) and 2 (GT) of the seed
    p_pts, _ = metrics.sample_surface(pred, cfg.samples, seed=7, stream=1)
    g_pts, _ = metrics.sample_surface(gt, cfg.samples, seed=7, stream=2)
    d_pg = _slow_closest_distance(gt, p_pts)
    d_gp = _slow_closest_distance(pred, g_pts)
    assert r.p2s_cm == pytest.approx(100 * d_pg.mean(), abs=1e-4)
    assert r.p2s_gt_to_pred_cm == pytest.approx(100 * d_gp.mean(), abs=1e-4)
    assert r.chamfer_cm == pytest.approx(50 * (d_pg.mean() + d_gp.mean()), abs=1e-4)
    for t in cfg.fscore_cm:
        p, rc = np.mean(d_pg < t / 100), np.mean(d_gp < t / 100)
        assert r.fscore[t] == pytest.approx(2 * p * rc / (p + rc) if p + rc else 0.0, abs=2e-4)


def test_sampling_is_area_weighted_and_seeded():
    m = _mesh(trimesh.creation.box(extents=(1.0, 0.2, 0.1)))
    a, fa = metrics.sample_surface(m, 200_000, seed=5)
    b, _ = metrics.sample_surface(m, 200_000, seed=5)
    np.testing.assert_array_equal(a, b)
    share = np.bincount(fa, minlength=len(m.faces)) / len(fa)
    np.testing.assert_allclose(share, m.area_faces / m.area, atol=3e-3)
    # points lie on their faces
    assert metrics.point_to_surface_distance(a[:2000], m, backend="igl").max() < 1e-12


def test_normal_metric_zero_for_identical_and_monotone_in_rotation():
    gt = _ellipsoid()
    cfg = EvalConfig(samples=10_000, iou=False, normal_resolution=128)
    values = [evaluate_meshes(_rotate_y(gt, deg), gt, cfg) for deg in (0, 5, 10, 20, 40, 80)]
    normals = [v.normal for v in values]
    angles = [v.normal_angle_deg for v in values]
    assert normals[0] == pytest.approx(0.0, abs=1e-9) and angles[0] == pytest.approx(0.0, abs=1e-6)
    assert all(b > a for a, b in zip(normals, normals[1:])), normals
    assert all(b > a for a, b in zip(angles, angles[1:])), angles
    assert values[-1].silhouette_iou < values[1].silhouette_iou < 1.0
    assert len(values[1].normal_views) == 4


def test_normal_metric_definition_on_a_hand_checked_case():
    """A prediction that covers nothing: each GT pixel costs ||n_gt - (1,1,1)||^2."""
    gt = _ellipsoid()
    cfg = EvalConfig(normal_resolution=64, normal_views=(0.0,))
    out = metrics.normal_metrics((np.zeros((0, 3)), np.zeros((0, 3), int)), gt, cfg)
    from recon.camera import OrthographicCamera
    from recon.render import render

    cam = OrthographicCamera.turntable((gt.bounds[0] + gt.bounds[1]) / 2, 1.1 * gt.extents.max(), 0.0, 64)
    maps = render(gt, cam, passes=("mask", "normal"))  # the renderer's own area-weighted normals
    n = maps["normal"][maps["mask"]] * [1, -1, -1]
    expected = np.square(n - 1.0).sum(1).sum() / maps["mask"].size
    assert out["normal"] == pytest.approx(expected, rel=1e-3)
    assert out["silhouette_iou"] == 0.0 and out["normal_angle_deg"] == 180.0


# --------------------------------------------------------------------------------------
# Alignment
# --------------------------------------------------------------------------------------


def test_icp_alignment_is_optional_and_labelled():
    gt = _ellipsoid(4)
    moved = _rotate_y(gt, 4.0)
    moved.vertices += [0.03, -0.02, 0.01]
    plain = evaluate_meshes(moved, gt, EvalConfig(samples=20_000, **FAST))
    assert plain.chamfer_cm > 1.0 and not plain.aligned
    r = evaluate_meshes(moved, gt, EvalConfig(samples=20_000, align="icp", **FAST))
    assert r.aligned and r.alignment["method"] == "icp"
    assert r.chamfer_cm < 0.05
    assert r.alignment["scale"] == pytest.approx(1.0, abs=1e-9)
    assert r.alignment["rotation_deg"] == pytest.approx(4.0, abs=0.2)
    scaled = trimesh.Trimesh(moved.vertices * 1.15, moved.faces, process=False)
    rs = evaluate_meshes(scaled, gt, EvalConfig(samples=20_000, align="icp_scale", **FAST))
    assert rs.chamfer_cm < 0.05 and rs.alignment["scale"] == pytest.approx(1 / 1.15, rel=2e-3)
    assert rs.to_dict()["aligned"] is True


# --------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------


def test_empty_prediction_gets_worst_case_values(tmp_path):
    gt = _ellipsoid()
    with pytest.warns(UserWarning, match="empty prediction"):
        r = evaluate_meshes((np.zeros((0, 3)), np.zeros((0, 3), int)), gt, EvalConfig(normal_resolution=64))
    diag_cm = 100 * np.linalg.norm(gt.extents)
    assert r.empty_prediction
    assert r.p2s_cm == r.p2s_gt_to_pred_cm == r.chamfer_cm == pytest.approx(diag_cm)
    assert all(v == 0.0 for v in r.fscore.values()) and r.iou == 0.0
    assert r.silhouette_iou == 0.0 and r.normal_angle_deg == 180.0 and r.normal > 0
    io.write_json(r.to_dict(), tmp_path / "r.json")  # finite, valid JSON
    # files that hold no triangles are empty predictions too; corrupt ones are errors
    io.write_mesh(gt, tmp_path / "gt.ply")
    (tmp_path / "zero.ply").write_bytes(b"")
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\n")
    for name in ("zero.ply", "points.obj"):
        with pytest.warns(UserWarning, match="empty prediction"):
            rf = evaluate_files(tmp_path / name, tmp_path / "gt.ply", EvalConfig(**FAST))
        assert rf.empty_prediction and rf.p2s_cm == pytest.approx(diag_cm, rel=1e-6)
    # only degenerate faces: empty as well
    with pytest.warns(UserWarning, match="empty prediction"), pytest.warns(UserWarning, match="degenerate"):
        r2 = evaluate_meshes((np.zeros((3, 3)), np.array([[0, 1, 2]])), gt, EvalConfig(**FAST))
    assert r2.empty_prediction


def test_nan_vertices_and_non_triangles_are_rejected():
    gt = _ellipsoid()
    bad = gt.vertices.copy()
    bad[5] = np.nan
    with pytest.raises(InputError, match="NaN/inf in 1 of"):
        evaluate_meshes((bad, gt.faces), gt)
    with pytest.raises(InputError, match="GT mesh.*NaN/inf"):
        evaluate_meshes(gt, (bad, gt.faces))
    quads = np.array([[0, 1, 2, 3]])
    with pytest.raises(InputError, match="expected triangles"):
        evaluate_meshes((gt.vertices, quads), gt)
    with pytest.raises(InputError, match="face indices"):
        evaluate_meshes((gt.vertices, gt.faces + len(gt.vertices)), gt)
    with pytest.raises(InputError, match="GT mesh"):
        evaluate_meshes(gt, (np.zeros((0, 3)), np.zeros((0, 3), int)))


def test_degenerate_faces_are_dropped_with_a_warning():
    pred, gt = _bumpy()
    extra = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])  # collinear
    n = len(pred.vertices)
    faces = np.concatenate([pred.faces, [[0, 0, 1], [n, n + 1, n + 2]]])
    dirty = (np.concatenate([pred.vertices, extra]), faces)
    cfg = EvalConfig(**FAST)
    clean = evaluate_meshes(pred, gt, cfg)
    with pytest.warns(UserWarning, match="dropped 2 of .* degenerate faces"):
        r = evaluate_meshes(dirty, gt, cfg)
    assert r.chamfer_cm == pytest.approx(clean.chamfer_cm, abs=1e-12)
    assert r.fscore == clean.fscore
    assert any("degenerate" in w for w in r.warnings)


def test_unreadable_and_missing_files(tmp_path):
    gt = _ellipsoid()
    io.write_mesh(gt, tmp_path / "gt.ply")
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\n" + b"\x01" * 7)
    (tmp_path / "bad.obj").write_bytes(b"\x00\x01garbage")
    for name in ("bad.ply", "bad.obj", "missing.ply"):
        with pytest.raises(InputError):
            evaluate_files(tmp_path / name, tmp_path / "gt.ply")
    with pytest.raises(InputError):
        evaluate_files(tmp_path / "gt.ply", tmp_path / "bad.ply")


def test_units_mistake_is_refused_and_units_option_fixes_it():
    pred, gt = _bumpy()
    in_cm = trimesh.Trimesh(pred.vertices * 100, pred.faces, process=False)
    with pytest.raises(InputError, match=r"differ by 10\dx.*--units cm"):
        evaluate_meshes(in_cm, gt, EvalConfig(**FAST))
    in_mm = trimesh.Trimesh(gt.vertices * 1000, gt.faces, process=False)
    with pytest.raises(InputError, match="--gt-units mm"):
        evaluate_meshes(pred, in_mm, EvalConfig(**FAST))
    ref = evaluate_meshes(pred, gt, EvalConfig(**FAST))
    fixed = evaluate_meshes(in_cm, gt, EvalConfig(units="cm", **FAST))
    assert fixed.chamfer_cm == pytest.approx(ref.chamfer_cm, rel=1e-9)
    assert fixed.units == {"prediction": "cm", "gt": "m"}


def test_config_is_validated_and_cli_ready():
    with pytest.raises(InputError, match="samples"):
        EvalConfig(samples=9_999)
    with pytest.raises(InputError, match="fscore_cm"):
        EvalConfig(fscore_cm=(0.0,))
    with pytest.raises(InputError, match="align"):
        EvalConfig(align="procrustes")
    import dataclasses

    from recon.cliargs import add_dataclass_arguments, dataclass_from_args

    assert all(f.metadata.get("help") for f in dataclasses.fields(EvalConfig))
    parser = argparse.ArgumentParser()
    add_dataclass_arguments(parser, EvalConfig)
    ns = parser.parse_args(["--samples", "20000", "--fscore-cm", "1", "3", "--align", "icp", "--units", "mm", "--no-iou"])
    cfg = dataclass_from_args(EvalConfig, ns)
    assert cfg.samples == 20_000 and cfg.fscore_cm == (1.0, 3.0) and cfg.align == "icp" and cfg.units == "mm"
    assert cfg.iou is False and cfg.normal is True


# --------------------------------------------------------------------------------------
# Outputs: JSON, heatmaps, batch tables
# --------------------------------------------------------------------------------------


REQUIRED_KEYS = (
    "chamfer_cm", "p2s_cm", "p2s_gt_to_pred_cm", "normal", "normal_angle_deg", "silhouette_iou",
    "fscore_0.5cm", "fscore_1cm", "fscore_2cm", "iou", "samples", "definition_version",
)


def test_files_json_and_heatmaps(tmp_path):
    pred, gt = _bumpy(amplitude=0.005)
    io.write_mesh(pred, tmp_path / "pred.obj")
    io.write_mesh(gt, tmp_path / "gt.glb")
    cfg = EvalConfig(samples=10_000, iou_uniform=20_000, iou_near=20_000, normal_resolution=96)
    out = [tmp_path / "heat.ply", tmp_path / "heat.glb", tmp_path / "heat.png"]
    r = evaluate_files(tmp_path / "pred.obj", tmp_path / "gt.glb", cfg, json_path=tmp_path / "m.json", heatmap=out)
    record = json.loads((tmp_path / "m.json").read_text())
    for key in REQUIRED_KEYS:
        assert key in record, key
    assert record["definition_version"] == metrics.DEFINITION_VERSION
    assert record["chamfer_cm"] == pytest.approx(r.chamfer_cm)
    assert 0 < record["iou"] <= 1 and record["samples"]["surface_pred"] == 10_000
    heat = io.read_mesh(tmp_path / "heat.ply")
    assert len(heat.vertices) == len(pred.vertices)
    expected = heatmap_colours(r.vertex_distances_m, cfg.heatmap_max_cm)
    np.testing.assert_array_equal(heat.visual.vertex_colors, expected)
    assert r.vertex_distances_m.max() > 0
    assert (tmp_path / "heat.glb").stat().st_size > 0
    png = (tmp_path / "heat.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    # outputs are never clobbered silently, and are checked before any work
    with pytest.raises(io.OutputExistsError):
        evaluate_files(tmp_path / "pred.obj", tmp_path / "gt.glb", cfg, json_path=tmp_path / "m.json")
    with pytest.raises(InputError, match="extension"):
        evaluate_files(tmp_path / "pred.obj", tmp_path / "gt.glb", cfg, heatmap=tmp_path / "heat.jpg")


def test_folder_batch_tables(tmp_path):
    pdir, gdir, odir = tmp_path / "pred", tmp_path / "gt", tmp_path / "out"
    for d in (pdir, gdir, odir):
        d.mkdir()
    for k, stem in enumerate(("a", "b")):
        pred, gt = _bumpy(seed=k)
        io.write_mesh(pred, pdir / f"{stem}.ply")
        io.write_mesh(gt, gdir / f"{stem}.obj")
    io.write_mesh(gt, gdir / "only_gt.ply")
    io.write_mesh(gt, pdir / "only_pred.ply")
    (pdir / "broken.ply").write_bytes(b"not a ply")
    io.write_mesh(gt, gdir / "broken.ply")
    cfg = EvalConfig(samples=10_000, **FAST)
    with pytest.warns(UserWarning, match="no prediction"):
        rows = evaluate_folders(pdir, gdir, cfg, output_dir=odir, progress=False)
    names = [r["name"] for r in rows]
    assert names == ["a", "b", "broken", "mean"]
    assert rows[2]["status"].startswith("error") and rows[2]["chamfer_cm"] is None
    assert rows[-1]["chamfer_cm"] == pytest.approx(np.mean([rows[0]["chamfer_cm"], rows[1]["chamfer_cm"]]))
    assert "2 of 3" in rows[-1]["status"]
    md = (odir / "metrics.md").read_text()
    assert "| a |" in md and metrics.DEFINITION_VERSION in md and "only_pred" in md
    table = list(csv.DictReader((odir / "metrics.csv").open()))
    assert [r["name"] for r in table] == names
    assert float(table[0]["p2s_cm"]) == pytest.approx(rows[0]["p2s_cm"])
    record = json.loads((odir / "metrics.json").read_text())
    assert record["unmatched"] == {"prediction_only": ["only_pred"], "gt_only": ["only_gt"]}
    assert set(record["results"]) == {"a", "b"}
    with pytest.raises(io.OutputExistsError):
        evaluate_folders(pdir, gdir, cfg, output_dir=odir, progress=False)
    with pytest.raises(InputError, match="matches"):
        evaluate_folders(pdir, odir, cfg, progress=False)


def test_nothing_visible_is_nan_never_a_perfect_score():
    """A flat plate seen edge-on by every (horizontal) normal view covers no pixel: the
    image metrics have no pixels to compare and must say so, not score IoU 1 / error 0."""
    import warnings

    plate = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], [[0, 1, 2], [0, 2, 3]], process=False)
    with pytest.warns(UserWarning, match="neither mesh covers a pixel"):
        m = metrics.normal_metrics(plate, plate)
    assert np.isnan(m["silhouette_iou"]) and np.isnan(m["normal"]) and np.isnan(m["normal_angle_deg"])
    assert all(np.isnan(v["silhouette_iou"]) and np.isnan(v["normal"]) for v in m["views"])
    # views that see nothing are left out of the mean, not counted as perfect: a wall
    # facing +Z is edge-on to the views from +-X
    wall = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    tilted = wall.copy()
    tilted.apply_transform(trimesh.transformations.rotation_matrix(0.3, [1, 0, 0], [0.5, 0.5, 0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = metrics.normal_metrics(tilted, wall)
    per_view = [v["normal"] for v in m["views"]]
    assert sum(np.isnan(per_view)) >= 1 and m["normal"] > 0
    assert m["normal"] == pytest.approx(np.nanmean(per_view))


def test_image_scores_of_an_empty_box_are_nan():
    from eval.image_scores import image_scores

    img = np.random.default_rng(0).random((16, 16, 3))
    with pytest.warns(UserWarning, match="holds no pixel"):
        s = image_scores(img, img, (5, 5, 5, 9))
    assert np.isnan(s["psnr_box"]) and np.isnan(s["ssim_box"]) and s["psnr_image"] == float("inf")
