"""Training: overfitting one scan, resume, 2-process DDP over gloo, safe checkpoints."""

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pifu.checkpoint import load_model, load_training_state, read_model_info, save_model
from pifu.config import config_to_dict, named_config
from pifu.model import build_model
from pifu.train import binary_scores, depth_map_loss, occupancy_loss, train, validate, validation_items
from pifu.train_config import TrainConfig
from pifu.widen import widened_config
from pifu.data import AugmentConfig, SamplingConfig
from recon.errors import InputError


def _cfg(data, out, **kw):
    base = dict(
        data=data, output=out, steps=400, batch_size=4, lr=5e-3, val_scans=0, val_every=400,
        checkpoint_every=400, log_every=50, progress=False, lr_decay_at=(0.8,), threads=1,
        sampling=SamplingConfig(points_per_view=1024, sigmas_m=(0.05,), cache_points=20_000),
        augment=AugmentConfig.none(),
    )
    base.update(kw)
    return TrainConfig(**base)


def _log(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_small_model_overfits_one_scan(tiny_set, tiny_config, tmp_path):
    """A few hundred steps on one scan reach IoU >= 0.8 on that scan's sample points."""
    torch.manual_seed(0)
    scores = train(_cfg(tiny_set, tmp_path / "run"), model_config=tiny_config())
    assert scores["iou"] >= 0.8, scores
    log = _log(tmp_path / "run")
    assert [r["event"] for r in log][0] == "start" and log[-1]["event"] == "end"
    losses = [r["loss"] for r in log if r["event"] == "train"]
    assert losses[-1] < 0.6 * losses[0]
    # the shipped-format model file loads back into the same function
    model, info = load_model(tmp_path / "run" / "model.safetensors")
    assert info["step"] == 400 and model.cfg == tiny_config()


def test_depth_maps_train_and_are_validated(tiny_set, tiny_config, tmp_path):
    """A model with depth maps trains on both losses, logs the depth loss, and its
    validated depth error falls as it overfits one scan."""
    import dataclasses

    torch.manual_seed(0)
    cfg = dataclasses.replace(tiny_config(), depth_maps=True)
    scores = train(_cfg(tiny_set, tmp_path / "run", steps=150, val_every=10, log_every=10), model_config=cfg)
    log = _log(tmp_path / "run")
    vals = [r for r in log if r["event"] == "val"]
    assert vals[-1]["depth_front_cm"] < 0.5 * vals[0]["depth_front_cm"], vals
    assert vals[-1]["depth_back_cm"] < 0.5 * vals[0]["depth_back_cm"], vals
    assert all("depth_loss" in r for r in log if r["event"] == "train")
    model, _ = load_model(tmp_path / "run" / "model.safetensors")
    assert model.cfg.depth_maps and scores["depth_front_cm"] == vals[-1]["depth_front_cm"]


def test_a_saved_model_scores_again_on_the_runs_own_validation_items(tiny_set, tiny_config, tmp_path):
    """validation_items rebuilds exactly the items a run validated on (its scans, sampling
    and seed), so the saved model scores there what the run logged; another seed draws
    other points."""
    import dataclasses

    cfg = _cfg(tiny_set, tmp_path / "run", steps=5, val_every=5, seed=3)
    train(cfg, model_config=dataclasses.replace(tiny_config(), depth_maps=True))
    log = _log(tmp_path / "run")
    model, _ = load_model(tmp_path / "run" / "model.safetensors")
    items = validation_items(tiny_set, model.cfg, cfg.sampling, log[0]["val_scans"], cfg.seed)
    scores = validate(model, items, torch.device("cpu"))
    logged = [r for r in log if r["event"] == "val"][-1]
    for k in ("iou", "precision", "recall", "depth_front_cm", "depth_back_cm"):
        assert scores[k] == pytest.approx(logged[k], abs=1e-4), k
    other = validation_items(tiny_set, model.cfg, cfg.sampling, log[0]["val_scans"], cfg.seed + 1)
    assert not torch.equal(other[0]["points"], items[0]["points"])


def test_init_weights_fine_tunes_and_grows_optional_parts(tiny_set, tiny_config, tmp_path):
    """--init-weights: a model without depth maps or facing starts one with them (as the
    same function), whatever its config's name, and one with depth maps grows facing;
    a part is never dropped, a narrower encoder widens into a wider one, and another
    architecture is refused."""
    import dataclasses

    plain = tiny_config()
    train(_cfg(tiny_set, tmp_path / "a", steps=2, val_every=2, checkpoint_every=2), model_config=plain)
    img, pts = torch.randn(1, 3, 64, 64), torch.rand(1, 200, 3) * 2 - 1
    src = tmp_path / "a" / "model.safetensors"
    for run, grown_cfg in (("b", dataclasses.replace(plain, name="tiny-with-depth", depth_maps=True)),
                           ("c", dataclasses.replace(plain, name="tiny-grown", depth_maps=True, facing=True))):
        # a vanishing rate: the one step leaves the weights where they started
        train(_cfg(tiny_set, tmp_path / run, steps=1, lr=1e-12, val_every=1, checkpoint_every=1, init_weights=src),
              model_config=grown_cfg)
        a, _ = load_model(src)
        b, _ = load_model(tmp_path / run / "model.safetensors")
        with torch.no_grad():
            torch.testing.assert_close(b.query(b.encode(img), pts), a.query(a.encode(img), pts), rtol=0, atol=1e-5)
    with_depth = tmp_path / "b" / "model.safetensors"
    train(_cfg(tiny_set, tmp_path / "d", steps=1, lr=1e-12, val_every=1, checkpoint_every=1, init_weights=with_depth),
          model_config=dataclasses.replace(plain, depth_maps=True, facing=True))
    a, _ = load_model(with_depth)
    b, _ = load_model(tmp_path / "d" / "model.safetensors")
    with torch.no_grad():
        ma, mb = a.encode(img), b.encode(img)
        torch.testing.assert_close(b.query(mb, pts), a.query(ma, pts), rtol=0, atol=1e-5)
        torch.testing.assert_close(b.depth_maps(mb)[-1], a.depth_maps(ma)[-1], rtol=0, atol=1e-5)
    with pytest.raises(InputError, match="another model config"):  # facing is not dropped
        train(_cfg(tiny_set, tmp_path / "e", steps=1, init_weights=tmp_path / "d" / "model.safetensors"),
              model_config=dataclasses.replace(plain, depth_maps=True))
    other = dataclasses.replace(plain, encoder=dataclasses.replace(plain.encoder, channels=64))
    with pytest.raises(InputError, match="another model config"):
        train(_cfg(tiny_set, tmp_path / "f", steps=1, init_weights=src), model_config=other)
    # --widen 2 (channels, stem and groups x 2) of the narrow model's config starts as that model
    (tmp_path / "plain.json").write_text(json.dumps(config_to_dict(plain)))
    train(_cfg(tiny_set, tmp_path / "g", steps=1, lr=1e-12, val_every=1, checkpoint_every=1, init_weights=src,
               model_config=tmp_path / "plain.json", widen=2))
    a, _ = load_model(src)
    b, _ = load_model(tmp_path / "g" / "model.safetensors")
    assert config_to_dict(b.cfg) == config_to_dict(dataclasses.replace(widened_config(plain, 2), name="tiny-x2"))
    with torch.no_grad():
        torch.testing.assert_close(b.query(b.encode(img), pts), a.query(a.encode(img), pts), rtol=0, atol=1e-5)


def test_depth_quantiles_split_one_map_and_report_their_coverage(tiny_set, tiny_config, tmp_path):
    """--depth-quantiles with --init-weights of a one-map model starts as that model;
    validation reports, per quantile, the share of true depths below its maps (all
    maps equal at the start, so the same share for every quantile), and training parts
    the maps in quantile order."""
    import dataclasses

    one = dataclasses.replace(tiny_config(), depth_maps=True)
    train(_cfg(tiny_set, tmp_path / "a", steps=2, val_every=2, checkpoint_every=2), model_config=one)
    src = tmp_path / "a" / "model.safetensors"
    (tmp_path / "one.json").write_text(json.dumps(config_to_dict(one)))
    q = (0.1, 0.5, 0.9)
    kw = dict(val_every=1, checkpoint_every=1, init_weights=src, model_config=tmp_path / "one.json", depth_quantiles=q)
    train(_cfg(tiny_set, tmp_path / "b", steps=1, lr=1e-12, **kw))
    a, _ = load_model(src)
    b, _ = load_model(tmp_path / "b" / "model.safetensors")
    assert b.cfg.depth_quantiles == q
    img, pts = torch.randn(1, 3, 64, 64), torch.rand(1, 200, 3) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(b.query(b.encode(img), pts), a.query(a.encode(img), pts), rtol=0, atol=1e-5)
    val = [r for r in _log(tmp_path / "b") if r["event"] == "val"][-1]
    shares = [val[f"depth_below_q{x:g}"] for x in q]
    assert 0 < shares[0] < 1 and shares[1] == pytest.approx(shares[0], abs=1e-3) == shares[2]
    train(_cfg(tiny_set, tmp_path / "c", steps=60, lr=2e-3, **kw))
    val = [r for r in _log(tmp_path / "c") if r["event"] == "val"][-1]
    shares = [val[f"depth_below_q{x:g}"] for x in q]
    assert shares[0] < shares[1] < shares[2], shares
    with pytest.raises(InputError, match="depth_quantiles"):
        train(_cfg(tiny_set, tmp_path / "d", steps=1, depth_quantiles=(0.9, 0.1)), model_config=None)


def test_grown_parts_learn_at_their_own_rate_and_resume_with_it(tiny_set, tiny_config, tmp_path):
    """--grown-lr-scale: Adam's first step moves every weight by about the rate, so the
    grown facing head moves by about scale x rate and the rest by about the rate; a
    run stopped and resumed keeps the groups and ends where the uninterrupted one does."""
    import dataclasses

    plain = dataclasses.replace(tiny_config(), depth_maps=True)
    train(_cfg(tiny_set, tmp_path / "a", steps=1, val_every=1, checkpoint_every=1), model_config=plain)
    src = tmp_path / "a" / "model.safetensors"
    grown_cfg = dataclasses.replace(plain, facing=True)
    kw = dict(steps=2, lr=1e-4, grown_lr_scale=100.0, val_every=1, checkpoint_every=1, init_weights=src,
              lr_decay_at=(0.99,))
    train(_cfg(tiny_set, tmp_path / "b", stop_after=1, **kw), model_config=grown_cfg)
    a, _ = load_model(src)
    b, _ = load_model(tmp_path / "b" / "model.safetensors")
    moved = (b.encoder.stem[0].weight - a.encoder.stem[0].weight).abs().max().item()
    assert 0.5e-4 < moved < 1.5e-4
    state = load_training_state(tmp_path / "b" / "checkpoint.pt")
    groups = state["optimizer"]["param_groups"]
    assert [g["lr_scale"] for g in groups] == [1.0, 100.0] and groups[1]["grown_parts"] == ["facing_head."]
    torch.manual_seed(0)  # the run's seed: the facing head as it was initialised there
    start = build_model(grown_cfg).facing_head
    grown_moved = (b.facing_head.out.weight - start.out.weight).abs().max().item()
    assert 0.5e-2 < grown_moved < 1.5e-2
    train(_cfg(tiny_set, tmp_path / "b", resume=True, **kw), model_config=grown_cfg)
    train(_cfg(tiny_set, tmp_path / "c", **kw), model_config=grown_cfg)
    resumed = load_training_state(tmp_path / "b" / "checkpoint.pt")["model"]
    full = load_training_state(tmp_path / "c" / "checkpoint.pt")["model"]
    for k in full:
        torch.testing.assert_close(resumed[k], full[k], rtol=1e-5, atol=1e-6)


def test_facing_warm_up_fits_the_grown_head_before_training(tiny_set, tiny_config, tmp_path):
    """--facing-warmup-views: a grown facing head is first fitted alone (the rest of the
    model untouched), and the log says how far its validation error fell."""
    import dataclasses

    plain = tiny_config()
    train(_cfg(tiny_set, tmp_path / "a", steps=1, val_every=1, checkpoint_every=1), model_config=plain)
    src = tmp_path / "a" / "model.safetensors"
    grown = dataclasses.replace(plain, facing=True)
    train(_cfg(tiny_set, tmp_path / "b", steps=1, lr=1e-12, grown_lr_scale=1e10, val_every=1, checkpoint_every=1,
               init_weights=src, facing_warmup_views=4, facing_warmup_steps=200), model_config=grown)
    warm = [r for r in _log(tmp_path / "b") if r["event"] == "facing_warmup"]
    assert len(warm) == 1 and warm[0]["views"] == 4
    assert warm[0]["facing_deg_after"] < 0.5 * warm[0]["facing_deg_before"], warm
    a, _ = load_model(src)
    b, _ = load_model(tmp_path / "b" / "model.safetensors")
    img, pts = torch.randn(1, 3, 64, 64), torch.rand(1, 100, 3) * 2 - 1
    with torch.no_grad():  # the occupancy does not use the facing yet, and the encoder did not move
        torch.testing.assert_close(b.query(b.encode(img), pts), a.query(a.encode(img), pts), rtol=0, atol=1e-5)


def test_facing_trains_and_is_validated(tiny_set, tiny_config, tmp_path):
    """A model with facing trains it with the occupancy loss, logs its loss, and its
    validated facing error falls as it overfits the set's views."""
    import dataclasses

    torch.manual_seed(0)
    cfg = dataclasses.replace(tiny_config(), facing=True)
    train(_cfg(tiny_set, tmp_path / "run", steps=150, val_every=10, log_every=10), model_config=cfg)
    log = _log(tmp_path / "run")
    vals = [r for r in log if r["event"] == "val"]
    assert vals[-1]["facing_deg"] < min(10.0, 0.5 * vals[0]["facing_deg"]), vals
    assert all("facing_loss" in r for r in log if r["event"] == "train")


def test_resume_continues_the_same_run(tiny_set, tiny_config, tmp_path):
    cfg = _cfg(tiny_set, tmp_path / "run", steps=6, val_every=3, checkpoint_every=3, log_every=1)
    train(cfg, model_config=tiny_config())
    full = load_training_state(tmp_path / "run" / "checkpoint.pt")["model"]
    # the same run stopped after 3 steps, then resumed
    part = _cfg(tiny_set, tmp_path / "run2", steps=6, val_every=3, checkpoint_every=3, log_every=1, stop_after=3)
    train(part, model_config=tiny_config())
    assert load_training_state(tmp_path / "run2" / "checkpoint.pt")["step"] == 3
    with pytest.raises(InputError, match="holds files already"):
        train(_cfg(tiny_set, tmp_path / "run2", steps=6), model_config=tiny_config())
    part.stop_after, part.resume = None, True
    train(part, model_config=tiny_config())
    resumed = load_training_state(tmp_path / "run2" / "checkpoint.pt")
    assert resumed["step"] == 6
    for k in full:
        torch.testing.assert_close(resumed["model"][k], full[k], rtol=1e-5, atol=1e-6)


def test_two_process_ddp_with_gloo(tiny_set, tiny_config, tmp_path):
    cfg_file = tmp_path / "tiny.json"
    cfg_file.write_text(json.dumps(config_to_dict(tiny_config())))
    run = tmp_path / "ddp"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "pifu.train", str(tiny_set), "-o", str(run), "--model-config", str(cfg_file),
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


# ------------------------------------------------------------------ checkpoints


class _RunsCode:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_checkpoint_crafted_to_run_code_is_refused(tmp_path):
    evil = tmp_path / "checkpoint.pt"
    torch.save({"format": "recon-pifu-model/1", "payload": _RunsCode()}, evil)
    # plain pickle would run it; torch.load(weights_only=True) must not
    with pytest.raises(InputError, match="refused"):
        load_training_state(evil)
    # a pickle handed over as a model file is not a safetensors file either
    fake = tmp_path / "model.safetensors"
    fake.write_bytes(pickle.dumps(_RunsCode()))
    with pytest.raises(InputError, match="not a readable safetensors"):
        load_model(fake)


def test_corrupt_and_mismatched_checkpoints(tmp_path, tiny_config):
    cfg = tiny_config()
    path = save_model(tmp_path / "m.safetensors", build_model(cfg), cfg, {"step": 1})
    assert read_model_info(path)[0] == cfg
    (tmp_path / "cut.safetensors").write_bytes(path.read_bytes()[:100])
    with pytest.raises(InputError, match="not a readable safetensors"):
        load_model(tmp_path / "cut.safetensors")
    # weights of one config under the config of another
    from safetensors.torch import load_file, save_file

    other = named_config("small")
    save_file(load_file(str(path)), str(tmp_path / "mix.safetensors"),
              metadata={"format": "recon-pifu-model/1", "config": json.dumps(config_to_dict(other)), "info": "{}"})
    with pytest.raises(InputError, match="do not match the model"):
        load_model(tmp_path / "mix.safetensors")
    # a config from another version of the code
    data = config_to_dict(cfg)
    data["head"]["dropout"] = 0.1
    save_file(load_file(str(path)), str(tmp_path / "new.safetensors"),
              metadata={"format": "recon-pifu-model/1", "config": json.dumps(data), "info": "{}"})
    with pytest.raises(InputError, match="does not match this version of the code"):
        load_model(tmp_path / "new.safetensors")


def test_validation_scans_by_name_stay_put_when_scans_are_added(tiny_set, tmp_path):
    """--val-scan-names holds out those scans, wherever they sort; --val-scans the last
    ones by name; unknown names and holding out every scan are refused."""
    from pifu.train import _split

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
