"""Body features (analytic sphere cases), models that read them, and their training data."""

import dataclasses

import numpy as np
import pytest
import torch

from pifu.body_features import BODY_CLAMP, BODY_FEATURE_DIM, BODY_UNIT_M, BodyFeatures, main_component
from pifu.config import config_from_dict, config_to_dict, named_config, same_but_inputs
from pifu.frame import ViewFrame
from pifu.model import build_model, state_for_wider_input
from recon.camera import OrthographicCamera
from recon.errors import InputError, OutputExistsError

RADIUS = 0.1


def _sphere(center=(0.0, 1.0, 0.0), radius=RADIUS):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return np.asarray(s.vertices) + np.asarray(center), np.asarray(s.faces)


def _frame(yaw_deg=30.0, center=(0.0, 1.0, 0.0)):
    cam = OrthographicCamera.turntable(center, 1.0, yaw_deg, 256)
    return ViewFrame.from_camera(cam)


def _features(frame, center=(0.0, 1.0, 0.0)):
    v, f = _sphere(center)
    return BodyFeatures(v, f, frame, map_size=256)


def test_features_are_zero_distance_on_the_surface_and_change_sign_across_it():
    frame = _frame()
    feats = _features(frame)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = np.array([0.0, 1.0, 0.0])
    for r, expected in ((RADIUS, 0.0), (RADIUS - 0.03, -0.03), (RADIUS + 0.04, 0.04)):
        f = feats.at(frame.world_to_normalized(c + r * d))
        # an icosphere's faces lie up to ~0.5 mm inside the true sphere
        np.testing.assert_allclose(f[:, 0] * BODY_UNIT_M, expected, atol=1e-3)
    inner, outer = (feats.at(frame.world_to_normalized(c + r * d))[:, 0] for r in (RADIUS - 0.002, RADIUS + 0.002))
    assert (inner < 0).all() and (outer > 0).all()
    far = feats.at(frame.world_to_normalized(c + 0.45 * d))[:, 0]  # 35 cm out: clamped
    np.testing.assert_allclose(far, BODY_CLAMP)


def test_normals_are_the_sphere_s_radial_directions_in_the_image_axes_and_flip_with_the_mirror():
    frame = _frame()
    feats = _features(frame)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(100, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.array([0.0, 1.0, 0.0]) + 0.14 * d
    n = feats.at(frame.world_to_normalized(pts))[:, 1:4]
    radial_cam = d @ frame.R.T  # world directions in camera axes
    assert np.einsum("nd,nd->n", n, radial_cam).min() > 0.995
    mirrored = frame.flipped()
    n_m = _features(mirrored).at(mirrored.world_to_normalized(pts))[:, 1:4]
    np.testing.assert_allclose(n_m[:, 0], -n[:, 0], atol=2e-3)
    np.testing.assert_allclose(n_m[:, 1:], n[:, 1:], atol=2e-3)


def test_gaps_are_positive_between_the_body_s_front_and_back_and_flag_columns_without_body():
    frame = _frame(yaw_deg=0.0)
    feats = _features(frame)
    c = np.array([0.0, 1.0, 0.0])
    toward = -frame.R[2]  # from the centre towards the camera (world)
    pts = np.stack([c, c + 0.05 * toward, c - 0.05 * toward, c + 0.2 * toward, c + np.array([0.3, 0.0, 0.0])])
    g = feats.at(frame.world_to_normalized(pts))[:, 4:6] * BODY_UNIT_M
    np.testing.assert_allclose(g[0], [RADIUS, RADIUS], atol=3e-3)  # the centre: 10 cm behind the front, before the back
    np.testing.assert_allclose(g[1], [RADIUS - 0.05, RADIUS + 0.05], atol=3e-3)
    np.testing.assert_allclose(g[2], [RADIUS + 0.05, RADIUS - 0.05], atol=3e-3)
    assert g[3, 0] < 0 < g[3, 1]  # in front of the body
    np.testing.assert_allclose(g[4], [-BODY_CLAMP * BODY_UNIT_M] * 2)  # a column that misses it


def test_only_the_largest_component_counts_and_bad_bodies_are_refused():
    v1, f1 = _sphere()
    v2, f2 = _sphere(center=(0.0, 1.0, 0.0), radius=0.02)  # a small shell inside (like anny's eyeballs)
    v, f = np.concatenate([v1, v2]), np.concatenate([f1, f2 + len(v1)])
    mv, mf = main_component(v, f)
    assert len(mv) == len(v1) and len(mf) == len(f1)
    frame = _frame()
    centre = frame.world_to_normalized(np.array([[0.0, 1.0, 0.0]]))
    assert BodyFeatures(v, f, frame).at(centre)[0, 0] * BODY_UNIT_M == pytest.approx(-RADIUS, abs=1e-3)
    with pytest.raises(InputError, match=r"body vertices of shape \(V, 3\)"):
        BodyFeatures(v[:, :2], f, frame)
    with pytest.raises(InputError, match=r"points: expected normalised view points of shape \(N, 3\)"):
        BodyFeatures(v, f, frame).at(np.zeros((4, 2)))


def test_a_body_model_starts_as_the_unguided_one_it_was_widened_from(tiny_config):
    narrow = dataclasses.replace(tiny_config(), depth_maps=True, depth_frequencies=2)
    wide = dataclasses.replace(narrow, name="tiny-body", body_features=True)
    assert same_but_inputs(narrow, wide) and not same_but_inputs(wide, narrow)
    assert not same_but_inputs(narrow, dataclasses.replace(wide, image_size=128))
    torch.manual_seed(0)
    a, b = build_model(narrow).eval(), build_model(wide).eval()
    b.load_state_dict(state_for_wider_input(a.state_dict(), b))
    img = torch.rand(1, 3, 64, 64) * 2 - 1
    pts = torch.rand(1, 50, 3) * 2 - 1
    body = torch.randn(1, 50, BODY_FEATURE_DIM)
    with torch.no_grad():
        expected = a.query(a.encode(img), pts)
        got = b.query(b.encode(img), pts, body=body)
    torch.testing.assert_close(got, expected)
    with pytest.raises(ValueError, match="body: expected body features of shape"):
        b.query(b.encode(img), pts)
    with pytest.raises(ValueError, match="reads no body features"):
        a.query(a.encode(img), pts, body=body)


def test_config_format_6_reads_as_a_model_without_body_features():
    d = config_to_dict(named_config("small"))
    d["format"] = "recon-pifu-config/6"
    del d["body_features"]
    assert config_from_dict(d).body_features is False
    assert named_config("small-body").feature_dim == named_config("small").feature_dim + BODY_FEATURE_DIM


# ---------------------------------------------------------------------------------------
# end to end: a tiny guided field against the same field without the body
# ---------------------------------------------------------------------------------------

def test_the_dataset_gives_each_point_its_scan_body_s_features(stride_set):
    from pifu.body_data import BodyNoiseConfig
    from pifu.data import SamplingConfig, SingleImageDataset

    exact = BodyNoiseConfig(body_variants=0, body_exact_fraction=1.0)
    ds = SingleImageDataset(stride_set, 64, 1.1, SamplingConfig(points_per_view=512, cache_points=5000), None,
                            scans=["stride_0"], body=exact)
    it = ds.item(0)
    body, labels = it["body"].numpy(), it["labels"].numpy() > 0.5
    assert body.shape == (512, BODY_FEATURE_DIM)
    # the scan is the body: inside points have a negative distance to it, outside ones a positive one
    assert (body[labels, 0] <= 0.05).mean() > 0.95 and (body[~labels, 0] >= -0.05).mean() > 0.95


def test_a_view_with_a_fitted_body_is_given_that_body(stride_set, tmp_path):
    import json

    from pifu.body_data import BodyNoiseConfig
    from pifu.body_features import main_component_indices
    from pifu.data import SamplingConfig, SingleImageDataset
    from recon.body import AnnyBody
    from recon.bodyfit import FIT_FORMAT

    ds0 = SingleImageDataset(stride_set, 64, 1.1, SamplingConfig(points_per_view=256, cache_points=5000), None,
                             scans=["stride_0"], body=BodyNoiseConfig(body_variants=0, body_exact_fraction=1.0))
    view = ds0.views[0]
    meta = json.loads((view.scan_dir / "meta.json").read_text())
    # a "fit" of the right pose, 40 cm to the side of the person
    fit = {"format": FIT_FORMAT, "phenotype": meta["phenotype"], "pose": meta["pose"]["rotations"],
           "translation": [0.4, 0.9, 0.0]}
    (tmp_path / view.scan).mkdir()
    (tmp_path / view.scan / f"{view.view}.json").write_text(json.dumps(fit))
    cfg = BodyNoiseConfig(body_variants=0, body_exact_fraction=1.0, fitted_bodies=tmp_path, fitted_fraction=1.0)
    ds = SingleImageDataset(stride_set, 64, 1.1, SamplingConfig(points_per_view=256, cache_points=5000), None,
                            scans=["stride_0"], body=cfg)
    it, it0 = ds.item(0), ds0.item(0)
    np.testing.assert_array_equal(it["points"].numpy(), it0["points"].numpy())  # the same points ...
    posed = AnnyBody().pose(meta["phenotype"], meta["pose"]["rotations"], on_ground=False,
                            translation=np.array([0.4, 0.9, 0.0]))
    used, faces = main_component_indices(posed.faces, len(posed.vertices))
    expected = BodyFeatures(posed.vertices[used], faces, it["frame"]).at(it["points"].numpy())
    np.testing.assert_allclose(it["body"].numpy(), expected, atol=1e-5)  # ... with the fitted body's features
    assert np.abs(it["body"].numpy()[:, 0] - it0["body"].numpy()[:, 0]).max() > 0.5
    # the views without a fit keep their scan's body
    np.testing.assert_array_equal(ds.item(1)["body"].numpy(), ds0.item(1)["body"].numpy())
    with pytest.raises(InputError, match="fitted_bodies"):
        BodyNoiseConfig(fitted_bodies=tmp_path / "missing").validate()


@pytest.fixture(scope="module")
def trained_pair(stride_set, tiny_config, tmp_path_factory):
    """A tiny guided model and the same model without the body, trained on the three
    training strides: their held-out validation scores and checkpoints."""
    import json

    import pifu
    from pifu.body_data import BodyNoiseConfig
    from pifu.data import AugmentConfig, SamplingConfig
    from pifu.train_config import TrainConfig
    from recon.train import TrainerConfig

    root = tmp_path_factory.mktemp("trained")
    out = {}
    for name, body_features in (("unguided", False), ("guided", True)):
        cfg = dataclasses.replace(tiny_config(), name=name, depth_frequencies=4, body_features=body_features)
        path = root / f"{name}.json"
        path.write_text(json.dumps(config_to_dict(cfg)))
        trainer = TrainerConfig(output=root / name, steps=150, batch_size=4, val_every=150, checkpoint_every=150,
                                log_every=100, progress=False, threads=1, seed=0)
        out[name] = pifu.train(TrainConfig(
            data=stride_set, trainer=trainer, model_config=path, lr=3e-3, lr_decay_at=(0.8,),
            val_scan_names=("heldout",), sampling=SamplingConfig(points_per_view=1024, sigmas_m=(0.03,),
                                                                 cache_points=20_000),
            augment=AugmentConfig.none(), body=BodyNoiseConfig(body_variants=0, body_exact_fraction=1.0)))
        out[f"{name}_checkpoint"] = root / name / "model.safetensors"
    return out


def test_a_tiny_guided_field_beats_the_unguided_one_on_a_held_out_stride(trained_pair):
    scores = {k: trained_pair[k] for k in ("unguided", "guided")}
    assert scores["guided"]["iou"] > scores["unguided"]["iou"] + 0.2, scores  # measured at 300 steps: 0.99 vs 0.37


def _heldout_view(stride_set):
    from recon.single_image_set import list_views

    (view,) = list_views(stride_set, 128, ["heldout"], exact=True, views_per_scan=1)
    return view


def _chamfer_m(a, b):
    from scipy.spatial import cKDTree

    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def test_a_fitted_body_guides_the_field_and_is_saved_in_the_mesh_s_frame(trained_pair, stride_set, tmp_path):
    import trimesh

    from pifu import guided
    from recon.bodyfit import silhouette_iou
    from recon.camera import load_camera
    from recon.image import read_mask

    view = _heldout_view(stride_set)
    rec = guided.load(trained_pair["guided_checkpoint"])
    rec.min_fit_iou = 0.0  # a 128-px view of a naked body: trust whatever the fit gives
    source = rec.field(view.image, view.mask, load_camera(view.camera), save_body=tmp_path / "body.ply")
    assert source.record["body"]["used"] and source.record["body"]["source"] == "fitted"
    saved = trimesh.load(tmp_path / "body.ply", process=False)
    fit = rec.last_fit
    # with a camera the mesh frame is the camera's world: the saved body is the fit's
    np.testing.assert_allclose(saved.vertices, fit.posed.vertices, atol=1e-5)
    # the saved body, seen by the view's camera, covers the person's mask (front and back
    # of a naked grey walker at 128 px are the fit's to guess, so its joints are not scored)
    mask = read_mask(view.mask, (128, 128))
    assert silhouette_iou(saved.vertices, saved.faces, load_camera(view.camera), mask) > 0.7
    with pytest.raises(OutputExistsError):
        rec.field(view.image, view.mask, load_camera(view.camera), save_body=tmp_path / "body.ply")


def test_an_image_the_fit_cannot_explain_falls_back_to_the_unguided_model_and_says_so(trained_pair, stride_set,
                                                                                      tmp_path):
    from PIL import Image

    from pifu import guided
    from recon.camera import load_camera

    view = _heldout_view(stride_set)
    # a wide horizontal bar: no standing body's silhouette explains it
    mask = np.zeros((128, 128), bool)
    mask[56:76, 8:120] = True
    rgb = np.repeat(np.where(mask[..., None], 180, 255), 3, axis=2).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "bar.png")
    Image.fromarray(mask.astype(np.uint8) * 255).save(tmp_path / "bar_mask.png")
    rec = guided.load(trained_pair["guided_checkpoint"])
    rec.fallback_checkpoint = trained_pair["unguided_checkpoint"]
    source = rec.field(tmp_path / "bar.png", tmp_path / "bar_mask.png", load_camera(view.camera),
                       save_body=tmp_path / "bar_body.ply")
    assert source.record["body"]["used"] is False
    assert (tmp_path / "bar_body.ply").is_file() and any("not used" in n for n in source.notes)
    assert source.record["body"]["fit"]["silhouette_iou"] < guided.digitize.MIN_FIT_IOU
    assert "IoU" in source.record["body"]["fallback"]
    assert any("unguided" in n for n in source.notes)
    # the same image with a body given is digitized by the guided model itself
    fit = rec.last_fit
    given = rec.field(tmp_path / "bar.png", tmp_path / "bar_mask.png", load_camera(view.camera),
                      body=(fit.posed.vertices, fit.posed.faces))
    assert given.record["body"]["source"] == "given" and given.record["body"]["used"] is True
    assert given.record["body"]["silhouette_iou"] < guided.digitize.MIN_FIT_IOU
    assert any("given body" in n for n in given.notes)  # a body that does not match the mask is flagged


def test_recon_digitize_reads_a_saved_body_back_in_the_mesh_s_frame(trained_pair, stride_set, tmp_path):
    """--save-body then --body: the same body guides the field, so the meshes agree;
    without a camera too (the upright output frame)."""
    import trimesh

    from recon.cli import main

    view = _heldout_view(stride_set)
    base = ["digitize", str(view.image), "--mask", str(view.mask), "--method", "body-guided", "--checkpoint",
            str(trained_pair["guided_checkpoint"]), "--resolution", "64", "--device", "cpu", "--no-colors"]
    for name, extra in (("camera", ["--camera", str(view.camera)]), ("upright", [])):
        first, second, body = (tmp_path / f"{name}_{k}" for k in ("fitted.ply", "given.ply", "body.ply"))
        assert main(base + extra + ["-o", str(first), "--save-body", str(body),]) == 0
        assert main(base + extra + ["-o", str(second), "--body", str(body),]) == 0
        a, b = (trimesh.load(p, process=False) for p in (first, second))
        assert len(a.vertices) > 100
        assert _chamfer_m(np.asarray(a.vertices), np.asarray(b.vertices)) < 1e-4
    assert main(base + ["-o", str(tmp_path / "x.ply"), "--body", str(tmp_path / "missing.ply")]) != 0


def test_unguided_checkpoints_are_refused_by_the_guided_loader(trained_pair):
    from pifu import guided

    with pytest.raises(InputError, match="without body features"):
        guided.load(trained_pair["unguided_checkpoint"])


def test_recon_fit_body_writes_the_body_and_its_parameters(trained_pair, stride_set, tmp_path, capsys):
    import json

    import trimesh

    from recon.bodyfit import BodyFit
    from recon.cli import main

    view = _heldout_view(stride_set)
    args = ["fit-body", str(view.image), "--mask", str(view.mask), "--camera", str(view.camera), "--checkpoint",
            str(trained_pair["guided_checkpoint"]), "-o", str(tmp_path / "body.ply"), "--params",
            str(tmp_path / "body.json"), "--device", "cpu"]
    assert main(args) == 0
    mesh = trimesh.load(tmp_path / "body.ply", process=False)
    record = json.loads((tmp_path / "body.json").read_text())
    fit = BodyFit.from_dict(record)
    np.testing.assert_allclose(mesh.vertices, fit.posed.vertices, atol=1e-5)  # the parameters pose the mesh
    assert record["mesh_frame"] and 0.0 <= record["silhouette_iou"] <= 1.0
    assert main(args) != 0  # the outputs exist: refused without --force
    assert "exists" in capsys.readouterr().err


def test_recon_bench_fit_body_scores_the_regressor_and_saves_fits_for_training(trained_pair, stride_set, tmp_path,
                                                                               capsys):
    import json

    from recon.bodyfit import load_params
    from recon.cli import main

    args = ["bench", "fit-body", "--views", str(stride_set), "--image-resolution", "128", "--scans", "2",
            "--views-per-scan", "1", "--estimator", "regressor", "--checkpoint", str(trained_pair["guided_checkpoint"]),
            "--save-fits", str(tmp_path / "fits"), "--output-dir", str(tmp_path / "bench")]
    assert main(args) == 0
    record = json.loads((tmp_path / "bench" / "bench_fit_body.json").read_text())
    assert record["estimator"] == "regressor" and len(record["rows"]) == 2
    assert all(r["start"] == "given 0" and r["mpjpe_cm"] > 0 for r in record["rows"])
    for r in record["rows"]:
        fit = load_params(tmp_path / "fits" / r["scan"] / f"{r['view']}.json")
        assert fit.posed.vertices.shape[1] == 3
    capsys.readouterr()
    again = args[:-1] + [str(tmp_path / "bench2")]
    assert main(again) != 0  # the fits exist: refused without --force
    assert "exist already" in capsys.readouterr().err
