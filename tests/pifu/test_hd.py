"""PIFuHD's levels (pifu.hd): crops keep pixel alignment, Ω is detached while the coarse
level is frozen, inputs of both levels, model files, and a tiny training of both levels
that beats the coarse level alone; the coarse level's normal-map input (pifu.config /6)."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pifu.config import EncoderConfig, HeadConfig, config_from_dict, config_to_dict, named_config, same_but_normals
from pifu.hd.config import FineConfig, PifuHDConfig, hd_config_to_dict, named_hd_config
from pifu.hd.inputs import level_inputs
from pifu.hd.model import MultiLevelIF, Window, window_coordinates
from pifu.hd.training import window_items
from pifu.model import build_model, sample_pixel_features, state_for_wider_input
from pifu.normals import NormalNetConfig
from recon.errors import InputError


def _tiny_hd(coarse, normals: bool = False, omega: bool = True, residual: bool = True) -> PifuHDConfig:
    coarse = dataclasses.replace(coarse, normal_maps=normals)
    cfg = PifuHDConfig(
        name="tiny", coarse=coarse,
        fine=FineConfig(image_size=2 * coarse.image_size,
                        encoder=EncoderConfig(stacks=1, depth=1, channels=16, stem_channels=8, downsample=2, groups=2),
                        head=HeadConfig(hidden=(32, 16), skip_layers=(1,)), omega=omega, normal_maps=normals,
                        residual=residual),
        omega_layer=1,
        normal_net=NormalNetConfig(base_channels=4, downsamplings=2, res_blocks=1, max_channels=8) if normals else None)
    cfg.validate()
    return cfg


def test_a_window_reads_the_same_pixel_as_the_whole_image():
    """A point that projects to pixel (u, v) of the whole fine image reads, through
    window_coordinates, the same value from the window's pixels as from the image's."""
    g = torch.Generator().manual_seed(0)
    full, size = 64, 24
    image = torch.rand(2, 5, full, full, generator=g)
    origin = torch.tensor([[8, 16], [36, 4]])
    crops = torch.stack([image[b, :, y:y + size, x:x + size] for b, (x, y) in enumerate(origin.tolist())])
    # points inside each window, anywhere within a pixel (bilinear: both reads must agree exactly)
    px = origin[:, None, :] + 0.5 + torch.rand(2, 50, 2, generator=g) * (size - 1)
    xy = px * (2 / full) - 1
    whole = sample_pixel_features(image, xy)
    windowed = sample_pixel_features(crops, window_coordinates(xy, Window(origin, size, full)))
    torch.testing.assert_close(windowed, whole)
    # pixel centres map to pixel centres: pixel (x0 + i) of the image is pixel i of the window
    centre = (origin[:, None, :].float() + 0.5) * (2 / full) - 1
    torch.testing.assert_close(window_coordinates(centre, Window(origin, size, full)),
                               torch.full((2, 1, 2), 1 / size - 1))


def test_training_windows_sit_on_the_encoders_grid_and_hold_their_points():
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform(-1, 1, (4000, 2)), rng.uniform(-1, 1, (4000, 1))], 1).astype(np.float32)
    lab = rng.random(4000) < 0.5
    for _ in range(20):
        origin, p, lb = window_items(pts, lab, 128, 48, 8, 300, rng)
        assert origin.shape == (2,) and (origin % 8 == 0).all() and (origin >= 0).all() and (origin + 48 <= 128).all()
        px = (p[:, :2] + 1) * 64
        assert len(p) == len(lb) == 300 and ((px >= origin) & (px < origin + 48)).all()
    origin, p, _ = window_items(pts, lab, 128, 128, 8, 100, rng)  # the whole image: no window
    assert (origin == 0).all() and len(p) == 100


def test_omega_is_detached_while_the_coarse_level_is_frozen(tiny_config):
    """No gradient reaches the coarse level (nor the normal net) while Ω is detached;
    end to end, the coarse level's parameters get gradients too."""
    torch.manual_seed(0)
    cfg = _tiny_hd(tiny_config(), normals=True)
    model = MultiLevelIF(cfg)
    img = torch.rand(2, 3, 128, 128) * 2 - 1
    mask = torch.zeros(2, 128, 128, dtype=torch.bool)
    mask[:, 20:110, 40:90] = True
    pts = torch.rand(2, 64, 3) * 2 - 1
    for end_to_end in (False, True):
        model.zero_grad(set_to_none=True)
        model.detach_omega = not end_to_end
        c, f = level_inputs(cfg, img, mask, normal_net=model.normal_net)
        fine, coarse, _ = model(c, f, pts)
        loss = fine.square().mean() + sum(x.square().mean() for x in coarse)
        loss.backward()
        coarse_grads = [p.grad for p in model.coarse.parameters()]
        assert all(p.grad is not None for p in model.fine_head.parameters())
        assert all(p.grad is None for p in model.normal_net.parameters())
        if end_to_end:
            assert any(g is not None and g.abs().sum() > 0 for g in coarse_grads)
        else:
            assert all(g is None for g in coarse_grads)
            assert set(map(id, model.trainable_parameters())) == \
                set(map(id, [*model.fine_encoder.parameters(), *model.fine_head.parameters()]))


def test_a_residual_fine_level_starts_as_the_coarse_one(tiny_config):
    """With ``fine.residual`` both levels start as the coarse level's occupancy, whatever
    the fine features; without it the fine MLP's own output is all there is."""
    torch.manual_seed(0)
    img = torch.rand(1, 3, 128, 128) * 2 - 1
    mask = torch.ones(1, 128, 128, dtype=torch.bool)
    pts = torch.rand(1, 200, 3) * 2 - 1
    for residual in (True, False):
        cfg = _tiny_hd(tiny_config(), residual=residual)
        model = MultiLevelIF(cfg).eval()
        with torch.no_grad():
            fine, coarse = model.query_levels(model.encode(*level_inputs(cfg, img, mask)), pts)
            direct = model.coarse.query(model.coarse.encode(level_inputs(cfg, img, mask)[0]), pts)
        torch.testing.assert_close(coarse, direct)
        if residual:
            torch.testing.assert_close(fine, coarse)
        else:
            assert (fine - coarse).abs().max() > 1e-3


def test_level_inputs_box_filter_the_crop_and_upsample_the_normals(tiny_config):
    cfg = _tiny_hd(tiny_config(), normals=True)
    img = torch.rand(1, 3, 128, 128) * 2 - 1
    mask = torch.ones(1, 128, 128, dtype=torch.bool)
    normals = torch.nn.functional.normalize(torch.randn(1, 6, 64, 64).unflatten(1, (2, 3)), dim=2).flatten(1, 2)
    c, f = level_inputs(cfg, img, mask, normals=normals)
    assert c.shape == (1, 9, 64, 64) and f.shape == (1, 9, 128, 128)
    torch.testing.assert_close(c[0, :3, 5, 7], img[0, :, 10:12, 14:16].mean((1, 2)))
    torch.testing.assert_close(c[:, 3:], normals)
    # a normal map constant over a region stays that constant, upsampled, inside it
    const = torch.zeros(1, 6, 64, 64)
    const[:, 2] = -1
    const[:, 5] = 1
    _, f = level_inputs(cfg, img, mask, normals=const)
    torch.testing.assert_close(f[:, 3:], torch.nn.functional.interpolate(const, size=(128, 128)))
    with pytest.raises(ValueError, match=r"normals: expected shape \(1, 6, 64, 64\)"):
        level_inputs(cfg, img, mask, normals=torch.zeros(1, 6, 128, 128))
    with pytest.raises(ValueError, match="normal net or the normals"):
        level_inputs(cfg, img, mask)


def test_a_wider_input_starts_as_the_rgb_model(tiny_config):
    """state_for_wider_input: the model with normal maps, started from an RGB-only one,
    is that model's function whatever the normals say."""
    torch.manual_seed(0)
    rgb_cfg = tiny_config()
    wide_cfg = dataclasses.replace(rgb_cfg, normal_maps=True)
    assert same_but_normals(rgb_cfg, dataclasses.replace(wide_cfg, name="other"))
    assert not same_but_normals(rgb_cfg, dataclasses.replace(wide_cfg, image_size=128))
    narrow, wide = build_model(rgb_cfg).eval(), build_model(wide_cfg).eval()
    wide.load_state_dict(state_for_wider_input(narrow.state_dict(), wide))
    img = torch.rand(1, 3, 64, 64) * 2 - 1
    pts = torch.rand(1, 100, 3) * 2 - 1
    with torch.no_grad():
        ref = narrow.query(narrow.encode(img), pts)
        out = wide.query(wide.encode(torch.cat([img, torch.randn(1, 6, 64, 64)], 1)), pts)
    torch.testing.assert_close(out, ref)
    with pytest.raises(ValueError, match="images: expected shape \\(B, 9, 64, 64\\)"):
        wide.encode(img)


def test_config_format_5_reads_as_an_rgb_only_model():
    d = config_to_dict(named_config("small"))
    d["format"] = "recon-pifu-config/5"
    del d["normal_maps"]
    cfg = config_from_dict(d)
    assert not cfg.normal_maps and cfg.in_channels == 3
    assert named_config("small-normals").in_channels == 9
    d["format"] = "recon-pifu-config/4"
    with pytest.raises(InputError, match="expected format 'recon-pifu-config/7'"):
        config_from_dict(d)


def test_named_hd_configs_validate_and_refuse_bad_sizes():
    small = named_hd_config("small")
    assert small.fine.image_size == 2 * small.coarse.image_size and small.normal_maps
    assert small.fine_feature_dim == 32 + 64
    alone = named_hd_config("small-fine-alone")
    assert alone.fine_feature_dim == 32 + 13 and not alone.fine.residual and small.fine.residual
    assert not named_hd_config("small-no-normals").normal_maps
    with pytest.raises(InputError, match="fine.image_size: expected a multiple"):
        dataclasses.replace(small, fine=dataclasses.replace(small.fine, image_size=300)).validate()
    with pytest.raises(InputError, match="omega_layer"):
        dataclasses.replace(small, omega_layer=3).validate()
    with pytest.raises(InputError, match="normal_net"):
        dataclasses.replace(small, normal_net=None).validate()
    with pytest.raises(InputError, match="config: expected one of"):
        named_hd_config("huge")


def _hd_cfg(data, out, coarse, model_config, **kw):
    from pifu.data import AugmentConfig, SamplingConfig
    from pifu.hd.train_config import HDTrainConfig
    from recon.train import TrainerConfig

    trainer_keys = set(TrainerConfig.__dataclass_fields__)
    trainer = dict(output=out, steps=200, batch_size=4, val_every=200, checkpoint_every=200, log_every=50,
                   progress=False, threads=1)
    trainer.update({k: v for k, v in kw.items() if k in trainer_keys})
    base = dict(data=data, trainer=TrainerConfig(**trainer), coarse=coarse, model_config=model_config, lr=3e-3,
                val_scans=0, lr_decay_at=(0.8,), crop_size=64,
                sampling=SamplingConfig(points_per_view=1024, sigmas_m=(0.05,), cache_points=20_000),
                augment=AugmentConfig.none())
    base.update({k: v for k, v in kw.items() if k not in trainer_keys})
    return HDTrainConfig(**base)


def test_both_levels_beat_the_coarse_level_alone_on_one_scan(tiny_set, tiny_config, tmp_path):
    """A briefly trained coarse level, then the fine level over it (coarse frozen, on
    windows): on that scan's sample points the two levels score a higher IoU than the
    coarse level; the model file loads back as pifu.load's PIFuHD reconstructor and
    digitizes a view of the set into a mesh."""
    import pifu

    from tests.pifu.test_train import _cfg

    coarse_cfg = tmp_path / "coarse.json"
    coarse_cfg.write_text(json.dumps(config_to_dict(tiny_config())))
    pifu.train(_cfg(tiny_set, tmp_path / "coarse", coarse_cfg, steps=60, val_every=60, checkpoint_every=60))
    hd_file = tmp_path / "hd.json"
    hd_file.write_text(json.dumps(hd_config_to_dict(_tiny_hd(tiny_config()))))
    coarse = tmp_path / "coarse" / "model.safetensors"
    scores = pifu.hd.train(_hd_cfg(tiny_set, tmp_path / "hd", coarse, hd_file, crop_size=0, lr=5e-3, steps=300,
                                   val_every=300, checkpoint_every=300))
    assert scores["iou"] > scores["coarse_iou"] + 0.02 and scores["loss"] < scores["coarse_loss"], scores
    rec = pifu.load(tmp_path / "hd" / "model.safetensors")
    assert type(rec).__name__ == "HDReconstructor" and rec.info["step"] == 300
    view = sorted((tiny_set / "stick_000" / "views").iterdir())[0]
    from recon.camera import load_camera
    from recon.extract import ExtractConfig

    result = rec.digitize(view / "rgb_128.png", view / "mask_128.png", load_camera(view / "camera_128.json"),
                          extract=ExtractConfig(resolution=64, progress=False), colors=False)
    assert len(result.mesh.faces) > 0
    # on windows and end to end: both levels' losses
    pifu.hd.train(_hd_cfg(tiny_set, tmp_path / "e2e", coarse, hd_file, crop_size=64, end_to_end=True, steps=2,
                          val_every=2, checkpoint_every=2, log_every=1))
    log = [json.loads(line) for line in (tmp_path / "e2e" / "metrics.jsonl").read_text().splitlines()]
    assert all("coarse_loss" in r and "fine_loss" in r for r in log if r["event"] == "train")
    # views smaller than the fine level are refused (upsampled, they would teach it blur)
    big = _tiny_hd(dataclasses.replace(tiny_config(), image_size=128))
    hd_big = tmp_path / "big.json"
    hd_big.write_text(json.dumps(hd_config_to_dict(big)))
    big_coarse = tmp_path / "big_coarse.json"
    big_coarse.write_text(json.dumps(config_to_dict(big.coarse)))
    pifu.train(_cfg(tiny_set, tmp_path / "coarse128", big_coarse, steps=1, val_every=1, checkpoint_every=1))
    with pytest.raises(InputError, match="rendered at 128 px, below the fine level's 256"):
        pifu.hd.train(_hd_cfg(tiny_set, tmp_path / "big", tmp_path / "coarse128" / "model.safetensors", hd_big))
    # a coarse level that does not fit the config is refused by name
    with pytest.raises(InputError, match="coarse"):
        pifu.hd.train(_hd_cfg(tiny_set, tmp_path / "bad", tmp_path / "missing.safetensors", hd_file))


EXAMPLE = Path(__file__).parents[2] / "examples" / "digitize"


def test_the_shipped_pifuhd_model_digitizes_the_shipped_example(tmp_path):
    """`recon digitize --method pifuhd` with the shipped two-level model: a watertight
    mesh in the camera's world frame, close to the example's GT scan, with the model
    file's calibrated settings and the normal net it bundles."""
    from dataclasses import asdict

    from eval.metrics import EvalConfig, evaluate_meshes
    from pifu.hd import SHIPPED_CHECKPOINT, load
    from recon.cli import main
    from recon.io import read_mesh

    assert SHIPPED_CHECKPOINT.is_file()
    out = tmp_path / "person.ply"
    assert main(["digitize", str(EXAMPLE / "rgb.png"), "--mask", str(EXAMPLE / "mask.png"), "--camera",
                 str(EXAMPLE / "camera.json"), "--method", "pifuhd", "-o", str(out), "--resolution", "128",
                 "--stats", str(tmp_path / "s.json")]) == 0
    mesh = read_mesh(out)
    assert mesh.is_watertight and mesh.volume > 0
    record = json.loads((tmp_path / "s.json").read_text())
    shipped = load()
    assert record["method"] == "pifuhd" and record["inference"] == asdict(shipped.inference)
    assert shipped.normal_net is not None  # the file bundles the normal net it was trained on
    m = evaluate_meshes(mesh, read_mesh(EXAMPLE / "scan.ply"), EvalConfig(normal=False, iou=False, samples=20_000))
    assert m.chamfer_cm < HD_CHAMFER_BOUND_CM, m.chamfer_cm


#: The shipped PIFuHD (level 0.55, depth margin 5 cm, no fill; calibrated on the two
#: validation scans) measured 3.86 cm on the shipped example at 128^3 (the single level:
#: 3.20 cm on this view; over the 80 held-out views see docs/BENCHMARKS.md); the bound
#: leaves room for floating-point differences between machines, and a wrong frame or
#: broken weights land far above it.
HD_CHAMFER_BOUND_CM = 4.6
