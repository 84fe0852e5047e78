"""Digitizing: input handling (RGB+mask, RGBA, plain RGB via GrabCut, grayscale, 16-bit,
too large, bad files), frames, and the shipped checkpoint on the shipped example."""

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from pifu.checkpoint import save_model
from pifu.digitize import Reconstructor, prepare_image
from pifu.image import grabcut_mask, load_subject
from pifu.model import build_model
from recon.camera import load_camera
from recon.errors import InputError

EXAMPLE = Path(__file__).parents[2] / "examples" / "digitize"


def _person_image(h=120, w=90, channels=3, dtype=np.uint8):
    """A bright capsule-ish figure on a dark, textured background; its true mask."""
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((xx - w / 2) ** 2 / (0.18 * w) ** 2 + (yy - h / 2) ** 2 / (0.4 * h) ** 2) < 1
    rng = np.random.default_rng(0)
    img = np.where(mask[..., None], [0.85, 0.6, 0.5], [0.1, 0.2, 0.15]) + rng.normal(0, 0.02, (h, w, 3))
    img = np.clip(img, 0, 1)
    full = 255 if dtype == np.uint8 else 65535
    out = (img * full + 0.5).astype(dtype)
    if channels == 1:
        out = out.mean(2).astype(dtype)
    return out, mask


def _write(path, arr):
    if arr.ndim == 3 and arr.shape[2] >= 3:
        arr = np.concatenate([arr[..., 2::-1], arr[..., 3:]], 2)  # RGB(A) -> BGR(A)
    assert cv2.imwrite(str(path), arr)
    return path


@pytest.fixture()
def tiny_model_file(tmp_path, tiny_config):
    cfg = tiny_config()
    return save_model(tmp_path / "tiny.safetensors", build_model(cfg), cfg, {"step": 0})


def test_mask_sources(tmp_path):
    img, mask = _person_image()
    _write(tmp_path / "rgb.png", img)
    _write(tmp_path / "mask.png", mask.astype(np.uint8) * 255)
    a = load_subject(tmp_path / "rgb.png", tmp_path / "mask.png")
    assert a.mask_source == "file" and (a.mask == mask).all()
    rgba = np.concatenate([img, mask[..., None].astype(np.uint8) * 255], 2)
    b = load_subject(_write(tmp_path / "rgba.png", rgba))
    assert b.mask_source == "alpha" and (b.mask == mask).all()
    np.testing.assert_allclose(b.rgb, a.rgb)
    c = load_subject(tmp_path / "rgb.png")  # no mask: GrabCut
    assert c.mask_source == "grabcut" and any("GrabCut seeded by the smooth backdrop" in n for n in c.notes)
    assert c.segmentation["seed"] == "smooth backdrop" and a.segmentation is None
    c_box = load_subject(tmp_path / "rgb.png", segmentation_seed="box")
    assert c_box.segmentation == {"seed": "box", "backdrop_explained": None, "threshold": None}
    assert any("seeded by a centred box" in n for n in c_box.notes)
    with pytest.raises(InputError, match="segmentation seed: expected one of background, box, got 'magic'"):
        load_subject(tmp_path / "rgb.png", segmentation_seed="magic")
    iou = (c.mask & mask).sum() / (c.mask | mask).sum()
    assert iou > 0.8
    d = load_subject(tmp_path / "rgb.png", mask.astype(np.float32) * 0.9)  # an array: > 0.5 is the subject
    assert d.mask_source == "array" and (d.mask == mask).all()
    with pytest.raises(InputError, match=r"mask array: expected the image's size, shape \(120, 90\)"):
        load_subject(tmp_path / "rgb.png", mask[:, :45])
    with pytest.raises(InputError, match="mask array: expected bool or numbers"):
        load_subject(tmp_path / "rgb.png", np.full(mask.shape, "x"))
    with pytest.raises(InputError, match="no person found: the mask array is empty"):
        load_subject(tmp_path / "rgb.png", np.zeros_like(mask))


def test_grabcut_gives_one_mask_per_image():
    """GrabCut starts from a random k-means split; on this noisy figure over a gradient the
    mask depends on OpenCV's generator, which the fallback reseeds: one image, one mask."""
    h, w = 120, 90
    yy, xx = np.mgrid[0:h, 0:w]
    rng = np.random.default_rng(1)
    figure = ((xx - w / 2) ** 2 / (0.18 * w) ** 2 + (yy - h / 2) ** 2 / (0.4 * h) ** 2) < 1
    background = np.stack([0.2 + 0.6 * xx / w, 0.3 + 0.4 * yy / h, 0.8 - 0.5 * xx / w], -1)
    img = np.where(figure[..., None], rng.uniform(0, 1, (h, w, 3)), background) + rng.normal(0, 0.05, (h, w, 3))
    img = np.clip(img, 0, 1).astype(np.float32)
    masks = []
    for seed in (0, 1, 2, 3):
        cv2.setRNGSeed(seed)  # whatever ran before
        masks.append(grabcut_mask(img))
    assert all((m == masks[0]).all() for m in masks)
    assert (masks[0] & figure).sum() / (masks[0] | figure).sum() > 0.8


def test_grayscale_and_16_bit_images(tmp_path):
    img16, mask = _person_image(dtype=np.uint16)
    x = load_subject(_write(tmp_path / "deep.png", img16), _write(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    img8, _ = _person_image()
    y = load_subject(_write(tmp_path / "rgb.png", img8), tmp_path / "m.png")
    np.testing.assert_allclose(x.rgb, y.rgb, atol=1 / 255)  # 16-bit scaled to [0, 1] like 8-bit
    g = load_subject(_write(tmp_path / "grey.png", _person_image(channels=1)[0]), tmp_path / "m.png")
    assert g.rgb.shape == (120, 90, 3) and np.allclose(g.rgb[..., 0], g.rgb[..., 2])


def test_bad_images_and_masks_are_named(tmp_path):
    img, mask = _person_image()
    _write(tmp_path / "rgb.png", img)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(InputError, match=r"broken.png: not a readable image"):
        load_subject(tmp_path / "broken.png")
    with pytest.raises(InputError, match="no such file"):
        load_subject(tmp_path / "missing.png")
    _write(tmp_path / "small_mask.png", np.full((60, 45), 255, np.uint8))
    with pytest.raises(InputError, match=r"expected the image's size 90x120, got 45x60"):
        load_subject(tmp_path / "rgb.png", tmp_path / "small_mask.png")
    _write(tmp_path / "empty_mask.png", np.zeros((120, 90), np.uint8))
    with pytest.raises(InputError, match="no person found"):
        load_subject(tmp_path / "rgb.png", tmp_path / "empty_mask.png")


def test_too_large_image_is_downscaled_with_a_note(tmp_path):
    img, mask = _person_image(h=400, w=300)
    _write(tmp_path / "big.png", img)
    _write(tmp_path / "big_mask.png", mask.astype(np.uint8) * 255)
    with pytest.warns(UserWarning, match="downscaled"):
        s = load_subject(tmp_path / "big.png", tmp_path / "big_mask.png", max_side=200)
    assert s.rgb.shape[:2] == (200, 150) and s.mask.shape == (200, 150) and s.original_size == (300, 400)


def test_frames_with_and_without_camera(tmp_path, tiny_model_file):
    """Without a camera the mesh is in the image's orthographic frame at the documented
    scale; with a (downscaled-image) camera it lands in that camera's world frame."""
    from pifu import load

    rec = load(tiny_model_file)
    img, mask = _person_image()
    s = load_subject(_write(tmp_path / "rgb.png", img), _write(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    p = prepare_image(s, rec.config, subject_size_m=1.7)
    lo, hi = p.frame.camera_bounds()
    ys = np.nonzero(mask)[0]
    tall = (ys.max() + 1 - ys.min()) / p.full_frame.scale
    assert tall == pytest.approx(1.7)
    # the cube spans margin x the subject, centred on the mask box, about the plane z = 0
    assert hi[1] - lo[1] == pytest.approx(rec.config.margin * 1.7)
    assert (lo[2] + hi[2]) / 2 == pytest.approx(0.0)
    assert rec.field(p).bounds.lo == pytest.approx(tuple(lo))


@pytest.mark.parametrize("quantiles", [(), (0.1, 0.5, 0.9)])
def test_depth_carving_zeroes_occupancy_outside_the_predicted_interval(tmp_path, tiny_config, quantiles):
    """With a depth margin, the field is the uncarved field between the predicted front
    depth minus the margin and the back depth plus it, and zero outside (with depth
    quantiles: the lowest front and the highest back map); a model without depth maps
    refuses a margin, and inf means no carving."""
    import dataclasses

    import torch

    from pifu import load
    from pifu.digitize import PifuField

    cfg = dataclasses.replace(tiny_config(), depth_maps=True, depth_quantiles=quantiles)
    rec = load(save_model(tmp_path / "d.safetensors", build_model(cfg), cfg, {"step": 0}))
    img, mask = _person_image()
    s = load_subject(_write(tmp_path / "rgb.png", img), _write(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    p = prepare_image(s, rec.config, subject_size_m=1.7)
    maps = rec.field(p).maps
    c = cfg.encoder.channels
    # known front and back depths (normalised): the interval -0.2 to 0.3
    fronts, backs = ((-0.2,), (0.3,)) if not quantiles else ((-0.1, -0.2, -0.15), (0.2, 0.3, 0.25))
    for j, (f, b) in enumerate(zip(fronts, backs)):
        maps[-1][:, c + j], maps[-1][:, c + len(fronts) + j] = f, b
    plain = PifuField(rec.model, maps, p.frame, 0.5)
    margin_m = 0.1
    carved = PifuField(rec.model, maps, p.frame, 0.5, depth_margin_m=margin_m)
    a, b = p.frame.normalization()
    # a ray through the image centre, every depth of the cube, in camera metres
    zn = torch.linspace(-0.99, 0.99, 199)
    n = torch.stack([torch.zeros_like(zn), torch.zeros_like(zn), zn], 1).double()
    pts = ((n - torch.from_numpy(b)) / torch.from_numpy(a)).float()
    full, cut = plain(pts), carved(pts)
    m_n = margin_m * a[2]
    inside = (zn >= -0.2 - m_n + 1e-4) & (zn <= 0.3 + m_n - 1e-4)
    outside = (zn < -0.2 - m_n - 1e-4) | (zn > 0.3 + m_n + 1e-4)
    assert inside.any() and outside.any()
    torch.testing.assert_close(cut[inside], full[inside])
    assert (cut[outside] == 0).all() and (full[outside] > 0).all()
    assert carved.depth_margin_m == margin_m and plain.depth_margin_m is None
    assert PifuField(rec.model, maps, p.frame, 0.5, depth_margin_m=float("inf")).depth_margin_m is None
    with pytest.raises(InputError, match="depth_margin_m"):
        PifuField(rec.model, maps, p.frame, 0.5, depth_margin_m=-0.1)
    flat = load(save_model(tmp_path / "f.safetensors", build_model(tiny_config()), tiny_config(), {"step": 0}))
    with pytest.raises(InputError, match="no depth maps"):
        flat.field(prepare_image(s, flat.config, subject_size_m=1.7), depth_margin_m=0.1)


def test_mirror_average_is_the_mean_of_the_image_and_its_mirror(tmp_path, tiny_config):
    """With ``mirror_average`` the field at a point is the mean of the image's occupancy
    there and the mirror image's at the mirrored point, carved by the mean of both depth
    maps; so digitizing the mirror image gives the mirrored field exactly (pixel i of
    the mirror is pixel S - 1 - i). Maps of the wrong batch are refused."""
    import dataclasses

    import torch

    from pifu import load
    from pifu.digitize import PifuField

    cfg = dataclasses.replace(tiny_config(), depth_maps=True)
    torch.manual_seed(3)
    model = build_model(cfg)
    with torch.no_grad():  # a depth head that says something (it starts constant)
        model.depth_head.out.weight.normal_(0, 0.05)
    rec = load(save_model(tmp_path / "d.safetensors", model, cfg, {"step": 0}))
    img, mask = _person_image()
    img = img.copy()
    img[:, : img.shape[1] // 2] //= 2  # not left-right symmetric
    s = load_subject(_write(tmp_path / "rgb.png", img), _write(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    p = prepare_image(s, rec.config, subject_size_m=1.7)
    q = dataclasses.replace(p, image=p.image.flip(-1), mask=p.mask[:, ::-1].copy())
    g = torch.Generator().manual_seed(0)
    n = torch.rand(4000, 3, generator=g) * 1.9 - 0.95
    flip = torch.tensor([-1.0, 1.0, 1.0])
    one, mirror_one = rec.field(p, depth_margin_m=float("inf")), rec.field(q, depth_margin_m=float("inf"))
    both = rec.field(p, depth_margin_m=float("inf"), mirror_average=True)
    assert both.mirror_average and not one.mirror_average
    ref = 0.5 * (one.normalized_occupancy(n) + mirror_one.normalized_occupancy(n * flip))
    torch.testing.assert_close(both.normalized_occupancy(n), ref)
    assert (one.normalized_occupancy(n) - ref).abs().max() > 1e-3  # the mirror says something else
    # carved by the mean depths: the mirror image's field is the mirrored field
    margin = 0.02
    carved = rec.field(p, depth_margin_m=margin, mirror_average=True)
    carved_q = rec.field(q, depth_margin_m=margin, mirror_average=True)
    torch.testing.assert_close(carved.normalized_occupancy(n), carved_q.normalized_occupancy(n * flip))
    c = cfg.encoder.channels
    front = 0.5 * (one.maps[-1][0, c] + mirror_one.maps[-1][0, c].flip(-1))
    back = 0.5 * (one.maps[-1][0, c + 1] + mirror_one.maps[-1][0, c + 1].flip(-1))
    xy = n[None, :, :2]
    fb = torch.nn.functional.grid_sample(torch.stack([front, back])[None], xy[:, :, None], align_corners=False)[0, :, :, 0]
    m_n = margin * float(p.frame.normalization()[0][2])
    keep = (n[:, 2] >= fb[0] - m_n) & (n[:, 2] <= fb[1] + m_n)
    assert keep.any() and (~keep).any()
    torch.testing.assert_close(carved.normalized_occupancy(n), torch.where(keep, ref, torch.zeros_like(ref)))
    # the fill reads the same mean: filled with the mirror, the mirror image's field is mirrored too
    filled = rec.field(p, depth_margin_m=margin, silhouette_fill=0.9, mirror_average=True)
    filled_q = rec.field(q, depth_margin_m=margin, silhouette_fill=0.9, mirror_average=True)
    assert filled.fill_stats["filled_rays"] > 0
    assert filled.fill_stats["filled_rays"] == filled_q.fill_stats["filled_rays"]
    with pytest.raises(ValueError, match="mirror_average"):
        PifuField(rec.model, one.maps, p.frame, 0.5, mirror_average=True)


def test_silhouette_fill_lifts_every_masked_ray_to_the_level(tmp_path, tiny_model_file):
    """With a fill fraction f, every ray through the mask whose maximum stays below
    level / f is scaled so that its maximum reaches the level (its profile keeps its
    shape); rays that reach level / f and points outside the mask keep their values."""
    import torch

    from pifu import load
    from pifu.digitize import FILL_GRID, PifuField

    rec = load(tiny_model_file)
    img, mask = _person_image()
    s = load_subject(_write(tmp_path / "rgb.png", img), _write(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    p = prepare_image(s, rec.config, subject_size_m=1.7)
    maps = rec.field(p).maps
    a, b = (torch.from_numpy(v) for v in p.frame.normalization())
    xy, zs = PifuField.fill_grid()

    @torch.no_grad()
    def rays(field, pixels):  # (K, 2) fill-grid indices (row, col) -> (K, FILL_DEPTHS) field values
        n = torch.stack([xy[pixels[:, 1]][:, None].expand(-1, len(zs)), xy[pixels[:, 0]][:, None].expand(-1, len(zs)),
                         zs[None].expand(len(pixels), -1)], -1).reshape(-1, 3).double()
        return field(((n - b) / a).float()).reshape(len(pixels), len(zs))

    # fill-grid pixels well inside the mask (its pixel and their neighbours are inside),
    # and one far outside (a corner of the crop)
    from scipy.ndimage import binary_erosion

    S = p.mask.shape[0]
    px = ((xy.numpy() + 1) / 2 * S).astype(int)
    rows, cols = np.nonzero(binary_erosion(p.mask)[np.ix_(px, px)])
    inside = torch.from_numpy(np.stack([rows, cols], 1)[::7])
    assert len(inside) > 20 and len(xy) == FILL_GRID
    plain = PifuField(rec.model, maps, p.frame, 0.5)
    ray_max = rays(plain, inside).max(1).values
    fill = 0.9
    level = float(ray_max.median()) * fill  # half the rays below level / fill, half above
    filled = PifuField(rec.model, maps, p.frame, level, mask=p.mask, silhouette_fill=fill)
    before, after = rays(plain, inside), rays(filled, inside)
    low = ray_max < level / fill
    assert 0 < low.sum() < len(low)
    torch.testing.assert_close(after[~low], before[~low])
    assert (after[low].max(1).values >= level - 1e-5).all()
    torch.testing.assert_close(after[low] / after[low].max(1, keepdim=True).values,
                               before[low] / before[low].max(1, keepdim=True).values)
    corner = torch.tensor([[0, 0]])
    torch.testing.assert_close(rays(filled, corner), rays(plain, corner))
    assert 0 < filled.fill_stats["filled_rays"] < filled.fill_stats["mask_rays"]
    # a floor: the low rays whose maximum does not exceed it are left as they are (the
    # mask is taken to be wrong there); the others are lifted as before
    floor = float(ray_max[low].median())
    floored = PifuField(rec.model, maps, p.frame, level, mask=p.mask, silhouette_fill=fill,
                        silhouette_fill_floor=floor)
    kept = low & (ray_max <= floor)
    assert 0 < kept.sum() < low.sum()
    after_floor = rays(floored, inside)
    torch.testing.assert_close(after_floor[kept], before[kept])
    torch.testing.assert_close(after_floor[low & ~kept], after[low & ~kept])
    torch.testing.assert_close(after_floor[~low], before[~low])
    assert floored.fill_stats["below_floor_rays"] > 0
    assert floored.fill_stats["filled_rays"] + floored.fill_stats["below_floor_rays"] == filled.fill_stats["filled_rays"]
    with pytest.raises(InputError, match="silhouette_fill_floor"):
        PifuField(rec.model, maps, p.frame, level, mask=p.mask, silhouette_fill=fill, silhouette_fill_floor=1.0)
    assert PifuField(rec.model, maps, p.frame, level, mask=p.mask, silhouette_fill=0).silhouette_fill is None
    with pytest.raises(InputError, match="silhouette_fill"):
        PifuField(rec.model, maps, p.frame, level, mask=p.mask, silhouette_fill=1.5)
    # with carving, the fill queries only the samples inside the carving interval: the
    # same gain as querying every sample (the reference)
    import dataclasses

    cfg = dataclasses.replace(rec.config, depth_maps=True, depth_quantiles=(0.25, 0.75))
    deep = load(save_model(tmp_path / "d.safetensors", build_model(cfg), cfg, {"step": 0}))
    dmaps = deep.field(prepare_image(s, deep.config, subject_size_m=1.7)).maps
    c = cfg.encoder.channels
    # a slab of the cube, -0.2 to 0.1 (the outer of two quantile maps a side): most samples are carved
    dmaps[-1][:, c], dmaps[-1][:, c + 1], dmaps[-1][:, c + 2], dmaps[-1][:, c + 3] = -0.2, -0.1, 0.0, 0.1
    carved = PifuField(deep.model, dmaps, p.frame, 0.9, 0.05, mask=p.mask, silhouette_fill=fill)
    assert carved.fill_stats["filled_rays"] > 0
    torch.testing.assert_close(carved._gain, carved._fill_gain(p.mask, fill, skip_carved=False))
    inside_rays, ray_max_carved = carved.ray_maxima(p.mask)
    torch.testing.assert_close(ray_max_carved, carved.ray_maxima(p.mask, skip_carved=False)[1])
    assert (ray_max_carved[~inside_rays] == 0).all()
    with pytest.raises(InputError, match="mask"):
        PifuField(rec.model, maps, p.frame, level, silhouette_fill=0.9)


def test_shipped_checkpoint_digitizes_the_shipped_example(tmp_path):
    """`recon digitize` with the shipped model on the shipped image: a watertight mesh
    in the camera's world frame, close to the GT scan."""
    from eval.metrics import EvalConfig, evaluate_meshes
    from recon.cli import main
    from recon.io import read_mesh

    out = tmp_path / "person.ply"
    rc = main(["digitize", str(EXAMPLE / "rgb.png"), "--mask", str(EXAMPLE / "mask.png"), "--camera",
               str(EXAMPLE / "camera.json"), "-o", str(out), "--resolution", "128", "--stats", str(tmp_path / "s.json")])
    assert rc == 0
    mesh = read_mesh(out)
    assert mesh.is_watertight and mesh.volume > 0
    record = json.loads((tmp_path / "s.json").read_text())
    assert record["mask_source"] == "file"
    # the checkpoint's calibrated settings reach the field, and a fill says what it did
    from pifu import load_reconstructor

    shipped = load_reconstructor()
    assert (record["level"], record["depth_margin_m"], record["silhouette_fill"], record["silhouette_fill_floor"]) == (
        shipped.level, shipped.depth_margin_m, shipped.silhouette_fill, shipped.silhouette_fill_floor)
    if shipped.silhouette_fill is not None:
        assert 0 < record["fill"]["filled_rays"] < record["fill"]["mask_rays"]
    m = evaluate_meshes(mesh, read_mesh(EXAMPLE / "scan.ply"), EvalConfig(normal=False, iou=False, samples=20_000))
    assert m.chamfer_cm < CHAMFER_BOUND_CM, m.chamfer_cm


#: The shipped model (stage 8: level 0.65, depth margin 5 cm, silhouette fill 0.9, fill
#: floor 0.2) measured 3.20 cm on the shipped example at 128^3 (docs/PIFU.md; stage 7
#: without the floor 3.21 cm, stage 6 without the fill 3.18 cm, stage 4 3.05 cm: this
#: view is one that carving makes worse); the bound
#: leaves room for floating-point differences between machines. A wrong frame (a flipped
#: or misplaced camera), broken weights or a lost calibration (4.34 cm at level 0.5
#: without carving or fill) land above it.
CHAMFER_BOUND_CM = 4.0


def test_cli_rejects_bad_input_with_a_message(tmp_path, tiny_model_file, capsys):
    from recon.cli import main

    img, mask = _person_image()
    _write(tmp_path / "rgb.png", img)
    _write(tmp_path / "empty.png", np.zeros(mask.shape, np.uint8))
    ck = ["--checkpoint", str(tiny_model_file)]
    assert main(["digitize", str(tmp_path / "nope.png"), "-o", str(tmp_path / "a.ply"), *ck]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["digitize", str(tmp_path / "rgb.png"), "--mask", str(tmp_path / "empty.png"),
                 "-o", str(tmp_path / "a.ply"), *ck]) == 2
    assert "no person found" in capsys.readouterr().err
    (tmp_path / "taken.ply").write_text("keep me")
    assert main(["digitize", str(tmp_path / "rgb.png"), "-o", str(tmp_path / "taken.ply"), *ck]) == 2
    assert (tmp_path / "taken.ply").read_text() == "keep me"  # never overwritten without --force
    assert main(["digitize", str(tmp_path / "rgb.png"), "-o", str(tmp_path / "a.ply"),
                 "--checkpoint", str(tmp_path / "rgb.png")]) == 2
    assert "not a readable safetensors" in capsys.readouterr().err


def test_cli_digitizes_a_folder(tmp_path):
    """A folder of images in one call, masks matched by name; the shipped model."""
    import shutil

    from recon.cli import main
    from recon.io import read_mesh

    (tmp_path / "imgs").mkdir()
    (tmp_path / "masks").mkdir()
    shutil.copy(EXAMPLE / "rgb.png", tmp_path / "imgs" / "front.png")
    shutil.copy(EXAMPLE / "mask.png", tmp_path / "masks" / "front.png")
    rgba = np.concatenate([cv2.imread(str(EXAMPLE / "rgb.png")), cv2.imread(str(EXAMPLE / "mask.png"), 0)[..., None]], 2)
    cv2.imwrite(str(tmp_path / "imgs" / "cutout.png"), rgba)  # alpha as the mask
    shutil.copy(EXAMPLE / "mask.png", tmp_path / "masks" / "cutout.png")
    rc = main(["digitize", str(tmp_path / "imgs"), "--mask", str(tmp_path / "masks"), "-o", str(tmp_path / "out"),
               "--resolution", "64"])
    assert rc == 0
    a, b = read_mesh(tmp_path / "out" / "front.ply"), read_mesh(tmp_path / "out" / "cutout.ply")
    assert a.is_watertight and len(a.faces) == len(b.faces)  # same pixels, same mesh
    # no camera: the image's own frame, the subject 1.7 m on its larger side (y down)
    assert a.bounds[1, 1] - a.bounds[0, 1] == pytest.approx(1.7, abs=0.1)
    # the mirror average reaches the digitizer and its record
    assert main(["digitize", str(EXAMPLE / "rgb.png"), "--mask", str(EXAMPLE / "mask.png"), "-o", str(tmp_path / "m.ply"),
                 "--resolution", "32", "--mirror-average", "--stats", str(tmp_path / "m.json")]) == 0
    assert json.loads((tmp_path / "m.json").read_text())["mirror_average"] is True


def test_bench_digitize_end_to_end(tiny_set, tmp_path):
    """`recon bench digitize` on a tiny held-out set: a row per image and mode, a summary, a chart."""
    from eval.bench_digitize import BenchDigitizeConfig, run_bench_digitize

    cfg = BenchDigitizeConfig(views=tiny_set, output_dir=tmp_path / "bench", resolution=64, image_resolution=128,
                              scans=1, views_per_scan=2, dense_images=1)
    assert run_bench_digitize(cfg) == 0
    record = json.loads((tmp_path / "bench" / "bench_digitize.json").read_text())
    assert record["mask_source"] == "gt" and record["summary"]["mask_iou"]["mean"] == 1.0
    assert [r["mode"] for r in record["rows"]] == ["adaptive", "dense", "adaptive"]
    assert record["summary"]["images"] == 2 and record["metrics_definition"] == "recon-metrics/1"
    assert record["summary"]["dense"]["evaluated_fraction_median"] < 1
    # breakdowns: the stick figure's meta.json names no pose; the two views are apart
    chamfers = [r["chamfer_cm"] for r in record["rows"] if r["mode"] == "adaptive"]
    assert record["summary"]["chamfer_cm_by_pose"] == {
        "unknown": {"images": 2, "mean": pytest.approx(np.mean(chamfers)), "median": pytest.approx(np.median(chamfers))}}
    by_view = record["summary"]["chamfer_cm_by_view"]
    assert len(by_view) == 2 and sorted(v["mean"] for v in by_view.values()) == pytest.approx(sorted(chamfers))
    assert (tmp_path / "bench" / "bench_digitize.png").stat().st_size > 0
    with pytest.raises(InputError, match="expected 5 scans"):
        run_bench_digitize(BenchDigitizeConfig(views=tiny_set, output_dir=tmp_path / "b2", image_resolution=128, scans=5))


def test_bench_masks_grow_shrink_and_segment(tiny_set):
    """The bench's sloppy mattes: a disk offset grows and shrinks by exactly its radius
    (a single pixel becomes a disk, a disk loses its rim), and the GrabCut and offset
    masks report their IoU with the GT mask."""
    from eval.bench_digitize import bench_mask, heldout_images, offset_mask
    from pifu.image import read_mask

    dot = np.zeros((21, 21), bool)
    dot[10, 10] = True
    grown = offset_mask(dot, 3)
    yy, xx = np.nonzero(grown)
    assert np.hypot(yy - 10, xx - 10).max() <= 3 and grown[10, 7] and grown[13, 10] and not grown[13, 12]
    assert (offset_mask(grown, -3) == dot).all() and offset_mask(dot, 0) is dot
    it = heldout_images(tiny_set, 128, 1, 1)[0]
    gt = read_mask(it["mask"], (128, 128))
    same, iou = bench_mask(it, "gt", 0)
    assert (same == gt).all() and iou == 1.0
    fat, iou = bench_mask(it, "gt", 2)
    assert (fat >= gt).all() and iou == pytest.approx(gt.sum() / fat.sum())
    thin, iou = bench_mask(it, "gt", -2)
    assert (thin <= gt).all() and iou == pytest.approx(thin.sum() / gt.sum()) and iou < 1
    for source in ("grabcut", "grabcut-box"):
        cut, iou = bench_mask(it, source, 0)
        assert iou == pytest.approx((cut & gt).sum() / (cut | gt).sum())
    with pytest.raises(InputError, match="mask_source: expected gt, grabcut, grabcut-box"):
        bench_mask(it, "magic", 0)


def test_record_reports_the_predicted_facing(tiny_set, tiny_config, tmp_path):
    """A model with facing: the record's facing is the facing head's output in the
    camera's axes and as a turntable yaw, and the bench's facing error is its angle to
    the subject's true facing (here the head is set to output exactly the truth)."""
    import dataclasses

    import torch

    from eval.bench_digitize import _facing_error_deg, heldout_images
    from pifu import load
    from pifu.data import SUBJECT_FACING
    cfg = dataclasses.replace(tiny_config(), facing=True)
    model = build_model(cfg)
    it = [v for v in heldout_images(tiny_set, 128, 1, 4) if not v["view"].startswith("y000")][0]
    cam = load_camera(it["camera"])
    true = np.asarray(cam.R) @ np.asarray(SUBJECT_FACING)
    with torch.no_grad():  # output weights at zero: the head says its bias
        model.facing_head.out.weight.zero_()
        model.facing_head.out.bias.copy_(torch.tensor(true * 2.0, dtype=torch.float32))
    rec = load(save_model(tmp_path / "facing.safetensors", model, cfg, {"step": 0}))
    prepared = prepare_image(load_subject(it["image"], it["mask"]), cfg, cam)
    record = {"facing": rec.facing(rec.field(prepared))}
    np.testing.assert_allclose(record["facing"]["camera_axes"], true, atol=1e-6)
    yaw = json.loads((Path(it["image"]).parent / "view.json").read_text())["yaw_deg"]
    assert (record["facing"]["yaw_deg"] - yaw + 180) % 360 - 180 == pytest.approx(0, abs=1e-4)
    assert _facing_error_deg(record, cam) == pytest.approx(0, abs=1e-3)
    with torch.no_grad():
        model.facing_head.out.bias.copy_(torch.tensor(-true, dtype=torch.float32))
    rec = load(save_model(tmp_path / "away.safetensors", model, cfg, {"step": 0}))
    record = {"facing": rec.facing(rec.field(prepared))}
    assert _facing_error_deg(record, cam) == pytest.approx(180, abs=1e-3)
    plain = load(save_model(tmp_path / "plain.safetensors", build_model(tiny_config()), tiny_config(), {"step": 0}))
    assert plain.facing(plain.field(prepared)) is None
    assert _facing_error_deg({}, cam) is None  # a model without facing


def test_level_calibration_writes_a_model_that_digitize_follows(tiny_set, tmp_path):
    from eval.calibrate_level import LevelConfig, run_calibrate_level
    from pifu import load

    cfg = LevelConfig(views=tiny_set, scans=("stick_000",), levels=(0.5, 0.8), depth_margins_m=(float("inf"), 0.01),
                      silhouette_fills=(0.0, 0.5), silhouette_fill_floors=(0.05,), view_step=2, image_resolution=128,
                      resolution=32, output=tmp_path / "level.json", output_model=tmp_path / "calibrated.safetensors")
    assert run_calibrate_level(cfg) == 0
    record = json.loads((tmp_path / "level.json").read_text())
    assert [(r["level"], r["depth_margin_m"], r["silhouette_fill"]) for r in record["rows"]] == [
        (lv, m, f) for f in (None, 0.5) for m in (None, 0.01) for lv in (0.5, 0.8)]
    assert [r["silhouette_fill_floor"] for r in record["rows"]] == [None] * 4 + [0.05] * 4
    best = min(record["rows"], key=lambda r: r["chamfer_cm_mean"])
    assert (record["best_level"], record["best_depth_margin_m"], record["best_silhouette_fill"]) == (
        best["level"], best["depth_margin_m"], best["silhouette_fill"])
    assert len(record["rows"][0]["chamfer_cm"]) == 2
    # a 1 cm margin carves the shipped model's surfaces: the Chamfer differs from uncarved;
    # filling at half of each ray's maximum adds surface where level 0.8 leaves the mask open
    assert record["rows"][2]["chamfer_cm"] != record["rows"][0]["chamfer_cm"]
    assert record["rows"][5]["chamfer_cm"] != record["rows"][1]["chamfer_cm"]
    rec = load(tmp_path / "calibrated.safetensors")
    assert (rec.level, rec.depth_margin_m, rec.silhouette_fill) == (best["level"], best["depth_margin_m"],
                                                                   best["silhouette_fill"])
    assert rec.silhouette_fill_floor == (0.0 if best["silhouette_fill"] is None else 0.05)
    with pytest.raises(InputError, match="silhouette_fill_floors"):
        run_calibrate_level(LevelConfig(views=tiny_set, scans=("stick_000",), silhouette_fill_floors=(1.0,),
                                        output=tmp_path / "bad.json"))
    # floors chosen on grown masks: each floor is one row, and growing the masks changes the meshes
    grown = LevelConfig(views=tiny_set, scans=("stick_000",), levels=(0.5,), silhouette_fills=(0.5,),
                        silhouette_fill_floors=(0.0, 0.05), mask_offset_px=3, view_step=2, image_resolution=128,
                        resolution=32, output=tmp_path / "grown.json")
    assert run_calibrate_level(grown) == 0
    g = json.loads((tmp_path / "grown.json").read_text())
    assert g["mask_offset_px"] == 3 and [r["silhouette_fill_floor"] for r in g["rows"]] == [0.0, 0.05]
    exact = next(r for r in record["rows"] if (r["level"], r["depth_margin_m"], r["silhouette_fill"]) == (0.5, None, 0.5))
    assert g["rows"][1]["chamfer_cm"] != exact["chamfer_cm"]
    with pytest.raises(InputError, match="depth_margins_m"):
        run_calibrate_level(LevelConfig(views=tiny_set, scans=("stick_000",), depth_margins_m=(-1.0,),
                                        output=tmp_path / "bad.json"))
    with pytest.raises(InputError, match="silhouette_fills"):
        run_calibrate_level(LevelConfig(views=tiny_set, scans=("stick_000",), silhouette_fills=(1.5,),
                                        output=tmp_path / "bad.json"))
    from pifu import load_reconstructor

    assert rec.info["step"] == load_reconstructor().info["step"]  # the same weights, one more record
    assert not rec.mirror_average
    # calibrated with the mirror average: the model carries it, digitize follows it unless told otherwise
    mirrored = LevelConfig(views=tiny_set, scans=("stick_000",), levels=(0.5,), silhouette_fills=(0.0,),
                           mirror_average=True, view_step=2, image_resolution=128, resolution=32,
                           output=tmp_path / "mirror.json", output_model=tmp_path / "mirror.safetensors")
    assert run_calibrate_level(mirrored) == 0
    m = json.loads((tmp_path / "mirror.json").read_text())
    plain = next(r for r in record["rows"] if (r["level"], r["depth_margin_m"], r["silhouette_fill"]) == (0.5, None, None))
    assert m["mirror_average"] and m["rows"][0]["chamfer_cm"] != plain["chamfer_cm"]
    mrec = load(tmp_path / "mirror.safetensors")
    assert mrec.mirror_average and mrec.info["extraction_level_calibration"]["mirror_average"]
    view = sorted((tiny_set / "stick_000" / "views").glob("y*"))[0]
    args = (view / "rgb_128.png", view / "mask_128.png", load_camera(view / "camera_128.json"))
    from recon.extract import ExtractConfig

    small = dict(extract=ExtractConfig(resolution=32), colors=False)
    assert mrec.digitize(*args, **small)[1]["mirror_average"] is True
    assert mrec.digitize(*args, **small, mirror_average=False)[1]["mirror_average"] is False
    # recalibrated without it, the flag is dropped again
    again = LevelConfig(views=tiny_set, scans=("stick_000",), checkpoint=tmp_path / "mirror.safetensors", levels=(0.5,),
                        silhouette_fills=(0.0,), view_step=2, image_resolution=128, resolution=32,
                        output=tmp_path / "again.json", output_model=tmp_path / "again.safetensors")
    assert run_calibrate_level(again) == 0
    assert not load(tmp_path / "again.safetensors").mirror_average
