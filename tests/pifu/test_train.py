"""PIFu training on the shared trainer: overfitting one scan, depth maps, validation,
fine-tuning, resume, 2-process DDP over gloo, model files."""

import dataclasses
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pifu.checkpoint import load_model, read_model_info, save_model
from pifu.config import config_to_dict, named_config
from pifu.data import AugmentConfig, SamplingConfig
from pifu.model import build_model
from pifu.training import binary_scores, depth_map_loss, occupancy_loss, validate, validation_items
from pifu.train_config import TrainConfig
from recon.errors import InputError
from recon.train import TrainerConfig


def _cfg(data, out, model_config, **kw):
    """A tiny run: the trainer's settings and PIFu's in one keyword list."""
    trainer_keys = {f for f in TrainerConfig.__dataclass_fields__}
    trainer = dict(output=out, steps=400, batch_size=4, val_every=400, checkpoint_every=400, log_every=50,
                   progress=False, threads=1)
    trainer.update({k: v for k, v in kw.items() if k in trainer_keys})
    base = dict(data=data, trainer=TrainerConfig(**trainer), model_config=model_config, lr=5e-3, val_scans=0,
                lr_decay_at=(0.8,), sampling=SamplingConfig(points_per_view=1024, sigmas_m=(0.05,), cache_points=20_000),
                augment=AugmentConfig.none())
    base.update({k: v for k, v in kw.items() if k not in trainer_keys})
    return TrainConfig(**base)


@pytest.fixture()
def config_file(tmp_path, tiny_config):
    """A factory: the JSON file of a tiny model config (``--model-config``)."""
    def write(cfg=None, name="tiny.json"):
        path = tmp_path / name
        path.write_text(json.dumps(config_to_dict(cfg or tiny_config())))
        return path
    return write


def _log(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_small_model_overfits_one_scan(tiny_set, tiny_config, config_file, tmp_path):
    """A few hundred steps on one scan reach IoU >= 0.8 on that scan's sample points;
    pifu.train runs twice in one process (the package's function, not its submodule)."""
    import pifu

    scores = pifu.train(_cfg(tiny_set, tmp_path / "run", config_file()))
    assert scores["iou"] >= 0.8, scores
    log = _log(tmp_path / "run")
    assert [r["event"] for r in log][0] == "start" and log[-1]["event"] == "end"
    losses = [r["loss"] for r in log if r["event"] == "train"]
    assert losses[-1] < 0.6 * losses[0]
    # the model file loads back into the same function
    model, inference, info = load_model(tmp_path / "run" / "model.safetensors")
    assert info["step"] == 400 and model.cfg == tiny_config() and inference.level == 0.5
    again = pifu.train(_cfg(tiny_set, tmp_path / "run2", config_file(), steps=2, val_every=2, checkpoint_every=2))
    assert set(again) == set(scores)


def test_depth_maps_train_and_are_validated(tiny_set, tiny_config, config_file, tmp_path):
    """A model with depth maps trains on both losses, logs the depth loss, and its
    validated depth error falls as it overfits one scan."""
    import dataclasses

    import pifu

    cfg = config_file(dataclasses.replace(tiny_config(), depth_maps=True))
    scores = pifu.train(_cfg(tiny_set, tmp_path / "run", cfg, steps=150, val_every=10, log_every=10))
    log = _log(tmp_path / "run")
    vals = [r for r in log if r["event"] == "val"]
    assert vals[-1]["depth_front_cm"] < 0.5 * vals[0]["depth_front_cm"], vals
    assert vals[-1]["depth_back_cm"] < 0.5 * vals[0]["depth_back_cm"], vals
    assert all("depth_loss" in r and "occupancy_loss" in r for r in log if r["event"] == "train")
    model, _, _ = load_model(tmp_path / "run" / "model.safetensors")
    assert model.cfg.depth_maps and scores["depth_front_cm"] == vals[-1]["depth_front_cm"]


def test_a_saved_model_scores_again_on_the_runs_own_validation_items(tiny_set, tiny_config, config_file, tmp_path):
    """validation_items rebuilds exactly the items a run validated on (its scans, sampling
    and seed), so the saved model scores there what the run logged; another seed draws
    other points."""
    import dataclasses

    import pifu

    cfg = _cfg(tiny_set, tmp_path / "run", config_file(dataclasses.replace(tiny_config(), depth_maps=True)),
               steps=5, val_every=5, seed=3)
    pifu.train(cfg)
    log = _log(tmp_path / "run")
    model, _, _ = load_model(tmp_path / "run" / "model.safetensors")
    items = validation_items(tiny_set, model.cfg, cfg.sampling, log[0]["val_scans"], 3)
    scores = validate(model, items, torch.device("cpu"))
    logged = [r for r in log if r["event"] == "val"][-1]
    for k in ("iou", "precision", "recall", "depth_front_cm", "depth_back_cm"):
        assert scores[k] == pytest.approx(logged[k], abs=1e-4), k
    other = validation_items(tiny_set, model.cfg, cfg.sampling, log[0]["val_scans"], 4)
    assert not torch.equal(other[0]["points"], items[0]["points"])


def test_init_weights_fine_tunes_the_same_model_and_refuses_another(tiny_set, tiny_config, config_file, tmp_path):
    import dataclasses

    import pifu

    plain = config_file()
    pifu.train(_cfg(tiny_set, tmp_path / "a", plain, steps=2, val_every=2, checkpoint_every=2))
    src = tmp_path / "a" / "model.safetensors"
    # a vanishing rate: the one step leaves the weights where they started
    pifu.train(_cfg(tiny_set, tmp_path / "b", plain, steps=1, lr=1e-12, val_every=1, checkpoint_every=1,
                    init_weights=src))
    (a, _, _), (b, _, _) = load_model(src), load_model(tmp_path / "b" / "model.safetensors")
    img, pts = torch.randn(1, 3, 64, 64), torch.rand(1, 200, 3) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(b.query(b.encode(img), pts), a.query(a.encode(img), pts), rtol=0, atol=1e-5)
    deeper = config_file(dataclasses.replace(tiny_config(), depth_maps=True), "deep.json")
    with pytest.raises(InputError, match="another model config"):
        pifu.train(_cfg(tiny_set, tmp_path / "c", deeper, steps=1, init_weights=src))


def test_resume_reproduces_the_uninterrupted_run_and_refuses_a_changed_one(tiny_set, config_file, tmp_path):
    import pifu

    plain = config_file()
    kw = dict(steps=6, val_every=3, checkpoint_every=3, log_every=1)
    pifu.train(_cfg(tiny_set, tmp_path / "run", plain, **kw))
    full, _, _ = load_model(tmp_path / "run" / "model.safetensors")
    pifu.train(_cfg(tiny_set, tmp_path / "run2", plain, **kw, stop_after=3))
    with pytest.raises(InputError, match="holds files"):
        pifu.train(_cfg(tiny_set, tmp_path / "run2", plain, **kw))
    with pytest.raises(InputError, match="lr: saved 0.005, now 0.001"):
        pifu.train(_cfg(tiny_set, tmp_path / "run2", plain, **kw, resume=True, lr=1e-3))
    pifu.train(_cfg(tiny_set, tmp_path / "run2", plain, **kw, resume=True))
    resumed, _, info = load_model(tmp_path / "run2" / "model.safetensors")
    assert info["step"] == 6
    for k, v in full.state_dict().items():
        assert torch.equal(resumed.state_dict()[k], v), k


def test_two_process_ddp_with_gloo(tiny_set, config_file, tmp_path):
    run = tmp_path / "ddp"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "pifu.training", str(tiny_set), "-o", str(run), "--model-config", str(config_file()),
        "--steps", "4", "--batch-size", "2", "--val-scans", "0", "--val-every", "4", "--checkpoint-every", "4",
        "--log-every", "1", "--points-per-view", "256", "--cache-points", "5000", "--threads", "1", "--no-progress",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=Path(__file__).parents[2])
    assert res.returncode == 0, res.stderr[-3000:]
    log = _log(run)
    start, end = log[0], log[-1]
    assert start["world_size"] == 2 and end["world_size"] == 2
    assert end["params_in_sync"] is True  # every rank ended with the same weights
    assert end["step"] == 4 and (run / "model.safetensors").is_file()


def test_loss_balancing_and_scores():
    labels = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    logits = [torch.tensor([[0.0, 0.0, 0.0, 0.0]])]
    # at p = 0.5 every point costs log 2; the weights (0.75 inside, 0.25 outside) balance the
    # one inside point against the three outside: mean weight 0.375, times 2
    assert occupancy_loss(logits, labels, "bce-balanced").item() == pytest.approx(2 * 0.375 * np.log(2), rel=1e-6)
    assert occupancy_loss(logits, labels, "mse").item() == pytest.approx(0.25)
    # depth maps: L1 in gap units over the pixels that see the scan (NaN elsewhere), mean over stacks
    target = torch.tensor([[[[0.1, float("nan")]], [[0.3, float("nan")]]]])  # (1, 2, 1, 2)
    pred = [torch.tensor([[[[0.0, 5.0]], [[0.3, 5.0]]]]), torch.tensor([[[[0.1, -5.0]], [[0.5, -5.0]]]])]
    assert depth_map_loss(pred, target, 0.02).item() == pytest.approx(((0.1 + 0.0) / 2 + (0.0 + 0.2) / 2) / 2 / 0.02)
    s = binary_scores(torch.tensor([True, True, False, False]), torch.tensor([True, False, True, False]))
    assert s == {"iou": pytest.approx(1 / 3), "precision": 0.5, "recall": 0.5}


# ------------------------------------------------------------------ model files


class _RunsCode:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_model_file_crafted_to_run_code_is_refused(tmp_path):
    fake = tmp_path / "model.safetensors"
    fake.write_bytes(pickle.dumps(_RunsCode()))
    with pytest.raises(InputError, match="not a readable safetensors"):
        load_model(fake)


def test_corrupt_and_mismatched_checkpoints(tmp_path, tiny_config):
    cfg = tiny_config()
    from pifu.config import InferenceConfig

    settings = InferenceConfig(0.6, 0.05, 0.9, 0.2)
    path = save_model(tmp_path / "m.safetensors", build_model(cfg), cfg, inference=settings, info={"step": 1})
    assert read_model_info(path) == (cfg, settings, {"step": 1})
    (tmp_path / "cut.safetensors").write_bytes(path.read_bytes()[:100])
    with pytest.raises(InputError, match="not a readable safetensors"):
        load_model(tmp_path / "cut.safetensors")
    # weights of one config under the config of another
    from safetensors.torch import load_file, save_file

    other = named_config("small")
    save_file(load_file(str(path)), str(tmp_path / "mix.safetensors"),
              metadata={"format": "recon-pifu-model/2", "config": json.dumps(config_to_dict(other)),
                        "inference": json.dumps({"level": 0.5, "depth_margin_m": None, "silhouette_fill": None,
                                                 "silhouette_fill_floor": 0.0}), "info": "{}"})
    with pytest.raises(InputError, match="describes a model of [0-9,]+ bytes of weights, more than the file's"):
        load_model(tmp_path / "mix.safetensors")  # refused before the larger model is built
    big = {k: v.contiguous() for k, v in build_model(other).state_dict().items()}  # and the other way round
    save_file(big, str(tmp_path / "mix2.safetensors"), metadata={
        "format": "recon-pifu-model/2", "config": json.dumps(config_to_dict(cfg)),
        "inference": json.dumps(dataclasses.asdict(settings)), "info": "{}"})
    with pytest.raises(InputError, match="do not fit the network its config describes"):
        load_model(tmp_path / "mix2.safetensors")
    # a config from another version of the code
    data = config_to_dict(cfg)
    data["head"]["dropout"] = 0.1
    save_file(load_file(str(path)), str(tmp_path / "new.safetensors"),
              metadata={"format": "recon-pifu-model/2", "config": json.dumps(data), "inference": "{}", "info": "{}"})
    with pytest.raises(InputError, match="does not match this version of the code"):
        load_model(tmp_path / "new.safetensors")
    # a model file of the earlier format is refused by name, not misread
    save_file(load_file(str(path)), str(tmp_path / "old.safetensors"),
              metadata={"format": "recon-pifu-model/1", "config": json.dumps(config_to_dict(cfg)), "info": "{}"})
    with pytest.raises(InputError, match="expected format 'recon-pifu-model/2'"):
        load_model(tmp_path / "old.safetensors")
    # inference settings a model file may not carry
    save_file(load_file(str(path)), str(tmp_path / "bad.safetensors"),
              metadata={"format": "recon-pifu-model/2", "config": json.dumps(config_to_dict(cfg)), "info": "{}",
                        "inference": json.dumps({"level": 1.5, "depth_margin_m": None, "silhouette_fill": None,
                                                 "silhouette_fill_floor": 0.0})})
    with pytest.raises(InputError, match=r"level: expected an occupancy level in \(0, 1\), got 1.5"):
        load_model(tmp_path / "bad.safetensors")


def test_validation_scans_by_name_stay_put_when_scans_are_added(tiny_set, tmp_path):
    """--val-scan-names holds out those scans, wherever they sort; --val-scans the last
    ones by name; unknown names and holding out every scan are refused."""
    from pifu.training import _split

    scan = next(p for p in tiny_set.iterdir() if p.is_dir())
    root = tmp_path / "set"
    root.mkdir()
    for name in ("scan_00000", "scan_00001", "scan_00002"):
        (root / name).symlink_to(scan, target_is_directory=True)
    assert _split(root, 128, 1) == (["scan_00000", "scan_00001"], ["scan_00002"])
    assert _split(root, 128, 1, ("scan_00001",)) == (["scan_00000", "scan_00002"], ["scan_00001"])
    (root / "scan_00003").symlink_to(scan, target_is_directory=True)  # a scan added to the set
    assert _split(root, 128, 1) == (["scan_00000", "scan_00001", "scan_00002"], ["scan_00003"])
    assert _split(root, 128, 1, ("scan_00001",)) == (["scan_00000", "scan_00002", "scan_00003"], ["scan_00001"])
    with pytest.raises(InputError, match=r"\['scan_00009'\] are not scans of"):
        _split(root, 128, 1, ("scan_00001", "scan_00009"))
    with pytest.raises(InputError, match="no training scan"):
        _split(root, 128, 1, tuple(p.name for p in root.iterdir()))
