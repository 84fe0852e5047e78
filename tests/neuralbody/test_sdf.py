"""The signed-distance variant of Neural Body (``--geometry sdf``): VolSDF's Laplace
density, the eikonal loss by central differences, a tiny run meshed at its zero level."""

import json

import numpy as np
import pytest
import torch


def test_laplace_density_is_volsdf_s_cdf_over_beta():
    from scipy.stats import laplace

    from neuralbody.model import laplace_density

    d = torch.linspace(-0.2, 0.2, 401, dtype=torch.float64)
    for beta in (0.005, 0.02, 0.1):
        want = laplace.cdf(-d.numpy(), scale=beta) / beta
        np.testing.assert_allclose(laplace_density(d, torch.tensor(beta, dtype=torch.float64)).numpy(), want,
                                   rtol=1e-10, atol=1e-12)
    sigma = laplace_density(d, torch.tensor(0.02, dtype=torch.float64))
    assert float(sigma[200]) == pytest.approx(1 / (2 * 0.02)) and bool((sigma[1:] <= sigma[:-1]).all())


class _AnalyticSDF(torch.nn.Module):
    """A stand-in model: ``scale · (|p| - 0.3)`` (a sphere's exact distance when scale is 1)."""

    def __init__(self, scale):
        super().__init__()
        self.scale = scale

    def forward(self, verts, pts, dirs, frame, probes=None):
        sdf = lambda p: self.scale * (p.norm(dim=1) - 0.3)
        sigma, rgb = torch.relu(-sdf(pts)) * 100, torch.full((len(pts), 3), 0.5)
        return (sigma, rgb) if probes is None else (sigma, rgb, sdf(probes))


@pytest.mark.parametrize("scale, penalty", [(1.0, 0.0), (2.0, 1.0), (0.5, 0.25)])
def test_the_eikonal_penalty_of_an_analytic_distance(scale, penalty):
    from neuralbody.region import SampleRegion
    from neuralbody.training import render_rays

    g = torch.Generator().manual_seed(0)
    n = 64
    origins = torch.tensor([[0.0, 0.0, -2.0]]).expand(n, 3)
    dirs = torch.nn.functional.normalize(torch.randn(n, 3, generator=g) * 0.05 + torch.tensor([0, 0, 1.0]), dim=1)
    batch = {"origins": origins, "directions": dirs, "near": torch.full((n,), 1.0), "far": torch.full((n,), 3.0),
             "Rh": torch.zeros(3), "Th": torch.zeros(3), "vertices": torch.zeros(4, 3), "frame": 0}
    out, share, eik = render_rays(_AnalyticSDF(scale), batch, 32, SampleRegion("box"), stratified=True, generator=g,
                                  eikonal=(256, 0.005))
    assert share == 1.0 and out.rgb.shape == (n, 3)
    # |grad| of scale * |p| is scale away from the centre: (scale - 1)^2
    assert float(eik) == pytest.approx(penalty, abs=1e-3)


@pytest.fixture(scope="module")
def sdf_run(tmp_path_factory):
    from eval.video import VideoConfig, write_video_set
    from neuralbody.training import TrainConfig, train
    from recon.train import TrainerConfig

    root = tmp_path_factory.mktemp("nbsdf") / "video"
    write_video_set(root, VideoConfig(frames=2, views=4, train_views=4, resolution=64, tiny=True, workers=1),
                    progress=False)
    run = tmp_path_factory.mktemp("nbsdfrun") / "run"
    cfg = TrainConfig(data=root, trainer=TrainerConfig(output=run, steps=40, batch_size=1, log_every=10, val_every=20,
                                                       checkpoint_every=40, progress=False, threads=2),
                      samples_per_ray=16, lr=3e-3, geometry="sdf")
    cfg.rays.rays_per_step, cfg.rays.edge_px = 128, 1
    train(cfg)
    return root, run


def test_a_tiny_sdf_run_trains_and_meshes_at_its_zero_level(sdf_run, tmp_path):
    from neuralbody import load
    from recon.cli import main
    from recon.field import FieldKind
    from recon.io import read_mesh
    from recon.video_set import read_video_set

    root, run = sdf_run
    log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in log if r["event"] == "train"]
    assert train_rows[-1]["loss"] < 0.5 * train_rows[0]["loss"]
    assert all(np.isfinite(r["eikonal"]) and r["beta_m"] >= 0.002 for r in train_rows)
    rec = load(run / "model.safetensors")
    assert rec.is_sdf and rec.level == 0.0  # the zero level set, before any calibration
    field = rec.field(read_video_set(root), 0)
    assert field.field.kind is FieldKind.SIGNED_DISTANCE and not field.field.inside_above
    assert main(["video", "calibrate", str(run / "model.safetensors"), "-o", str(tmp_path / "cal.safetensors"),
                 "--resolution", "32"]) == 0
    cal = load(tmp_path / "cal.safetensors")
    rows = cal.info["level_calibration"]["rows"]
    assert [r["level"] for r in rows] == [-0.01, -0.005, 0.0, 0.005, 0.01]
    assert cal.level == max(rows, key=lambda r: r["silhouette_iou"])["level"] and "density_level" not in cal.info
    assert main(["video", "mesh", str(tmp_path / "cal.safetensors"), "-o", str(tmp_path / "m"), "--frames", "0",
                 "--resolution", "48"]) == 0
    mesh, gt = read_mesh(tmp_path / "m" / "0.ply"), read_mesh(root / "scans" / "0.ply")
    assert mesh.is_watertight
    lo, hi = np.maximum(mesh.bounds[0], gt.bounds[0]), np.minimum(mesh.bounds[1], gt.bounds[1])
    inter = np.prod(np.clip(hi - lo, 0, None))
    assert inter / (np.prod(np.ptp(mesh.bounds, 0)) + np.prod(np.ptp(gt.bounds, 0)) - inter) > 0.4
    # a distance level outside the band, or a density list for an SDF model, is refused by name
    assert main(["video", "calibrate", str(run / "model.safetensors"), "-o", str(tmp_path / "c2.safetensors"),
                 "--levels", "20"]) == 2


def test_runs_saved_before_the_sdf_head_resume():
    """A record without the geometry settings is the density model those settings default to."""
    from neuralbody.training import NeuralBodyTask
    from recon.train import config_differences

    task = NeuralBodyTask.__new__(NeuralBodyTask)
    now = {"geometry": "density", "eikonal_weight": 0.1, "eikonal_points": 1024, "eikonal_step_m": 0.005, "lr": 1e-3,
           "model": {"name": "cpu", "geometry": "density", "sdf_beta_init_m": 0.02, "sdf_beta_min_m": 0.002}}
    old = {"lr": 1e-3, "model": {"name": "cpu"}}
    assert config_differences({"task": old}, {"task": now}, task_added=task.resume_added) == []
    assert config_differences({"task": old}, {"task": {**now, "geometry": "sdf"}}, task_added=task.resume_added) == [
        'task.geometry: saved "density", now "sdf"']
