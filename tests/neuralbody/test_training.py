"""A tiny Neural Body run on the shared trainer: 2 frames of a synthetic 64² video,
a few dozen steps lower the loss and raise the PSNR; the model file loads back."""

import json

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def tiny_video(tmp_path_factory):
    from eval.video import VideoConfig, write_video_set

    root = tmp_path_factory.mktemp("nb") / "video"
    write_video_set(root, VideoConfig(frames=2, views=4, train_views=4, resolution=64, tiny=True, workers=1),
                    progress=False)
    return root


@pytest.fixture(scope="module")
def tiny_run(tiny_video, tmp_path_factory):
    """``(run folder, scores)`` of a 40-step run on the tiny video."""
    from neuralbody.training import TrainConfig, train
    from recon.train import TrainerConfig

    run = tmp_path_factory.mktemp("nbrun") / "run"
    cfg = TrainConfig(data=tiny_video, trainer=TrainerConfig(output=run, steps=40, batch_size=1, log_every=10,
                                                             val_every=20, checkpoint_every=40, progress=False,
                                                             threads=2, snapshot_every=20),
                      samples_per_ray=16, lr=3e-3)
    cfg.rays.rays_per_step, cfg.rays.edge_px = 128, 1
    return run, train(cfg)


def test_a_tiny_run_fits_its_frames_and_saves_a_model(tiny_video, tiny_run):
    from neuralbody.checkpoint import load_model

    run, scores = tiny_run
    log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in log if r["event"] == "train"]
    vals = [r for r in log if r["event"] == "val"]
    assert losses[-1] < 0.5 * losses[0], losses
    assert vals[-1]["psnr"] > vals[0]["psnr"] and scores["psnr"] == vals[-1]["psnr"]
    # samples away from the body are never evaluated
    assert all(0.05 < r["evaluated_share"] < 0.9 for r in log if r["event"] == "train")
    model, info = load_model(run / "model.safetensors")
    assert info["step"] == 40 and model.codes.num_embeddings == len(np.load(tiny_video / "vertices" / "0.npy"))
    trained = torch.load(run / "checkpoint.pt", weights_only=True)["model"]
    assert torch.equal(trained["codes.weight"], model.codes.weight)


def test_the_calibrated_model_meshes_a_frame_in_the_world_through_the_pipeline(tiny_video, tiny_run, tmp_path):
    """recon video calibrate picks the level with the best silhouette IoU and stores it;
    recon video mesh then writes a watertight mesh where the frame's GT scan stands."""
    from neuralbody import load
    from recon.cli import main
    from recon.io import read_mesh

    run, _ = tiny_run
    assert main(["video", "calibrate", str(run / "model.safetensors"), "-o", str(tmp_path / "cal.safetensors"),
                 "--levels", "2", "5", "10", "1000", "--resolution", "32"]) == 0
    cal = load(tmp_path / "cal.safetensors")
    rows = cal.info["level_calibration"]["rows"]
    assert cal.level == max(rows, key=lambda r: r["silhouette_iou"])["level"] and rows[-1]["silhouette_iou"] < 0.5
    assert main(["video", "mesh", str(tmp_path / "cal.safetensors"), "-o", str(tmp_path / "meshes"), "--frames", "0",
                 "--resolution", "48", "--stats", str(tmp_path / "m.json")]) == 0
    mesh, gt = read_mesh(tmp_path / "meshes" / "0.ply"), read_mesh(tiny_video / "scans" / "0.ply")
    assert mesh.is_watertight and mesh.visual.vertex_colors.shape[0] == len(mesh.vertices)
    lo, hi = np.maximum(mesh.bounds[0], gt.bounds[0]), np.minimum(mesh.bounds[1], gt.bounds[1])
    inter = np.prod(np.clip(hi - lo, 0, None))
    union = np.prod(np.ptp(mesh.bounds, 0)) + np.prod(np.ptp(gt.bounds, 0)) - inter
    assert inter / union > 0.5  # its box is the GT scan's, in world metres
    record = json.loads((tmp_path / "m.json").read_text())["frames"][0]
    assert record["density_level"] == cal.level and record["video_frame"] == 0
    assert main(["video", "mesh", str(run / "model.safetensors"), "-o", str(tmp_path / "m2")]) == 2  # uncalibrated
    # --target-error: the resolution chosen coarse to fine, the ladder in the frame's record
    assert main(["video", "mesh", str(tmp_path / "cal.safetensors"), "-o", str(tmp_path / "t"), "--frames", "0",
                 "--target-error", "2", "--max-resolution", "96", "--stats", str(tmp_path / "t.json")]) == 0
    target = json.loads((tmp_path / "t.json").read_text())["frames"][0]["target_error"]
    assert target["steps"][0]["resolution"] == 64 and target["chosen_resolution"] in (64, 96)
    assert target["met"] == (target["steps"][-1]["change_cm"] is not None and target["steps"][-1]["change_cm"] <= 2)
    # both frames on two worker processes: the same files as one after the other in this one
    for name, workers in (("serial", "1"), ("pool", "2")):
        assert main(["video", "mesh", str(tmp_path / "cal.safetensors"), "-o", str(tmp_path / name), "--resolution",
                     "32", "--workers", workers]) == 0
    for f in (0, 1):
        assert (tmp_path / "serial" / f"{f}.ply").read_bytes() == (tmp_path / "pool" / f"{f}.ply").read_bytes()
    # the benchmark: the method's meshes beside the naked body and the visual hull, in one run
    assert main(["bench", "video", str(tmp_path / "cal.safetensors"), "--frames", "0", "--resolution", "32",
                 "--hull-voxel-m", "0.03", "--output-dir", str(tmp_path / "bench")]) == 0
    bench = json.loads((tmp_path / "bench" / "bench_video.json").read_text())
    meshes = bench["rows"][0]["meshes"]
    assert set(meshes) == {"method", "naked body", "visual hull (4 views)"} and bench["held_out_views"] == []
    assert all(np.isfinite(m["chamfer_cm"]) for m in meshes.values())
    assert meshes["naked body"]["p2s_cm"] < meshes["visual hull (4 views)"]["p2s_cm"]  # the body lies inside its clothes
    # the atlas takes the video model as a point per resolution, from the same bench
    assert main(["bench", "atlas", "--methods", "none", "--video-models", str(tmp_path / "cal.safetensors"),
                 "--resolutions", "32", "--video-frames", "0", "--video-hull-voxel-m", "0.03",
                 "--output-dir", str(tmp_path / "atlas")]) == 0
    hull, point = json.loads((tmp_path / "atlas" / "atlas.json").read_text())["rows"]
    assert point["kind"] == "video" and point["resolution"] == 32 and point["pareto"] is True
    assert point["chamfer_cm"] == pytest.approx(bench["summary"]["method"]["chamfer_cm"], rel=0.05)
    assert point["peak_rss_mb"] > 100 and 0 < point["seconds_median"] and 0 <= point["far_evaluation_fraction"] <= 1
    # its seconds are the meshing's own, from a run without baselines or renders; the hull is a point of its own
    (run32,) = (tmp_path / "atlas" / "runs").glob("video_*_r32")
    meshed = json.loads((run32 / "bench_video.json").read_text())
    assert list(meshed["rows"][0]["meshes"]) == ["method"] and meshed["rows"][0]["held_out_views"] == []
    assert point["seconds_median"] == meshed["rows"][0]["meshes"]["method"]["seconds"]
    assert hull["method"] == "video: visual hull (4 views)" and hull["setting"] == "30 mm grid"
    assert point["training"]["step"] == 40 and point["training"]["train_seconds"] > 0
    assert ", 40 steps, " in (tmp_path / "atlas" / "atlas.md").read_text()
    assert hull["chamfer_cm"] == pytest.approx(meshes["visual hull (4 views)"]["chamfer_cm"], rel=0.05)
    # two frames on two workers: the rows of one after the other, in frame order
    for name, workers in (("b1", "1"), ("b2", "2")):
        assert main(["bench", "video", str(tmp_path / "cal.safetensors"), "--frames", "1", "0", "--resolution", "32",
                     "--hull-voxel-m", "0.03", "--workers", workers, "--output-dir", str(tmp_path / name)]) == 0
    rows = [[{k: {n: {m: v for m, v in s.items() if m != "seconds"} for n, s in r["meshes"].items()} if k == "meshes"
              else r[k] for k in r} for r in json.loads((tmp_path / b / "bench_video.json").read_text())["rows"]]
            for b in ("b1", "b2")]
    assert rows[0] == rows[1] and [r["frame"] for r in rows[1]] == [1, 0]


def test_rendering_a_view_matches_its_masked_image(tiny_video, tiny_run, tmp_path):
    from neuralbody import load
    from eval.image_scores import image_scores
    from recon.cli import main
    from recon.errors import InputError
    from recon.video_set import read_video_set

    run, _ = tiny_run
    rec, video = load(run / "model.safetensors"), read_video_set(tiny_video)
    r = rec.render(video, 0, 2, samples=16)
    mask = video.mask(0, 2)
    assert r["rgb"].shape == (64, 64, 3) and r["opacity"][mask].mean() > 3 * r["opacity"][~mask].mean()
    truth = video.image(0, 2) * mask[..., None]
    scores = image_scores(r["rgb"], truth, r["box"])
    assert scores["psnr_image"] == pytest.approx(-10 * np.log10(np.mean((r["rgb"] - truth) ** 2)))
    assert scores["psnr_image"] > 15 and 0 < scores["ssim_image"] <= 1
    assert main(["video", "render", str(run / "model.safetensors"), "--view", "2", "--frames", "0", "--samples", "16",
                 "-o", str(tmp_path / "img")]) == 0
    rows = json.loads((tmp_path / "img" / "scores.json").read_text())["frames"]
    assert (tmp_path / "img" / "0.png").is_file() and rows[0]["psnr_image"] == pytest.approx(scores["psnr_image"])
    with pytest.raises(InputError, match=r"view: expected a camera index in 0..3, got 7"):
        rec.render(video, 0, 7)


def test_bad_training_inputs_are_named(tiny_video, tmp_path):
    from neuralbody.training import TrainConfig, NeuralBodyTask
    from recon.errors import InputError
    from recon.train import TrainerConfig

    trainer = TrainerConfig(output=tmp_path / "r", steps=1, batch_size=1)
    with pytest.raises(InputError, match=r"views: expected indices in 0..3, got \[9\]"):
        NeuralBodyTask(TrainConfig(data=tiny_video, trainer=trainer, views=(0, 9)))
    with pytest.raises(InputError, match="no annots.npy"):
        NeuralBodyTask(TrainConfig(data=tmp_path, trainer=trainer))


def test_a_view_the_subject_left_is_skipped_and_a_frame_it_left_everywhere_refused(tiny_video, tmp_path):
    import shutil

    import cv2

    from neuralbody.data import RayConfig, VideoRays
    from recon.errors import InputError
    from recon.video_set import read_video_set

    root = tmp_path / "video"
    shutil.copytree(tiny_video, root)
    video = read_video_set(root)
    blank = lambda f, v: cv2.imwrite(str(video.mask_path(f, v)), np.zeros((64, 64), np.uint8))
    blank(1, 2)
    rays = VideoRays(read_video_set(root), RayConfig(rays_per_step=64, edge_px=1))
    assert rays.skipped == [{"frame": 1, "camera": 2, "reason": "empty mask"}]
    assert len(rays.frames[1]["views"]) == 3 and len(rays.frames[0]["views"]) == 4
    item = rays.item(1, 0)
    assert len(item["rgb"]) > 0 and rays.hull(1, 0).masks.__len__() == 3
    for v in range(4):
        blank(1, v)
    with pytest.raises(InputError, match=r"frame 1: the subject is outside every training camera"):
        VideoRays(read_video_set(root), RayConfig(rays_per_step=64, edge_px=1))


def test_the_region_decides_which_samples_reach_the_network(tiny_video, tiny_run):
    """band+hull evaluates at least what band does and less than box (every sample);
    where the network is not asked the density is zero, so a ray's opacity
    (1 - exp(-its optical depth)) can only grow with the region."""
    from neuralbody import load
    from neuralbody.data import RayConfig, VideoRays
    from neuralbody.region import frame_region
    from neuralbody.training import binary_entropy, render_rays
    from recon.video_set import read_video_set

    run, _ = tiny_run
    model = load(run / "model.safetensors").model.eval()
    rays = VideoRays(read_video_set(tiny_video), RayConfig(rays_per_step=256, edge_px=1))
    batch = rays.item(0, 0)
    hull = rays.hull(0, 1)
    shares, outs = {}, {}
    with torch.no_grad():
        for kind in ("band", "band+hull", "box"):
            region = lambda verts: frame_region(kind, verts, 0.1, hull)
            outs[kind], shares[kind] = render_rays(model, batch, 16, region, stratified=False)
    assert 0 < shares["band"] <= shares["band+hull"] < shares["box"] == 1.0
    assert (outs["band+hull"].opacity >= outs["band"].opacity - 1e-6).all()
    assert (outs["box"].opacity >= outs["band+hull"].opacity - 1e-6).all()
    # a region with no sample in it renders nothing, and the loss still has a graph
    class Nothing:
        def contains(self, world, body):
            return torch.zeros(len(world), dtype=torch.bool)

    model.train()
    out, share = render_rays(model, batch, 8, Nothing(), stratified=True)
    assert share == 0 and (out.opacity == 0).all() and out.rgb.sum().requires_grad
    # the entropy regulariser: zero at 0 and 1, largest at 0.5
    p = torch.tensor([0.0, 1.0, 0.5])
    assert binary_entropy(p[:2]) < 2e-3 and binary_entropy(p[2:]) == pytest.approx(np.log(2))


def test_the_curve_scores_every_snapshot_against_training_time(tiny_run, tmp_path):
    from recon.cli import main

    run, _ = tiny_run
    out = tmp_path / "curve"
    assert main(["bench", "video-curve", str(run), "--frames", "0", "--resolution", "24", "--calibration-resolution",
                 "24", "--output-dir", str(out)]) == 0
    rec = json.loads((out / "bench_video_curve.json").read_text())
    rows = rec["rows"]
    assert [r["step"] for r in rows] == [20, 40]  # the snapshots (the final model is the last one)
    minutes = [r["train_minutes"] for r in rows]
    assert 0 < minutes[0] < minutes[1]
    assert all(np.isfinite(r["chamfer_cm"]) and r["density_level"] > 0 for r in rows)
    assert rec["view"] is None and rows[0]["psnr_image"] is None  # the tiny clip holds no camera out
    assert rec["naked_body"]["chamfer_cm"] > 0 and (out / "bench_video_curve.png").stat().st_size > 0
    # two worker processes: the same rows in training order, only the seconds differ
    assert main(["bench", "video-curve", str(run), "--frames", "0", "--resolution", "24", "--calibration-resolution",
                 "24", "--workers", "2", "--output-dir", str(tmp_path / "par")]) == 0
    par = json.loads((tmp_path / "par" / "bench_video_curve.json").read_text())
    untimed = [{k: v for k, v in r.items() if k != "seconds"} for r in rows]
    assert [{k: v for k, v in r.items() if k != "seconds"} for r in par["rows"]] == untimed
    assert par["workers"] == 2 and par["backend"] == "local"
    assert main(["bench", "video-curve", str(tmp_path), "--output-dir", str(tmp_path / "none")]) == 2  # no run


def test_the_step_benchmark_times_configs_and_regions_side_by_side(tiny_video, tmp_path):
    from recon.cli import main

    out = tmp_path / "step"
    assert main(["bench", "video-step", str(tiny_video), "--configs", "cpu", "--regions", "band", "box", "--frames",
                 "0", "--steps", "1", "--rays-per-step", "64", "--samples-per-ray", "8", "--edge-px", "1", "--output-dir",
                 str(out), "--profile", "1"]) == 0
    rows = {r["region"]: r for r in json.loads((out / "bench_video_step.json").read_text())["rows"]}
    assert rows["box"]["evaluated_share"] == 1.0 and 0 < rows["band"]["evaluated_share"] < 1
    assert rows["box"]["speedup_vs_box"] == 1.0 and rows["band"]["speedup_vs_paper"] is None
    for r in rows.values():  # the step's parts add up; the profile names every forward stage
        assert r["seconds_per_step"] >= max(r["forward_s"], r["backward_s"], r["optimizer_s"]) > 0
        assert set(r["forward_stages_s"]) == {"region test", "sparse CNN", "feature lookup", "MLPs", "compositing"}
    assert main(["bench", "video-step", str(tiny_video), "--regions", "sphere", "--output-dir", str(out)]) == 2


def test_a_frame_can_be_posed_with_another_trained_frames_latent(tiny_video, tiny_run):
    """Neural Body's novel-pose protocol: ``latent_frame`` gives a frame's body another
    trained frame's appearance latent. The density is the codes' alone (the same field,
    its voxel sites only not kept); the colours change with the latent; an untrained
    latent is refused."""
    from neuralbody import load
    from recon.errors import InputError
    from recon.video_set import read_trained_video

    run, _ = tiny_run
    rec = load(run / "model.safetensors")
    video = read_trained_video(rec.info)
    own = rec.field(video, 1, 5.0).field
    points = torch.from_numpy(np.random.default_rng(0).uniform(own.bounds.lo, own.bounds.hi, (2000, 3)).astype(np.float32))
    for latent in (1, 0):
        torch.testing.assert_close(rec.field(video, 1, 5.0, latent_frame=latent).field(points), own(points))
    plain, other = rec.render(video, 1, 0, samples=8), rec.render(video, 1, 0, samples=8, latent_frame=0)
    np.testing.assert_array_equal(other["opacity"], plain["opacity"])
    assert np.abs(other["rgb"] - plain["rgb"]).max() > 1e-3
    np.testing.assert_array_equal(rec.render(video, 1, 0, samples=8, latent_frame=1)["rgb"], plain["rgb"])
    with pytest.raises(InputError, match="a frame it has not seen has no appearance latent"):
        rec.field(video, 1, 5.0, latent_frame=7)
