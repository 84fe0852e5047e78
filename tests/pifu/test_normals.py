"""Front/back normal maps (PIFuHD's normal nets): the exact targets on an analytic
sphere, unit outputs, the loss, and a tiny training run that lowers the angular error."""

import json

import numpy as np
import pytest
import torch


def _sphere_query(radius=0.3, center=(0.1, 1.0, -0.2)):
    import trimesh

    from recon.meshquery import MeshQuery

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    mesh.apply_translation(center)
    return MeshQuery.from_trimesh(mesh), np.asarray(center), radius


@pytest.mark.parametrize("mirror", [False, True])
def test_front_and_back_normals_of_a_sphere_are_its_radial_directions(mirror):
    from pifu.data import front_back_maps
    from pifu.frame import ViewFrame
    from recon.camera import OrthographicCamera

    query, center, radius = _sphere_query()
    cam = OrthographicCamera.turntable(center, 1.0, 30.0, 64)
    frame = ViewFrame.from_camera(cam)
    if mirror:
        frame = frame.flipped()
    depth, normals = front_back_maps(query, frame, 32)
    assert depth.shape == (2, 32, 32) and normals.shape == (6, 32, 32)
    hit = np.isfinite(depth[0])
    assert hit.sum() > 200 and (normals[:, ~hit] == 0).all()
    # in normalised view coordinates the sphere is centred on the image and depth z = 0
    # (a turntable camera looks at it), radius r / metres_per_unit; x, y, z share one scale
    c = (np.arange(32) + 0.5) / 16 - 1
    yy, xx = np.meshgrid(c, c, indexing="ij")
    r = radius / frame.metres_per_unit
    inner = hit & (xx**2 + yy**2 < (0.9 * r) ** 2)
    for k, sign in ((0, -1), (1, 1)):  # the front faces the camera (-z), the back faces away
        z = sign * np.sqrt(np.clip(r**2 - xx**2 - yy**2, 0, None))
        want = np.stack([xx, yy, z]) / r
        got = normals[3 * k:3 * k + 3]
        assert np.abs(np.linalg.norm(got[:, hit], axis=0) - 1).max() < 1e-5
        cos = (got * want).sum(0)[inner]
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 2.0  # a faceted sphere of 10k faces
        np.testing.assert_allclose(depth[k][inner], z[inner], atol=0.01)


def test_the_net_predicts_two_unit_normals_per_pixel_and_names_bad_shapes():
    from pifu.normals import NormalNet, NormalNetConfig, angular_error_deg, normal_loss

    torch.manual_seed(0)
    net = NormalNet(NormalNetConfig(base_channels=4, downsamplings=2, res_blocks=1))
    out = net(torch.randn(2, 3, 32, 32))
    assert out.shape == (2, 6, 32, 32)
    torch.testing.assert_close(out.unflatten(1, (2, 3)).norm(dim=2), torch.ones(2, 2, 32, 32))
    mask = torch.zeros(2, 32, 32, dtype=torch.bool)
    mask[:, 8:24, 8:24] = True
    masked = net.predict(torch.randn(2, 3, 32, 32), mask)
    assert (masked[:, :, ~mask[0]] == 0).all() and (masked[:, :, mask[0]] != 0).any()
    with pytest.raises(ValueError, match=r"image: expected shape \(B, 3, S, S\)"):
        net(torch.randn(2, 4, 32, 32))
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.randn(1, 3, 30, 30))
    # the loss is 0 on the target; a 90° error reads 90°, only where the target exists
    target = out.detach()
    valid = torch.ones(2, 2, 32, 32, dtype=torch.bool)
    loss, parts = normal_loss(target, target, valid)
    assert float(loss) == pytest.approx(0, abs=1e-6) and parts["angular"] == pytest.approx(0, abs=1e-6)
    turned = torch.zeros_like(target)
    turned[:, 0], turned[:, 3] = 1.0, 1.0
    facing = torch.zeros_like(target)
    facing[:, 2], facing[:, 5] = -1.0, 1.0
    valid[:, 1] = False
    err = angular_error_deg(turned, facing, valid)
    torch.testing.assert_close(err[:, 0], torch.full((2,), 90.0))
    assert (err[:, 1] == 0).all()  # no valid back pixel: no error counted


def test_a_tiny_run_learns_the_normals_and_saves_a_model(tiny_set, tmp_path):
    from pifu.normals_training import NormalTrainConfig, load_normal_net, train
    from recon.cli import main
    from recon.errors import InputError
    from recon.train import TrainerConfig

    run = tmp_path / "run"
    cfg = NormalTrainConfig(data=tiny_set, trainer=TrainerConfig(output=run, steps=30, batch_size=2, log_every=5,
                                                                 val_every=15, checkpoint_every=30, progress=False,
                                                                 threads=2),
                            image_size=64, lr=3e-3, val_scans=0)
    scores = train(cfg)
    log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    vals = [r for r in log if r["event"] == "val"]
    assert vals[-1]["front_angle_deg"] < vals[0]["front_angle_deg"] and scores["back_angle_deg"] < 60
    net, info = load_normal_net(run / "model.safetensors")
    assert info["step"] == 30 and info["image_size"] == 64 and net.cfg.name == "small"
    # the benchmark scores the same views the validation saw, by the same measure
    assert main(["bench", "normals", "--checkpoint", str(run / "model.safetensors"), "--views", str(tiny_set), "--output-dir",
                 str(tmp_path / "bench")]) == 0
    bench = json.loads((tmp_path / "bench" / "bench_normals.json").read_text())
    assert bench["summary"]["images"] == 4 and len(bench["rows"]) == 4
    assert bench["summary"]["front_angle_deg"]["mean"] == pytest.approx(scores["front_angle_deg"], rel=1e-4)
    base = bench["summary"]["baseline_facing_camera"]
    assert 0 < base["front_angle_deg"]["mean"] < 90 and 0 < base["back_angle_deg"]["mean"] < 90
    shipped, shipped_info = load_normal_net()  # the shipped net: trained by the recipe, small
    from pifu.normals_training import SHIPPED_NORMAL_NET

    assert shipped.cfg.name == "small" and shipped_info["image_size"] == 256
    assert SHIPPED_NORMAL_NET.stat().st_size < 10 * 2**20
    (tmp_path / "bad.safetensors").write_bytes(b"not a model")
    with pytest.raises(InputError, match="not a readable safetensors model file"):
        load_normal_net(tmp_path / "bad.safetensors")
    assert main(["train", "normals", str(tiny_set), "-o", str(tmp_path / "r2"), "--image-size", "60", "--steps",
                 "1", "--val-scans", "0"]) == 2  # not a multiple of 2 ** downsamplings
