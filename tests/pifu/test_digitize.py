"""Digitizing: frames, carving, the silhouette fill, the CLI, the bench and calibration,
and the shipped checkpoint on the shipped example."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pifu.checkpoint import save_model
from pifu.config import InferenceConfig
from pifu.digitize import prepare_image
from recon.image import load_subject
from pifu.model import build_model
from recon.camera import load_camera
from recon.errors import InputError

EXAMPLE = Path(__file__).parents[2] / "examples" / "digitize"


@pytest.fixture()
def tiny_model_file(tmp_path, tiny_config):
    cfg = tiny_config()
    return save_model(tmp_path / "tiny.safetensors", build_model(cfg), cfg, info={"step": 0})


def test_frames_with_and_without_camera(tmp_path, tiny_model_file, person_image, write_image):
    """Without a camera the mesh is in the image's orthographic frame at the documented
    scale; with a (downscaled-image) camera it lands in that camera's world frame."""
    from pifu import load

    rec = load(tiny_model_file)
    img, mask = person_image()
    s = load_subject(write_image(tmp_path / "rgb.png", img), write_image(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    p = prepare_image(s, rec.config, subject_size_m=1.7)
    lo, hi = p.frame.camera_bounds()
    ys = np.nonzero(mask)[0]
    tall = (ys.max() + 1 - ys.min()) / p.full_frame.scale
    assert tall == pytest.approx(1.7)
    # the cube spans margin x the subject, centred on the mask box, about the plane z = 0
    assert hi[1] - lo[1] == pytest.approx(rec.config.margin * 1.7)
    assert (lo[2] + hi[2]) / 2 == pytest.approx(0.0)
    assert rec.encode(p).bounds.lo == pytest.approx(tuple(lo))


def test_depth_carving_zeroes_occupancy_outside_the_predicted_interval(tmp_path, tiny_config, person_image,
                                                                     write_image):
    """With a depth margin, the field is the uncarved field between the predicted front
    depth minus the margin and the back depth plus it, and zero outside, with a soft edge
    of CARVE_EDGE_M between (continuous, half the occupancy on the carve surface, so that
    extraction places that surface between grid samples); a model without depth maps
    refuses a margin, and inf means no carving."""
    import dataclasses

    import torch

    from pifu import load
    from pifu.digitize import CARVE_EDGE_M, PifuField

    cfg = dataclasses.replace(tiny_config(), depth_maps=True)
    rec = load(save_model(tmp_path / "d.safetensors", build_model(cfg), cfg, info={"step": 0}))
    img, mask = person_image()
    s = load_subject(write_image(tmp_path / "rgb.png", img), write_image(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    p = prepare_image(s, rec.config, subject_size_m=1.7)
    maps = rec.encode(p).maps
    c = cfg.encoder.channels
    # known front and back depths (normalised): the interval -0.2 to 0.3
    maps[-1][:, c], maps[-1][:, c + 1] = -0.2, 0.3
    plain = PifuField(rec.model, maps, p.frame, InferenceConfig(0.5))
    margin_m = 0.1
    carved = PifuField(rec.model, maps, p.frame, InferenceConfig(0.5, depth_margin_m=margin_m))
    a, b = p.frame.normalization()
    m_n, edge = margin_m * a[2], CARVE_EDGE_M * a[2]
    # a ray through the image centre: every depth of the cube and the carve's two edges, in camera metres
    zn = torch.cat([torch.linspace(-0.99, 0.99, 199), torch.tensor([-0.2 - m_n, 0.3 + m_n]),
                    -0.2 - m_n + torch.linspace(-12, 12, 241) * edge]).sort().values
    n = torch.stack([torch.zeros_like(zn), torch.zeros_like(zn), zn], 1).double()
    pts = ((n - torch.from_numpy(b)) / torch.from_numpy(a)).float()
    full, cut = plain(pts), carved(pts)
    depth = torch.minimum(zn - (-0.2 - m_n), (0.3 + m_n) - zn)  # signed, into the interval
    inside, outside = depth > 12 * edge, depth < -10 * edge - 1e-6
    assert inside.any() and outside.any()
    torch.testing.assert_close(cut[inside], full[inside], rtol=1e-4, atol=0)
    assert (cut[outside] == 0).all() and (full[outside] > 0).all()
    on_edge = depth.abs() < 1e-6
    torch.testing.assert_close(cut[on_edge], full[on_edge] / 2)
    # across the front edge the carved field moves smoothly (samples 0.1 edge apart)
    front = (zn - (-0.2 - m_n)).abs() <= 12 * edge
    assert float((cut[front][1:] - cut[front][:-1]).abs().max().detach()) < 0.05
    assert carved.inference.depth_margin_m == margin_m and plain.inference.depth_margin_m is None
    assert rec.settings(depth_margin_m=float("inf")).depth_margin_m is None
    with pytest.raises(InputError, match="depth_margin_m"):
        PifuField(rec.model, maps, p.frame, InferenceConfig(0.5, depth_margin_m=-0.1))
    flat = load(save_model(tmp_path / "f.safetensors", build_model(tiny_config()), tiny_config()))
    with pytest.raises(InputError, match="no depth maps"):
        flat.encode(prepare_image(s, flat.config, subject_size_m=1.7), flat.settings(depth_margin_m=0.1))


def test_silhouette_fill_lifts_every_masked_ray_to_the_level(tmp_path, tiny_model_file, person_image, write_image):
    """With a fill fraction f, every ray through the mask whose maximum stays below
    level / f is scaled so that its maximum reaches the level (its profile keeps its
    shape); rays that reach level / f and points outside the mask keep their values."""
    import torch

    from pifu import load
    from pifu.digitize import FILL_GRID, PifuField

    rec = load(tiny_model_file)
    img, mask = person_image()
    s = load_subject(write_image(tmp_path / "rgb.png", img), write_image(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    p = prepare_image(s, rec.config, subject_size_m=1.7)
    maps = rec.encode(p).maps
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
    plain = PifuField(rec.model, maps, p.frame, InferenceConfig(0.5))
    ray_max = rays(plain, inside).max(1).values
    fill = 0.9
    level = float(ray_max.median()) * fill  # half the rays below level / fill, half above
    filled = PifuField(rec.model, maps, p.frame, InferenceConfig(level, silhouette_fill=fill), mask=p.mask)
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
    floored = PifuField(rec.model, maps, p.frame,
                        InferenceConfig(level, silhouette_fill=fill, silhouette_fill_floor=floor), mask=p.mask)
    kept = low & (ray_max <= floor)
    assert 0 < kept.sum() < low.sum()
    after_floor = rays(floored, inside)
    torch.testing.assert_close(after_floor[kept], before[kept])
    torch.testing.assert_close(after_floor[low & ~kept], after[low & ~kept])
    torch.testing.assert_close(after_floor[~low], before[~low])
    assert floored.fill_stats["below_floor_rays"] > 0
    assert floored.fill_stats["filled_rays"] + floored.fill_stats["below_floor_rays"] == filled.fill_stats["filled_rays"]
    with pytest.raises(InputError, match="silhouette_fill_floor"):
        PifuField(rec.model, maps, p.frame, InferenceConfig(level, silhouette_fill=fill, silhouette_fill_floor=1.0),
                  mask=p.mask)
    assert rec.settings(silhouette_fill=0).silhouette_fill is None
    with pytest.raises(InputError, match="silhouette_fill"):
        PifuField(rec.model, maps, p.frame, InferenceConfig(level, silhouette_fill=1.5), mask=p.mask)
    # with carving, the fill queries only the samples inside the carving interval: the
    # same gain as querying every sample (the reference)
    import dataclasses

    cfg = dataclasses.replace(rec.config, depth_maps=True)
    deep = load(save_model(tmp_path / "d.safetensors", build_model(cfg), cfg))
    dmaps = deep.encode(prepare_image(s, deep.config, subject_size_m=1.7)).maps
    c = cfg.encoder.channels
    # a slab of the cube, -0.2 to 0.1: most samples are carved
    dmaps[-1][:, c], dmaps[-1][:, c + 1] = -0.2, 0.1
    carved = PifuField(deep.model, dmaps, p.frame, InferenceConfig(0.9, 0.05, fill), mask=p.mask)
    assert carved.fill_stats["filled_rays"] > 0
    torch.testing.assert_close(carved._gain, carved._fill_gain(p.mask, fill, skip_carved=False))
    inside_rays, ray_max_carved = carved.ray_maxima(p.mask)
    torch.testing.assert_close(ray_max_carved, carved.ray_maxima(p.mask, skip_carved=False)[1])
    assert (ray_max_carved[~inside_rays] == 0).all()
    with pytest.raises(InputError, match="mask"):
        PifuField(rec.model, maps, p.frame, InferenceConfig(level, silhouette_fill=0.9))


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
    # the model file's calibrated settings reach the field, and a fill says what it did
    from dataclasses import asdict

    from pifu import load

    shipped = load()
    assert record["inference"] == asdict(shipped.inference) and record["method"] == "pifu"
    if shipped.inference.silhouette_fill is not None:
        assert 0 < record["fill"]["filled_rays"] < record["fill"]["mask_rays"]
    m = evaluate_meshes(mesh, read_mesh(EXAMPLE / "scan.ply"), EvalConfig(normal=False, iou=False, samples=20_000))
    assert m.chamfer_cm < CHAMFER_BOUND_CM, m.chamfer_cm
    # small components are dropped by default, and --keep-all keeps every one
    assert "remove_small_components" in [step["name"] for step in record["post"]["steps"]]
    assert main(["digitize", str(EXAMPLE / "rgb.png"), "--mask", str(EXAMPLE / "mask.png"), "--camera",
                 str(EXAMPLE / "camera.json"), "-o", str(tmp_path / "all.ply"), "--resolution", "128", "--keep-all",
                 "--stats", str(tmp_path / "all.json")]) == 0
    kept = json.loads((tmp_path / "all.json").read_text())
    assert "remove_small_components" not in [step["name"] for step in kept["post"]["steps"]]
    assert kept["faces"] >= record["faces"]


#: The shipped model (stage 8: level 0.65, depth margin 5 cm, silhouette fill 0.9, fill
#: floor 0.2) measured 3.20 cm on the shipped example at 128^3 (docs/PIFU.md; stage 7
#: without the floor 3.21 cm, stage 6 without the fill 3.18 cm, stage 4 3.05 cm: this
#: view is one that carving makes worse); the bound
#: leaves room for floating-point differences between machines. A wrong frame (a flipped
#: or misplaced camera), broken weights or a lost calibration (4.34 cm at level 0.5
#: without carving or fill) land above it.
CHAMFER_BOUND_CM = 4.0


def test_cli_rejects_bad_input_with_a_message(tmp_path, tiny_model_file, capsys, person_image, write_image):
    from recon.cli import main

    img, mask = person_image()
    write_image(tmp_path / "rgb.png", img)
    write_image(tmp_path / "empty.png", np.zeros(mask.shape, np.uint8))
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
    # an override reaches the digitizer and its record
    assert main(["digitize", str(EXAMPLE / "rgb.png"), "--mask", str(EXAMPLE / "mask.png"), "-o", str(tmp_path / "m.ply"),
                 "--resolution", "32", "--level", "0.55", "--stats", str(tmp_path / "m.json")]) == 0
    assert json.loads((tmp_path / "m.json").read_text())["inference"]["level"] == 0.55
    assert main(["digitize", str(EXAMPLE / "rgb.png"), "-o", str(tmp_path / "x.ply"), "--method", "nerf"]) == 2


def test_bench_digitize_end_to_end(tiny_set, tmp_path):
    """`recon bench digitize` on a tiny held-out set: a row per image and mode, a summary, a chart."""
    from eval.bench_digitize import BenchDigitizeConfig, run_bench_digitize

    cfg = BenchDigitizeConfig(views=tiny_set, output_dir=tmp_path / "bench", resolution=64, image_resolution=128,
                              scans=1, views_per_scan=2, dense_images=1)
    assert run_bench_digitize(cfg) == 0
    record = json.loads((tmp_path / "bench" / "bench_digitize.json").read_text())
    assert record["mask_source"] == "gt" and record["summary"]["mask_iou"]["mean"] == 1.0
    assert record["normal_source"] == "none"  # the model reads no normal maps
    assert [r["mode"] for r in record["rows"]] == ["adaptive", "dense", "adaptive"]
    assert record["summary"]["images"] == 2 and record["metrics_definition"] == "recon-metrics/1"
    assert record["summary"]["dense"]["evaluated_fraction_median"] < 1
    dense = record["summary"]["dense"]
    assert dense["adaptive_evaluations_same_images"] < dense["evaluations_median"] == 64**3
    assert record["summary"]["peak_rss_mb_max"] > 100  # a process holding torch and a model: wired, not left 0
    # breakdowns: the stick figure's meta.json names no pose; the two views are apart
    chamfers = [r["chamfer_cm"] for r in record["rows"] if r["mode"] == "adaptive"]
    assert record["summary"]["chamfer_cm_by_pose"] == {
        "unknown": {"images": 2, "mean": pytest.approx(np.mean(chamfers)), "median": pytest.approx(np.median(chamfers)),
                    "sem": pytest.approx(np.std(chamfers, ddof=1) / np.sqrt(2))}}
    by_view = record["summary"]["chamfer_cm_by_view"]
    assert len(by_view) == 2 and sorted(v["mean"] for v in by_view.values()) == pytest.approx(sorted(chamfers))
    assert (tmp_path / "bench" / "bench_digitize.png").stat().st_size > 0
    assert all(isinstance(r["components_removed"], int) for r in record["rows"])  # keep_largest ran
    # two worker processes: the same rows in the same order, only the seconds differ
    par = BenchDigitizeConfig(views=tiny_set, output_dir=tmp_path / "par", resolution=64, image_resolution=128,
                              scans=1, views_per_scan=2, dense_images=1, workers=2)
    assert run_bench_digitize(par) == 0
    again = json.loads((tmp_path / "par" / "bench_digitize.json").read_text())
    def untimed(value):
        if isinstance(value, dict):
            timed = ("seconds", "seconds_by_stage", "mask_seconds", "peak_rss_mb")
            return {k: untimed(v) for k, v in value.items() if k not in timed}
        return value

    assert [untimed(r) for r in again["rows"]] == [untimed(r) for r in record["rows"]]
    assert again["workers"] == 2 and again["backend"] == "local"
    with pytest.raises(InputError, match="expected 5 scans"):
        run_bench_digitize(BenchDigitizeConfig(views=tiny_set, output_dir=tmp_path / "b2", image_resolution=128, scans=5))


def test_bench_masks_grow_shrink_and_segment(tiny_set):
    """The bench's sloppy mattes: a disk offset grows and shrinks by exactly its radius
    (a single pixel becomes a disk, a disk loses its rim), and the GrabCut and offset
    masks report their IoU with the GT mask."""
    from eval.bench_digitize import bench_mask, heldout_images, offset_mask
    from recon.image import read_mask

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
    cut, iou = bench_mask(it, "grabcut", 0)
    assert iou == pytest.approx((cut & gt).sum() / (cut | gt).sum())
    with pytest.raises(InputError, match="mask_source: expected gt, auto, learned, grabcut"):
        bench_mask(it, "magic", 0)


def test_calibration_writes_a_model_that_digitize_follows(tiny_set, tmp_path):
    from dataclasses import asdict

    from eval.calibrate import CalibrateConfig, run_calibrate
    from pifu import load

    cfg = CalibrateConfig(views=tiny_set, scans=("stick_000",), levels=(0.5, 0.8),
                          depth_margins_m=(float("inf"), 0.01), silhouette_fills=(0.0, 0.5),
                          silhouette_fill_floors=(0.05,), view_step=2, image_resolution=128, resolution=32,
                          output=tmp_path / "level.json", output_model=tmp_path / "calibrated.safetensors")
    assert run_calibrate(cfg) == 0
    record = json.loads((tmp_path / "level.json").read_text())
    assert [(r["level"], r["depth_margin_m"], r["silhouette_fill"]) for r in record["rows"]] == [
        (lv, m, f) for f in (None, 0.5) for m in (None, 0.01) for lv in (0.5, 0.8)]
    assert [r["silhouette_fill_floor"] for r in record["rows"]] == [0.0] * 4 + [0.05] * 4
    best = min(record["rows"], key=lambda r: r["chamfer_cm_mean"])
    assert record["best"] == {k: best[k] for k in ("level", "depth_margin_m", "silhouette_fill",
                                                   "silhouette_fill_floor")}
    assert len(record["rows"][0]["chamfer_cm"]) == 2
    # a 1 cm margin carves the shipped model's surfaces: the Chamfer differs from uncarved;
    # filling at half of each ray's maximum adds surface where level 0.8 leaves the mask open
    assert record["rows"][2]["chamfer_cm"] != record["rows"][0]["chamfer_cm"]
    assert record["rows"][5]["chamfer_cm"] != record["rows"][1]["chamfer_cm"]
    rec = load(tmp_path / "calibrated.safetensors")
    assert asdict(rec.inference) == record["best"]
    assert rec.info["calibration"]["views"] == 2 and len(rec.info["calibration"]["chamfer_cm"]) == 8
    # the calibrated settings are what digitize uses by default
    view = sorted((tiny_set / "stick_000" / "views").glob("y*"))[0]
    from recon.extract import ExtractConfig

    result = rec.digitize(view / "rgb_128.png", view / "mask_128.png", load_camera(view / "camera_128.json"),
                          extract=ExtractConfig(resolution=32), colors=False)
    assert result.record["inference"] == record["best"]
    with pytest.raises(InputError, match="silhouette_fill_floors"):
        run_calibrate(CalibrateConfig(views=tiny_set, scans=("stick_000",), silhouette_fill_floors=(1.0,),
                                      output=tmp_path / "bad.json"))
    # floors chosen on grown masks: each floor is one row, and growing the masks changes the meshes
    grown = CalibrateConfig(views=tiny_set, scans=("stick_000",), levels=(0.5,), silhouette_fills=(0.5,),
                            silhouette_fill_floors=(0.0, 0.05), mask_offset_px=3, view_step=2, image_resolution=128,
                            resolution=32, output=tmp_path / "grown.json")
    assert run_calibrate(grown) == 0
    g = json.loads((tmp_path / "grown.json").read_text())
    # two worker processes: the same rows, in view order
    par = CalibrateConfig(**{**grown.__dict__, "output": tmp_path / "grown_par.json", "workers": 2})
    assert run_calibrate(par) == 0
    assert json.loads((tmp_path / "grown_par.json").read_text())["rows"] == g["rows"]
    assert g["mask_offset_px"] == 3 and [r["silhouette_fill_floor"] for r in g["rows"]] == [0.0, 0.05]
    exact = next(r for r in record["rows"] if (r["level"], r["depth_margin_m"], r["silhouette_fill"]) == (0.5, None, 0.5))
    assert g["rows"][1]["chamfer_cm"] != exact["chamfer_cm"]
    with pytest.raises(InputError, match="depth_margins_m"):
        run_calibrate(CalibrateConfig(views=tiny_set, scans=("stick_000",), depth_margins_m=(-1.0,),
                                      output=tmp_path / "bad.json"))
    with pytest.raises(InputError, match="silhouette_fills"):
        run_calibrate(CalibrateConfig(views=tiny_set, scans=("stick_000",), silhouette_fills=(1.5,),
                                      output=tmp_path / "bad.json"))
    assert rec.info["step"] == load().info["step"]  # the same weights, one more record


def test_cli_folder_mode_checks_first_and_resumes(tmp_path, capsys, person_image, write_image):
    """Folder mode: clashing names, a file as -o and a bad camera are refused before any
    output exists; a failing image is reported (exit 1) without stopping the others, and a
    re-run without --force redoes only what is missing."""
    from recon.cli import main

    img, mask = person_image(h=160, w=120)
    imgs, masks, out = tmp_path / "imgs", tmp_path / "masks", tmp_path / "out"
    imgs.mkdir(), masks.mkdir()
    write_image(imgs / "a.png", img), write_image(masks / "a.png", mask.astype(np.uint8) * 255)
    write_image(imgs / "b.png", img), write_image(masks / "b.png", np.zeros(mask.shape, np.uint8))  # empty: fails
    ck = ["--resolution", "32", "--no-colors"]  # the shipped model: it finds a surface on this figure

    assert main(["digitize", str(imgs), "-o", str(tmp_path / "a.ply"), *ck]) == 2
    assert "must be a folder" in capsys.readouterr().err and not (tmp_path / "a.ply").exists()
    write_image(imgs / "a.jpg", img)
    assert main(["digitize", str(imgs), "--mask", str(masks), "-o", str(out), *ck]) == 2
    assert "a.jpg and a.png would both be written to a.ply" in capsys.readouterr().err and not out.exists()
    (imgs / "a.jpg").unlink()
    (tmp_path / "cams").mkdir()
    for stem in "ab":
        (tmp_path / "cams" / f"{stem}.json").write_text('{"R": "not a matrix"}')
    assert main(["digitize", str(imgs), "--mask", str(masks), "--camera", str(tmp_path / "cams"), "-o", str(out), *ck]) == 2
    assert "a.json" in capsys.readouterr().err and not out.exists()

    assert main(["digitize", str(imgs), "--mask", str(masks), "-o", str(out), *ck]) == 1
    err = capsys.readouterr().err
    assert "error: b.png: no person found" in err and "1 of 2 image(s) failed: b.png" in err
    assert (out / "a.ply").is_file() and not (out / "b.ply").exists()
    first = (out / "a.ply").stat().st_mtime_ns
    write_image(masks / "b.png", mask.astype(np.uint8) * 255)
    assert main(["digitize", str(imgs), "--mask", str(masks), "-o", str(out), *ck]) == 0
    assert "kept 1 mesh(es)" in capsys.readouterr().err
    assert (out / "b.ply").is_file() and (out / "a.ply").stat().st_mtime_ns == first  # not redone


def test_without_a_camera_the_mesh_stands_upright(tmp_path):
    """Default frame: y up with the feet at y = 0, x centred, facing +Z; the same mesh as
    the image frame's, turned half a turn about x and shifted, with the same colours."""
    from recon.cli import main
    from recon.io import read_mesh

    args = [str(EXAMPLE / "rgb.png"), "--mask", str(EXAMPLE / "mask.png"), "--resolution", "64"]
    assert main(["digitize", *args, "-o", str(tmp_path / "up.ply")]) == 0
    assert main(["digitize", *args, "--frame", "image", "-o", str(tmp_path / "img.ply")]) == 0
    up, img = read_mesh(tmp_path / "up.ply"), read_mesh(tmp_path / "img.ply")
    flipped = img.vertices * [1, -1, -1]
    shift = up.vertices[0] - flipped[0]
    np.testing.assert_allclose(up.vertices, flipped + shift, atol=1e-6)
    np.testing.assert_array_equal(up.visual.vertex_colors, img.visual.vertex_colors)
    lo, hi = up.bounds
    assert abs(lo[1]) < 0.05 and hi[1] == pytest.approx(1.7, abs=0.1)  # feet on the floor, head at the top
    mask = cv2.imread(str(EXAMPLE / "mask.png"), 0) > 127
    rows = np.flatnonzero(mask.any(1))
    head_width = np.flatnonzero(mask[rows[0] + 5]).size  # a few pixels below the top of the mask: the head
    top = up.vertices[up.vertices[:, 1] > hi[1] - 0.05]
    assert np.ptp(top[:, 0]) < 2 * head_width * 1.7 / (rows[-1] + 1 - rows[0])  # the narrow end is up


def test_pifu_sample_layout_and_saved_masks(tmp_path, capsys, person_image, write_image):
    """name.png beside name_mask.png: paired, the mask never digitized as a person; the
    mask used can be saved, and the note says where it came from."""
    from recon.cli import main

    img, mask = person_image(h=160, w=120)
    photos = tmp_path / "photos"
    photos.mkdir()
    write_image(photos / "alice.png", img)
    write_image(photos / "alice_mask.png", mask.astype(np.uint8) * 255)
    write_image(photos / "orphan_mask.png", mask.astype(np.uint8) * 255)
    fast = ["--resolution", "32", "--no-colors"]
    assert main(["digitize", str(photos), "-o", str(tmp_path / "out"), "--save-mask", str(tmp_path / "masks"),
                 *fast]) == 0
    err = capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["alice.ply"]
    assert "skipped orphan_mask.png: named like a mask" in err and f"the mask is the file {photos / 'alice_mask.png'}" in err
    saved = cv2.imread(str(tmp_path / "masks" / "alice.png"), cv2.IMREAD_UNCHANGED)
    assert saved.shape == mask.shape and ((saved > 127) == mask).all()
    assert f"the mask used is saved in {tmp_path / 'masks' / 'alice.png'}" in err
    # one image: the sibling mask is found too; no mask at all: segmentation, said in plain words
    assert main(["digitize", str(photos / "alice.png"), "-o", str(tmp_path / "a.ply"), *fast]) == 0
    assert "the mask is the file" in capsys.readouterr().err
    write_image(tmp_path / "bob.png", img)
    assert main(["digitize", str(tmp_path / "bob.png"), "-o", str(tmp_path / "b.ply"), "--save-mask",
                 str(tmp_path / "bob_used.png"), "--segmenter", "grabcut", *fast]) == 0
    err = capsys.readouterr().err
    assert "found by automatic segmentation" in err and "likely reliable (a plain backdrop)" in err
    assert (tmp_path / "bob_used.png").is_file()
    assert main(["digitize", str(photos), "-o", str(tmp_path / "o2"), "--save-mask", str(tmp_path / "m.png"),
                 *fast]) == 2
    assert "--save-mask must be a folder too" in capsys.readouterr().err and not (tmp_path / "o2").exists()


def test_perspective_photo_is_digitized_as_weak_perspective(tmp_path):
    """A photo-like (pinhole) view with the subject's depth: the mesh lands on the GT in
    the camera's world frame; without the depth, a message says what is needed."""
    import json

    import trimesh

    from eval.datasets import SingleImageSetConfig, write_single_image_set
    from pifu import load
    from recon.camera import load_camera
    from recon.errors import InputError
    from recon.extract import ExtractConfig

    scan = tmp_path / "scans" / "s"
    scan.mkdir(parents=True)
    (scan / "scan.ply").write_bytes((EXAMPLE / "scan.ply").read_bytes())
    (scan / "meta.json").write_text("{}")
    cfg = SingleImageSetConfig(yaw_step_deg=360, resolutions=(256,), workers=1, seed=1, photo=True)
    write_single_image_set([scan], tmp_path / "views", cfg, progress=False)
    view = next((tmp_path / "views" / "s" / "views").iterdir())
    depth = json.loads((view / "view.json").read_text())["photo"]["subject_depth_m"]
    cam = load_camera(view / "camera_256.json")
    rec = load(None)
    with pytest.raises(InputError, match="needs the subject's depth"):
        rec.field(view / "rgb_256.png", view / "mask_256.png", cam)
    mesh = rec.digitize(view / "rgb_256.png", view / "mask_256.png", cam, subject_depth_m=depth,
                        extract=ExtractConfig(resolution=64, progress=False), colors=False).mesh
    gt = trimesh.load(scan / "scan.ply", process=False)
    assert np.linalg.norm(mesh.bounds.mean(0) - gt.bounds.mean(0)) < 0.15  # on the GT, in its world frame
    assert abs((mesh.bounds[1, 1] - mesh.bounds[0, 1]) - (gt.bounds[1, 1] - gt.bounds[0, 1])) < 0.2


def test_folder_on_two_workers_gives_the_same_meshes(tmp_path, person_image, write_image):
    from recon.cli import main

    img, mask = person_image(h=160, w=120)
    photos = tmp_path / "photos"
    photos.mkdir()
    for name, flip in (("a", False), ("b", True)):
        write_image(photos / f"{name}.png", img[:, ::-1] if flip else img)
        write_image(photos / f"{name}_mask.png", (mask[:, ::-1] if flip else mask).astype(np.uint8) * 255)
    fast = ["--resolution", "32", "--no-colors"]
    assert main(["digitize", str(photos), "-o", str(tmp_path / "one"), *fast]) == 0
    assert main(["digitize", str(photos), "-o", str(tmp_path / "two"), "--workers", "2", *fast]) == 0
    for name in ("a", "b"):
        assert (tmp_path / "one" / f"{name}.ply").read_bytes() == (tmp_path / "two" / f"{name}.ply").read_bytes()


def test_digitize_and_its_bench_take_a_target_error(tiny_set, tmp_path, capsys):
    """`recon digitize --target-error`: the mesh of the rung that met it, the ladder in
    the record; `recon bench digitize --target-error`: each choice checked against a
    finer extraction of the same field."""
    from eval.bench_digitize import BenchDigitizeConfig, run_bench_digitize
    from recon.cli import main

    stats = tmp_path / "s.json"
    assert main(["digitize", str(EXAMPLE / "rgb.png"), "--mask", str(EXAMPLE / "mask.png"), "--camera",
                 str(EXAMPLE / "camera.json"), "-o", str(tmp_path / "p.ply"), "--target-error", "0.5",
                 "--max-resolution", "128", "--stats", str(stats)]) == 0
    rec = json.loads(stats.read_text())["target_error"]
    assert [s["resolution"] for s in rec["steps"]][0] == 64 and rec["chosen_resolution"] <= 128
    assert all(s["change_cm"] > 0.5 for s in rec["steps"][1:-1])
    assert "target error 0.5 cm:" in capsys.readouterr().out
    cfg = BenchDigitizeConfig(views=tiny_set, output_dir=tmp_path / "bench", image_resolution=128, scans=1,
                              views_per_scan=2, dense_images=0, target_error_cm=1.0, max_resolution=96,
                              reference_resolution=128)
    assert run_bench_digitize(cfg) == 0
    record = json.loads((tmp_path / "bench" / "bench_digitize.json").read_text())
    rows = [r["target_error"] for r in record["rows"]]
    assert all(r["held"] == (r["to_reference_cm"] <= 1.0) and r["reference_resolution"] == 128 for r in rows)
    summary = record["summary"]["target_error"]
    assert summary["held_fraction"] == pytest.approx(np.mean([r["held"] for r in rows]))
    assert sum(summary["chosen_resolutions"].values()) == 2 and record["target_error_cm"] == 1.0
