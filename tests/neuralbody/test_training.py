"""A tiny Neural Body run on the shared trainer: 2 frames of a synthetic 64² video,
a few dozen steps lower the loss and raise the PSNR; the model file loads back."""

import json

import pytest
import torch


@pytest.fixture(scope="module")
def tiny_video(tmp_path_factory):
    from eval.video import VideoConfig, write_video_set

    root = tmp_path_factory.mktemp("nb") / "video"
    write_video_set(root, VideoConfig(frames=2, views=4, train_views=4, resolution=64, tiny=True, workers=1),
                    progress=False)
    return root


def test_a_tiny_run_fits_its_frames_and_saves_a_model(tiny_video, tmp_path):
    from neuralbody.checkpoint import load_model
    from neuralbody.training import TrainConfig, train
    from recon.train import TrainerConfig

    cfg = TrainConfig(data=tiny_video, trainer=TrainerConfig(output=tmp_path / "run", steps=40, batch_size=1,
                                                             log_every=10, val_every=20, checkpoint_every=40,
                                                             progress=False, threads=2),
                      samples_per_ray=16, lr=3e-3)
    cfg.rays.rays_per_step, cfg.rays.edge_px = 128, 1
    scores = train(cfg)
    log = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in log if r["event"] == "train"]
    vals = [r for r in log if r["event"] == "val"]
    assert losses[-1] < 0.5 * losses[0], losses
    assert vals[-1]["psnr"] > vals[0]["psnr"] and scores["psnr"] == vals[-1]["psnr"]
    # samples away from the body are never evaluated
    assert all(0.05 < r["evaluated_share"] < 0.9 for r in log if r["event"] == "train")
    model, info = load_model(tmp_path / "run" / "model.safetensors")
    import numpy as np

    assert info["step"] == 40 and model.codes.num_embeddings == len(np.load(tiny_video / "vertices" / "0.npy"))
    trained = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["model"]
    assert torch.equal(trained["codes.weight"], model.codes.weight)


def test_bad_training_inputs_are_named(tiny_video, tmp_path):
    from neuralbody.training import TrainConfig, NeuralBodyTask
    from recon.errors import InputError
    from recon.train import TrainerConfig

    trainer = TrainerConfig(output=tmp_path / "r", steps=1, batch_size=1)
    with pytest.raises(InputError, match=r"views: expected indices in 0..3, got \[9\]"):
        NeuralBodyTask(TrainConfig(data=tiny_video, trainer=trainer, views=(0, 9)))
    with pytest.raises(InputError, match="no annots.npy"):
        NeuralBodyTask(TrainConfig(data=tmp_path, trainer=trainer))
