"""The body regressor: its input crop, rotation representation, mirrored targets and a tiny training run."""

import numpy as np
import pytest
import torch

from pifu.body_regressor import (
    BodyRegressor,
    BodyRegressorConfig,
    facing_basis,
    mirror_labels,
    person_crop,
    pose_labels,
    rotation_6d,
    rotation_from_6d,
)
from recon.errors import InputError


def test_the_crop_is_the_mask_box_s_square_and_a_mirrored_person_gives_the_mirrored_crop():
    rng = np.random.default_rng(0)
    rgb = rng.random((120, 90, 3)).astype(np.float32)
    mask = np.zeros((120, 90), bool)
    mask[20:100, 30:50] = True
    x = person_crop(rgb, mask, 64, margin=0.0).numpy()
    assert x.shape == (4, 64, 64)
    rows, cols = np.nonzero(x[3] > 0)
    assert rows.min() <= 1 and rows.max() >= 62 and 14 <= cols.max() - cols.min() + 1 <= 18
    np.testing.assert_allclose(x[:3, x[3] < 0], -1.0, atol=1e-5)
    xm = person_crop(rgb[:, ::-1].copy(), mask[:, ::-1].copy(), 64, margin=0.0).numpy()
    np.testing.assert_allclose(xm, x[:, :, ::-1], atol=1e-5)
    with pytest.raises(InputError, match="empty"):
        person_crop(rgb, np.zeros_like(mask), 64)


def test_the_6d_representation_round_trips_rotations_and_orthonormalises_anything_else():
    from scipy.spatial.transform import Rotation

    R = Rotation.random(8, random_state=1).as_matrix()
    six = torch.as_tensor(np.stack([rotation_6d(r) for r in R]))
    np.testing.assert_allclose(rotation_from_6d(six).numpy(), R, atol=1e-9)
    g = torch.Generator().manual_seed(0)
    noisy = rotation_from_6d(six + 0.3 * torch.randn(8, 6, dtype=torch.float64, generator=g)).numpy()
    np.testing.assert_allclose(np.einsum("bji,bjk->bik", noisy, noisy), np.broadcast_to(np.eye(3), (8, 3, 3)),
                               atol=1e-7)
    np.testing.assert_allclose(np.linalg.det(noisy), 1.0, atol=1e-7)


def test_mirrored_targets_pose_the_body_mirrored_across_the_image():
    """The targets of a mirrored image (left and right bones swapped, the root as M X M
    in the facing basis) pose the body mirrored across the camera's vertical plane."""
    from recon.body import AnnyBody, Phenotype, Pose, walk_pose
    from recon.bodyfit import pose_from_angles
    from recon.camera import OrthographicCamera

    body = AnnyBody()
    phen = Phenotype()
    root = Pose({"root": [0.1, 0.7, -0.05]})
    pose = walk_pose(0.4, stride=1.0).updated(root.rotations)
    camera = OrthographicCamera.turntable((0.0, 0.9, 0.0), 2.0, 35.0, 64)
    B = facing_basis(camera)
    mirrored, M = mirror_labels(pose)
    labels = pose_labels(mirrored, phen.to_dict(), camera)
    X = B.T @ pose.matrix("root")
    root_m = B @ (M @ X @ M)
    posed_m = body.pose(phen, pose_from_angles(labels["angles"], _rotvec(root_m)), on_ground=False)
    posed = body.pose(phen, pose, on_ground=False)
    S = B @ M @ B.T  # the mirror across the plane of the image's up and its depth
    from scipy.spatial import cKDTree

    d = cKDTree(posed_m.vertices).query(posed.vertices @ S.T)[0]
    assert d.max() < 0.002, d.max()


def _rotvec(m):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(m).as_rotvec()


def test_the_network_refuses_inputs_of_another_shape():
    net = BodyRegressor(BodyRegressorConfig(input_side=32, base_channels=4, stages=5, hidden=16))
    out = net(torch.zeros(2, 4, 32, 32))
    assert out["angles"].shape == (2, 18, 3) and out["root6"].shape == (2, 6)
    assert ((out["phenotype"] >= 0) & (out["phenotype"] <= 1)).all()
    with pytest.raises(InputError, match=r"expected \(B, 4, 32, 32\)"):
        net(torch.zeros(2, 3, 32, 32))
    with pytest.raises(InputError, match="multiple of"):
        BodyRegressorConfig(input_side=48).validate()


def test_a_tiny_training_run_learns_the_root_and_writes_a_regressor_with_its_prior(stride_set, tmp_path):
    """The four views of each stride differ by the root's yaw: a few hundred steps must
    learn it on the training strides (validated on them: val_scans 0)."""
    from pifu.body_regressor import load_regressor, predict_body
    from pifu.body_regressor_training import BodyRegressorTrainConfig, train
    from recon.bodyfit import fit_body, FitConfig
    from recon.camera import load_camera
    from recon.image import read_image, read_mask
    from recon.single_image_set import list_views
    from recon.train import TrainerConfig

    trainer = TrainerConfig(output=tmp_path / "run", steps=150, batch_size=8, val_every=150, checkpoint_every=150,
                            log_every=50, progress=False, threads=1, seed=0)
    cfg = BodyRegressorTrainConfig(data=stride_set, trainer=trainer, image_size=128, input_side=64, base_channels=8,
                                   val_scans=0, margin=(0.1, 0.1), exposure=0.0, white_balance=0.0, noise_sigma=0.0)
    scores = train(cfg)
    assert scores["root_error_deg"] < 30.0, scores  # measured: 1.9 deg (after one step: 147)
    net, prior, info = load_regressor(tmp_path / "run" / "model.safetensors")
    assert prior is not None and prior.count == 4
    view = list_views(stride_set, 128, ["stride_0"], exact=True, views_per_scan=1)[0]
    rgb, mask = read_image(view.image)[0], read_mask(view.mask, (128, 128))
    estimate = predict_body(net, rgb, mask)
    camera = load_camera(view.camera)
    still = FitConfig(iterations=0, start_iterations=0, global_iterations=0, start_yaws_deg=())
    fit = fit_body(mask, camera, cfg=still, starts=[estimate.pose(camera)], prior=prior)
    assert fit.start == "given 0" and fit.silhouette_iou > 0.5
