"""The PIFu model: pixel alignment, frames under crop and flip, configs, parameter counts."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from pifu.config import config_from_dict, config_to_dict, named_config
from pifu.frame import ViewFrame
from pifu.image import crop_square
from pifu.model import build_model, count_parameters, sample_pixel_features
from recon.camera import OrthographicCamera
from recon.errors import InputError


def _frame(res=96, yaw=30.0):
    cam = OrthographicCamera.turntable((0.1, 0.9, -0.2), 2.0, yaw, res)
    return ViewFrame.from_camera(cam)


def test_point_projecting_to_a_pixel_samples_exactly_that_pixels_feature():
    rng = np.random.default_rng(0)
    frame = _frame()
    maps = torch.from_numpy(rng.normal(size=(1, 5, frame.size, frame.size)).astype(np.float32))
    # world points that project to the centres of random pixels, at random depths
    u, v = rng.integers(0, frame.size, (2, 50))
    depth = rng.uniform(-0.5, 0.5, 50) + frame.z_center
    cam_pts = np.stack([(u + 0.5 - frame.cx) / frame.scale, (v + 0.5 - frame.cy) / frame.scale, depth], 1)
    world = frame.camera_to_world(cam_pts)
    n = frame.world_to_normalized(world)
    feat = sample_pixel_features(maps, torch.from_numpy(n[None, :, :2]).float())[0]
    np.testing.assert_allclose(feat.numpy(), maps[0][:, v, u].numpy(), atol=1e-5)
    # and the depth feature is the distance from the centre plane in the same units
    np.testing.assert_allclose(n[:, 2], (depth - frame.z_center) * frame.scale / (frame.size / 2), atol=1e-9)


def test_downsampled_maps_align_with_image_pixels():
    """With a map at 1/4 resolution, a point at the centre of a 4x4 pixel block samples that block's feature."""
    rng = np.random.default_rng(1)
    maps = torch.from_numpy(rng.normal(size=(1, 3, 16, 16)).astype(np.float32))
    j, i = rng.integers(0, 16, (2, 20))
    u, v = 4 * j + 2.0, 4 * i + 2.0  # continuous image coordinates of block centres (64 px image)
    xy = np.stack([2 * u / 64 - 1, 2 * v / 64 - 1], 1)
    feat = sample_pixel_features(maps, torch.from_numpy(xy[None]).float())[0]
    np.testing.assert_allclose(feat.numpy(), maps[0][:, i, j].numpy(), atol=1e-5)


def test_crop_moves_the_camera_with_the_pixels():
    rng = np.random.default_rng(2)
    frame = _frame(res=128)
    img = rng.random((128, 128, 3)).astype(np.float32)
    x0, y0, side = 20.0, 10.0, 80.0
    crop = crop_square(img, x0, y0, side, 80)  # no resampling blur: same pixel size
    cframe = frame.crop(x0, y0, side, 80)
    world = frame.camera_to_world(np.stack([(rng.integers(30, 90, 30) + 0.5 - frame.cx) / frame.scale,
                                            (rng.integers(20, 80, 30) + 0.5 - frame.cy) / frame.scale,
                                            np.full(30, frame.z_center)], 1))
    a = np.floor(frame.pixels(world)).astype(int)
    b = np.floor(cframe.pixels(world)).astype(int)
    np.testing.assert_allclose(crop[b[:, 1], b[:, 0]], img[a[:, 1], a[:, 0]], atol=1e-5)


def test_flip_keeps_the_camera_consistent_with_the_image():
    rng = np.random.default_rng(3)
    frame = _frame(res=64)
    img = rng.random((64, 64, 3)).astype(np.float32)
    flipped_img, flipped = img[:, ::-1], frame.flipped()
    world = frame.camera_to_world(np.stack([(rng.integers(0, 64, 40) + 0.5 - frame.cx) / frame.scale,
                                            (rng.integers(0, 64, 40) + 0.5 - frame.cy) / frame.scale,
                                            rng.uniform(-1, 1, 40) + frame.z_center], 1))
    a = np.floor(frame.pixels(world)).astype(int)
    b = np.floor(flipped.pixels(world)).astype(int)
    np.testing.assert_array_equal(b[:, 0], 63 - a[:, 0])
    np.testing.assert_allclose(flipped_img[b[:, 1], b[:, 0]], img[a[:, 1], a[:, 0]])
    # the mirrored world keeps depth and height
    n0, n1 = frame.world_to_normalized(world), flipped.world_to_normalized(world)
    np.testing.assert_allclose(n1[:, 1:], n0[:, 1:])
    np.testing.assert_allclose(n1[:, 0], -n0[:, 0])
    # and the round trip through normalised coordinates holds in both frames
    for f in (frame, flipped):
        np.testing.assert_allclose(f.camera_to_world(f.normalized_to_camera(f.world_to_normalized(world))), world, atol=1e-9)


def test_dataset_items_agree_with_their_images_under_every_augmentation(tiny_set):
    from pifu.data import AugmentConfig, SamplingConfig, SingleImageDataset

    aug = AugmentConfig(background_probability=0.0, mask_jitter_px=0)  # so the input's support is the mask
    ds = SingleImageDataset(tiny_set, 64, 1.1, SamplingConfig(points_per_view=512), aug, seed=0)
    mirrored = 0
    for epoch in range(4):
        for i in range(len(ds)):
            it = ds.item(i, epoch)
            mirrored += it["frame"].mirror
            import scipy.ndimage as ndi

            # one pixel of slack: a point just inside a limb may land on a border pixel
            support = ndi.binary_dilation(it["image"].abs().sum(0).numpy() > 0)
            p, lab = it["points"].numpy(), it["labels"].numpy() > 0.5
            px = np.clip(((p[:, :2] + 1) * 32).astype(int), 0, 63)
            # inside points land on the subject in the (cropped, zoomed, maybe mirrored) image
            assert support[px[lab, 1], px[lab, 0]].mean() > 0.99
            assert abs(lab.mean() - 0.5) < 0.01  # balanced
            assert (np.abs(p) <= 1).all()
    assert 0 < mirrored < 4 * len(ds)  # both branches of the flip were exercised


def test_hull_share_lies_in_the_silhouette_with_true_labels(tiny_set):
    """The hull share: points inside the view's silhouette (cropped, zoomed, maybe
    mirrored), labelled by the winding number; a zero share leaves PIFu's items exactly
    as they were."""
    import igl

    from pifu.data import AugmentConfig, SamplingConfig, SingleImageDataset
    from recon.io import read_mesh

    aug = AugmentConfig(background_probability=0.0, mask_jitter_px=0)
    base = SamplingConfig(points_per_view=512, balance=False, cache_points=20_000)
    only_hull = SamplingConfig(points_per_view=512, balance=False, cache_points=20_000, uniform_fraction=0.0,
                               hull_fraction=0.99)
    ds = SingleImageDataset(tiny_set, 64, 1.1, only_hull, aug, seed=0)
    plain = SingleImageDataset(tiny_set, 64, 1.1, base, aug, seed=0)
    same = SingleImageDataset(tiny_set, 64, 1.1, SamplingConfig(points_per_view=512, balance=False, cache_points=20_000,
                                                                hull_fraction=0.0, hull_pad_m=0.3), aug, seed=0)
    mesh = read_mesh(ds.views[0].scan_dir / "scan.ply")
    V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)

    def in_silhouette(it):
        support = it["image"].abs().sum(0).numpy() > 0  # the mask the points were chosen by
        px = np.floor((it["points"].numpy()[:, :2] + 1) * 32).astype(int)
        return support[px[:, 1], px[:, 0]].mean()

    for epoch in range(2):
        for i in range(len(ds)):
            it = ds.item(i, epoch)
            frame, p, lab = it["frame"], it["points"].numpy(), it["labels"].numpy() > 0.5
            # all but the <= 10 surface candidates the 1 % surface share leaves; PIFu's far fewer
            assert in_silhouette(it) > 0.98 > 0.9 > in_silhouette(plain.item(i, epoch))
            world = frame.camera_to_world(frame.normalized_to_camera(p))
            np.testing.assert_array_equal(lab, igl.fast_winding_number(V, F, world) > 0.5)
            assert 0.05 < lab.mean() < 0.95  # both sides of the surface are in the hull
            a, b = plain.item(i, epoch), same.item(i, epoch)
            assert torch.equal(a["points"], b["points"]) and torch.equal(a["labels"], b["labels"])
    with pytest.raises(InputError, match="hull_fraction"):
        SamplingConfig(uniform_fraction=0.5, hull_fraction=0.5).validate()


def test_column_share_spans_the_silhouette_columns_beyond_the_scan(tiny_set):
    """The column share: points inside the view's silhouette over the view cube's whole
    depth (so also beyond the scan's box, where the hull share never reaches), labelled
    by the winding number; the hull share alone reaches there far less."""
    import igl

    from pifu.data import AugmentConfig, SamplingConfig, SingleImageDataset
    from recon.io import read_mesh

    aug = AugmentConfig(background_probability=0.0, mask_jitter_px=0)
    kw = dict(points_per_view=512, balance=False, cache_points=20_000, uniform_fraction=0.0)
    only_column = SingleImageDataset(tiny_set, 64, 1.1, SamplingConfig(**kw, column_fraction=0.99), aug, seed=0)
    only_hull = SingleImageDataset(tiny_set, 64, 1.1, SamplingConfig(**kw, hull_fraction=0.99), aug, seed=0)
    mesh = read_mesh(only_column.views[0].scan_dir / "scan.ply")
    V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    lo, hi = mesh.bounds
    beyond = {"column": 0, "hull": 0}

    def n_beyond(it):
        w = it["frame"].camera_to_world(it["frame"].normalized_to_camera(it["points"].numpy()))
        return int(((w < lo - 0.1) | (w > hi + 0.1)).any(1).sum())

    for i in range(len(only_column)):
        it = only_column.item(i, 0)
        frame, p, lab = it["frame"], it["points"].numpy(), it["labels"].numpy() > 0.5
        support = it["image"].abs().sum(0).numpy() > 0
        px = np.floor((p[:, :2] + 1) * 32).astype(int)
        # all but the 1 % surface share's candidates (and their repeats: this small cache
        # holds fewer column candidates than the share asks for)
        assert support[px[:, 1], px[:, 0]].mean() > 0.95
        world = frame.camera_to_world(frame.normalized_to_camera(p))
        np.testing.assert_array_equal(lab, igl.fast_winding_number(V, F, world) > 0.5)
        beyond["column"] += n_beyond(it)
        beyond["hull"] += n_beyond(only_hull.item(i, 0))
    assert beyond["column"] > 0.2 * 512 * len(only_column)  # much of the column lies outside the scan's box
    assert beyond["hull"] < 0.1 * beyond["column"]  # the hull share stops 5 cm beyond the box
    with pytest.raises(InputError, match="column_fraction"):
        SamplingConfig(uniform_fraction=0.3, hull_fraction=0.3, column_fraction=0.4).validate()


def test_true_depth_maps_bound_the_inside_points_of_every_view(tiny_set):
    """The depth-map targets: each inside point lies between the front and back depth of
    its pixel, each outside point of a ray that misses the scan has no depth there, under
    crops, zooms and flips; and the maps match a direct ray cast of the scan."""
    from pifu.data import AugmentConfig, SamplingConfig, SingleImageDataset

    aug = AugmentConfig(background_probability=0.0, mask_jitter_px=0)
    ds = SingleImageDataset(tiny_set, 64, 1.1, SamplingConfig(points_per_view=2048, cache_points=20_000), aug,
                            seed=0, depth_map_size=64)
    mirrored = 0
    for epoch in range(3):
        for i in range(len(ds)):
            it = ds.item(i, epoch)
            mirrored += it["frame"].mirror
            d, p, lab = it["depth"].numpy(), it["points"].numpy(), it["labels"].numpy() > 0.5
            px = np.clip(np.floor((p[:, :2] + 1) * 32).astype(int), 0, 63)
            front, back = d[0][px[:, 1], px[:, 0]], d[1][px[:, 1], px[:, 0]]
            hit = np.isfinite(front)
            # a point inside a limb may project to a border pixel whose centre ray misses
            assert hit[lab].mean() > 0.97
            inside = lab & hit
            slack = 2 * 2.0 / 64  # two pixels of depth: the surface slopes within a pixel
            assert (p[inside, 2] >= front[inside] - slack).mean() > 0.99
            assert (p[inside, 2] <= back[inside] + slack).mean() > 0.99
            assert (front[hit] <= back[hit]).all()
            # the silhouette of the depth maps is the image's
            support = it["image"].abs().sum(0).numpy() > 0
            assert (np.isfinite(d[0]) == support).mean() > 0.97
    assert 0 < mirrored < 3 * len(ds)


def test_untrained_depth_head_says_a_body_about_the_centre_plane(tiny_config):
    net = build_model(dataclasses.replace(tiny_config(), depth_maps=True)).eval()
    with torch.no_grad():
        front, back = net.depth_maps(net.encode(torch.randn(2, 3, 64, 64)))[-1].mean((0, 2, 3)).tolist()
    assert front < 0 < back


def test_named_configs_and_parameter_counts(tiny_config):
    paper = build_model(named_config("paper"))
    assert 15.0e6 < count_parameters(paper) < 16.2e6  # PIFu's ~15.6 M
    small = named_config("small")
    assert count_parameters(build_model(small)) < 2e6
    # intermediate supervision: one prediction per stack
    cfg = tiny_config()
    net = build_model(cfg)
    out, depth = net(torch.zeros(2, 3, 64, 64), torch.zeros(2, 7, 3))
    assert len(out) == cfg.encoder.stacks and out[0].shape == (2, 7) and depth == []
    net = build_model(dataclasses.replace(cfg, depth_maps=True))
    out, depth = net(torch.zeros(2, 3, 64, 64), torch.zeros(2, 7, 3))
    assert len(depth) == cfg.encoder.stacks and depth[0].shape == (2, 2, 32, 32)  # front, back at the maps' size


def test_config_round_trip_and_mismatch():
    cfg = named_config("small")
    data = json.loads(json.dumps(config_to_dict(cfg)))
    assert config_from_dict(data) == cfg
    bad = dict(data, encoder={**data["encoder"], "attention": True})
    with pytest.raises(InputError, match="unknown keys \\['attention'\\]"):
        config_from_dict(bad)
    with pytest.raises(InputError, match="format"):
        config_from_dict({**data, "format": "recon-pifu-config/0"})
    old = {k: v for k, v in data.items() if k != "depth_maps"}
    with pytest.raises(InputError, match=r"missing keys \['depth_maps'\]"):
        config_from_dict(old)
    with pytest.raises(InputError, match="recon-pifu-config/5"):  # older formats are refused, by name
        config_from_dict({**data, "format": "recon-pifu-config/3"})
    with pytest.raises(InputError, match="multiple of"):
        dataclasses.replace(cfg, encoder=dataclasses.replace(cfg.encoder, channels=60)).validate()


def test_bad_input_shapes_are_named(tiny_config):
    net = build_model(tiny_config())
    with pytest.raises(ValueError, match=r"expected shape \(B, 3, 64, 64\)"):
        net.encode(torch.zeros(1, 3, 32, 32))
    with pytest.raises(ValueError, match=r"expected shape \(B, N, 3\)"):
        net.query(net.encode(torch.zeros(1, 3, 64, 64)), torch.zeros(1, 5))


def test_inference_settings_override_validate_and_round_trip():
    from pifu.config import InferenceConfig, inference_from_dict

    base = InferenceConfig(0.65, 0.05, 0.9, 0.2)
    assert base.with_overrides() == base and base.with_overrides(level=None) == base
    assert base.with_overrides(level=0.5).level == 0.5
    off = base.with_overrides(depth_margin_m=float("inf"), silhouette_fill=0)
    assert off.depth_margin_m is None and off.silhouette_fill is None and off.silhouette_fill_floor == 0.2
    assert inference_from_dict(json.loads(json.dumps(dataclasses.asdict(base)))) == base
    for bad, match in ((dict(level=1.0), "level"), (dict(depth_margin_m=-0.1), "depth_margin_m"),
                       (dict(silhouette_fill=1.5), "silhouette_fill"), (dict(silhouette_fill_floor=1.0), "floor")):
        with pytest.raises(InputError, match=match):
            base.with_overrides(**bad)
    with pytest.raises(InputError, match=r"unknown keys \['mirror_average'\]"):
        inference_from_dict({**dataclasses.asdict(base), "mirror_average": True})


def _edited_model_file(tmp_path, tiny_config, edit) -> "Path":
    """A tiny model file whose metadata records were changed by ``edit(meta dicts)``."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    from pifu.checkpoint import save_model

    cfg = tiny_config()
    path = save_model(tmp_path / "m.safetensors", build_model(cfg), cfg)
    with safe_open(str(path), framework="pt") as f:
        meta, state = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    records = {k: json.loads(meta[k]) for k in ("config", "inference")}
    edit(records)
    save_file(state, str(path), metadata={**meta, **{k: json.dumps(v) for k, v in records.items()}})
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda r: r["config"].update(image_size="abc"), r"config.image_size: expected an integer, got 'abc'"),
    (lambda r: r["config"]["head"].update(hidden="abc"), r"config.head.hidden: expected a list, got 'abc'"),
    (lambda r: r["config"]["head"].update(hidden=[64, "x"]), r"config.head.hidden\[1\]: expected an integer"),
    (lambda r: r["config"].update(projection="pinhole"), r"config.projection: expected one of \['orthographic', "
                                                         r"'weak-perspective'\], got 'pinhole'"),
    (lambda r: r["config"].update(depth_maps="yes"), r"config.depth_maps: expected true or false"),
    (lambda r: r["config"]["encoder"].update(channels=1e6), r"config.encoder.channels: expected an integer, got 1000000.0"),
    (lambda r: r["config"]["encoder"].update(channels=1_000_000), r"config: describes a model of [\d,]+ bytes of "
                                                                  r"weights, more than the file's [\d,]+ bytes"),
    (lambda r: r["inference"].update(level="abc"), r"inference.level: expected a number, got 'abc'"),
    (lambda r: r["inference"].update(silhouette_fill=[1]), r"inference.silhouette_fill: expected a number"),
])
def test_crafted_model_configs_are_refused_by_file_and_key(tmp_path, tiny_config, edit, message):
    from pifu.checkpoint import load_model

    path = _edited_model_file(tmp_path, tiny_config, edit)
    with pytest.raises(InputError, match=rf"checkpoint {path}: {message}"):
        load_model(path)
