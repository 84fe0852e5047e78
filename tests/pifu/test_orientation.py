"""The facing-yaw classifier: its input crop, soft targets, start yaws, labels and a tiny training run."""

import numpy as np
import pytest
import torch

from pifu.orientation import (
    OrientationConfig,
    OrientationNet,
    orientation_input,
    start_yaws,
    yaw_bin_targets,
    yaw_distribution,
)
from recon.errors import InputError


def _person(h=120, w=90):
    rng = np.random.default_rng(0)
    rgb = rng.random((h, w, 3)).astype(np.float32)
    mask = np.zeros((h, w), bool)
    mask[20:100, 30:50] = True  # a tall box left of centre
    return rgb, mask


def test_the_input_is_the_mask_box_s_square_with_the_rgb_zeroed_off_the_mask():
    rgb, mask = _person()
    x = orientation_input(rgb, mask, 64, margin=0.0).numpy()
    assert x.shape == (4, 64, 64)
    m = x[3] > 0
    rows, cols = np.nonzero(m)
    # an 80 x 20 box fills the crop's height, centred, 16 px wide
    assert rows.min() <= 1 and rows.max() >= 62 and abs((cols.min() + cols.max()) / 2 - 31.5) <= 1
    assert 14 <= cols.max() - cols.min() + 1 <= 18
    np.testing.assert_allclose(x[:3, ~m], -1.0, atol=1e-5)  # zero RGB outside the mask, in [-1, 1]
    # a mirrored person gives the mirrored input
    xm = orientation_input(rgb[:, ::-1].copy(), mask[:, ::-1].copy(), 64, margin=0.0).numpy()
    np.testing.assert_allclose(xm, x[:, :, ::-1], atol=1e-5)
    with pytest.raises(InputError, match="empty"):
        orientation_input(rgb, np.zeros_like(mask), 64)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        orientation_input(rgb[:, :10], mask, 64)


def test_soft_targets_peak_at_the_yaw_s_bin_and_wrap_around_the_turn():
    cfg = OrientationConfig(bins=24)
    t = yaw_bin_targets(torch.tensor([30.0, -5.0, 355.0]), cfg)
    np.testing.assert_allclose(t.sum(1).numpy(), 1.0, rtol=1e-6)
    assert int(t[0].argmax()) == 2  # 30 deg / 15 deg per bin
    np.testing.assert_allclose(t[1].numpy(), t[2].numpy(), atol=1e-6)  # -5 is 355
    yaw, p = yaw_distribution(torch.log(t + 1e-9), cfg)
    np.testing.assert_allclose(np.remainder(yaw + 360, 360), [30.0, 355.0, 355.0], atol=1.0)


def test_the_opposite_yaw_is_tried_only_when_the_net_is_unsure_of_front_and_back():
    cfg = OrientationConfig(bins=24)
    sure = yaw_bin_targets(torch.tensor([40.0]), cfg)[0].numpy()
    assert start_yaws(40.0, sure, cfg) == (40.0,)
    unsure = 0.7 * sure + 0.3 * yaw_bin_targets(torch.tensor([220.0]), cfg)[0].numpy()
    assert start_yaws(40.0, unsure, cfg) == (40.0, 220.0)


def test_the_net_refuses_inputs_of_another_shape():
    net = OrientationNet(OrientationConfig(input_side=64, stages=4))
    assert net(torch.zeros(2, 4, 64, 64)).shape == (2, 24)
    with pytest.raises(InputError, match=r"\(B, 4, 64, 64\)"):
        net(torch.zeros(2, 3, 64, 64))
    with pytest.raises(InputError, match="multiple"):
        OrientationConfig(input_side=100, stages=4).validate()


def test_labels_are_the_scan_bodies_yaws_and_a_tiny_run_learns_them(stride_set, tmp_path):
    from pifu.orientation import load_orientation, predict_yaw
    from pifu.orientation_training import OrientationTrainConfig, train, view_yaws
    from recon.image import read_image, read_mask
    from recon.single_image_set import list_views
    from recon.train import TrainerConfig

    views = list_views(stride_set, 128, ["stride_0"])
    yaws = view_yaws(views)
    # turntable views 90 degrees apart: the body turns by 90 degrees in each next one
    steps = np.remainder(np.diff(yaws) + 180, 360) - 180
    np.testing.assert_allclose(np.abs(steps), 90.0, atol=1e-6)
    assert len(set(np.sign(steps))) == 1
    trainer = TrainerConfig(output=tmp_path / "run", steps=300, batch_size=8, val_every=300, checkpoint_every=300,
                            log_every=60, progress=False, threads=1, seed=0)
    scores = train(OrientationTrainConfig(data=stride_set, trainer=trainer, image_size=128, input_side=64,
                                          base_channels=8, val_scans=0, lr=3e-3))
    # far better than chance (~90 deg) on most views; naked grey walkers at 64 px leave
    # some front/back calls open
    assert scores["yaw_error_median_deg"] < 10.0 and scores["yaw_error_deg"] < 60.0, scores
    # the saved model, run as inference runs it, scores what validation said
    net, _ = load_orientation(tmp_path / "run" / "model.safetensors")
    every = list_views(stride_set, 128)
    errors = []
    for v, true in zip(every, view_yaws(every)):
        rgb = read_image(v.image)[0]
        yaw, p = predict_yaw(net, rgb, read_mask(v.mask, rgb.shape[:2]))
        assert p.shape == (24,) and abs(p.sum() - 1) < 1e-5
        errors.append(abs(np.remainder(yaw - true + 180, 360) - 180))
    assert abs(np.mean(errors) - scores["yaw_error_deg"]) < 0.5
