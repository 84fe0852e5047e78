"""The learned person segmenter: its photo-sized inference (resize, pad, crop back), the
augmentation's geometry, a tiny training run, model files, and its use by digitize."""

import json

import numpy as np
import pytest
import torch

from pifu.segmenter import (NetSegmentation, PersonSegmenter, SegmenterConfig, load_segmenter, mask_iou,
                            save_segmenter, segment_with, segmentation_loss)
from recon.errors import InputError


class _RedIsPerson(PersonSegmenter):
    """A stand-in whose logits say "person" where the input's red channel is high: what
    segment_with returns must then be that region of the photo, whatever its size."""

    def forward(self, image):
        super().forward(image)  # the shape checks of the real network
        return 20 * image[:, :1]


def test_segment_with_maps_the_network_back_onto_the_photo():
    net = _RedIsPerson(SegmenterConfig(base_channels=2, levels=2, head_channels=2, input_side=64)).eval()
    h, w = 170, 301  # not square, not a multiple of the stride, larger than the input side
    rgb = np.zeros((h, w, 3), np.float32)
    rgb[30:150, 100:180, 0] = 1.0  # the person
    rgb[60:70, 130:140, 0] = 0.0  # a hole inside it: filled
    rgb[5:12, 5:12, 0] = 1.0  # a speck: not the largest component
    seg = segment_with(net, rgb)
    truth = np.zeros((h, w), bool)
    truth[30:150, 100:180] = True
    assert seg.mask.shape == (h, w) and seg.probability.shape == (h, w)
    assert mask_iou(seg.mask, truth) > 0.97  # the boundary lands within a pixel or two of the photo's
    assert not seg.mask[5:12, 5:12].any() and seg.mask[60:70, 130:140].all()
    assert seg.components == 2 and 0 <= seg.uncertain_share < 0.1
    assert "likely reliable" in seg.confidence() and seg.record()["segmenter"] == "learned"
    empty = segment_with(net, np.zeros((40, 50, 3), np.float32))
    assert not empty.mask.any() and "found no person" in empty.confidence()
    with pytest.raises(InputError, match=r"expected an \(H, W, 3\) image"):
        segment_with(net, np.zeros((40, 50), np.float32))
    with pytest.raises(ValueError, match="divisible by 8"):
        net(torch.zeros(1, 3, 30, 32))


def test_the_loss_is_lowest_on_the_target_and_the_iou_is_exact():
    target = torch.zeros(2, 16, 16, dtype=torch.bool)
    target[:, 4:12, 6:10] = True
    right = torch.where(target, 10.0, -10.0)[:, None]
    wrong = -right
    assert float(segmentation_loss(right, target)[0]) < 0.01 < float(segmentation_loss(wrong, target)[0])
    a, b = np.zeros((4, 4), bool), np.zeros((4, 4), bool)
    a[:2], b[1:3] = True, True
    assert mask_iou(a, b) == pytest.approx(4 / 12) and mask_iou(a, a) == 1.0 and mask_iou(~a & a, ~a & a) == 1.0


def test_augmentation_moves_image_and_mask_together():
    from pifu.segmenter_training import SegmenterAugment, augment_view

    s = 64
    mask = np.zeros((s, s), bool)
    mask[10:50, 20:36] = True
    mask[40:50, 36:44] = True  # asymmetric, so a mirror shows
    rgb = np.repeat(mask[..., None], 3, 2).astype(np.float32)
    geometric = SegmenterAugment(exposure=0, white_balance=0, blur_chance=0, noise_sigma=0)
    moved = 0
    for seed in range(6):
        img, m = augment_view(rgb, mask, geometric, np.random.default_rng(seed))
        assert img.shape == (s, s, 3) and m.shape == (s, s) and m.dtype == bool
        # contrast and gamma keep the order of 0 and 1: the bright pixels are the mask
        assert mask_iou(img[..., 0] > img[..., 0].mean(), m) > 0.9
        moved += mask_iou(m, mask) < 0.9
    assert moved >= 3
    photo, _ = augment_view(rgb, mask, SegmenterAugment(), np.random.default_rng(0))
    assert 0 <= photo.min() and photo.max() <= 1


def test_a_tiny_run_learns_to_segment_and_its_file_round_trips(tiny_set, tmp_path):
    from pifu.segmenter_training import SegmenterTrainConfig, train
    from recon.cli import main
    from recon.train import TrainerConfig

    run = tmp_path / "run"
    cfg = SegmenterTrainConfig(data=tiny_set, trainer=TrainerConfig(output=run, steps=80, batch_size=2, log_every=10,
                                                                    val_every=20, checkpoint_every=80, progress=False,
                                                                    threads=2),
                               image_size=128, base_channels=4, levels=3, lr=3e-3, val_scans=0)
    train(cfg)
    log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    vals = [r for r in log if r["event"] == "val"]
    assert vals[-1]["mask_iou"] > 0.8 and vals[-1]["mask_iou"] >= vals[0]["mask_iou"]
    # the benchmark scores the same views by the same measure as the validation
    assert main(["bench", "segment", "--views", str(tiny_set), "--image-resolution", "128", "--scans", "1",
                 "--segmenters", "learned", "grabcut", "--segmenter-weights", str(run / "model.safetensors"),
                 "--output-dir", str(tmp_path / "bench")]) == 0
    bench = json.loads((tmp_path / "bench" / "bench_segment.json").read_text())
    assert bench["images"] == 4 and set(bench["summary"]) == {"learned", "grabcut"}
    assert bench["summary"]["learned"]["mask_iou"]["mean"] == pytest.approx(vals[-1]["mask_iou"], rel=1e-6)
    assert bench["summary"]["grabcut"]["made_by"] == {"grabcut": 4}
    assert main(["bench", "segment", "--views", str(tiny_set), "--segmenters", "magic", "--output-dir",
                 str(tmp_path / "b2")]) == 2
    net, info = load_segmenter(run / "model.safetensors")
    assert info["step"] == 80 and net.cfg.input_side == 128 and not net.training
    copy = save_segmenter(tmp_path / "copy.safetensors", net, {"note": 1})
    again, info2 = load_segmenter(copy)
    assert info2 == {"note": 1}
    for a, b in zip(net.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)
    (tmp_path / "bad.safetensors").write_bytes(b"not a model")
    with pytest.raises(InputError, match="segmenter .*bad.safetensors: not a readable safetensors model file"):
        load_segmenter(tmp_path / "bad.safetensors")
    with pytest.raises(InputError, match="expected format 'recon-person-segmenter/1'"):
        load_segmenter(_other(tmp_path))
    assert main(["train", "segmenter", str(tiny_set), "-o", str(tmp_path / "r2"), "--image-size", "128",
                 "--levels", "7", "--steps", "1", "--val-scans", "0"]) == 2  # 128 is not a multiple of 2 ** 8


def _other(tmp_path):
    """A model file of another kind (a normal net)."""
    from pifu.normals import NormalNet, NormalNetConfig
    from pifu.normals_training import save_normal_net

    return save_normal_net(tmp_path / "normals.safetensors", NormalNet(NormalNetConfig(base_channels=2)))


def test_load_subject_reports_a_learned_segmentation(tmp_path, person_image, write_image):
    from recon.image import load_subject

    def stub(rgb):
        m = np.zeros(rgb.shape[:2], bool)
        m[10:100, 20:70] = True
        return NetSegmentation(m, m.astype(np.float32), 0.01, 1)

    path = write_image(tmp_path / "p.png", person_image()[0])
    loaded = load_subject(path, segment=stub)
    assert loaded.mask_source == "segmenter" and loaded.segmentation["uncertain_share"] == 0.01
    assert (loaded.mask[10:100, 20:70]).all() and loaded.mask.sum() == 90 * 50
    assert any("learned person segmenter" in n and "likely reliable" in n for n in loaded.notes)


def test_the_shipped_segmenter_finds_the_example_person(tmp_path, capsys):
    """Digitizing the example photo without its mask: the shipped segmenter's mask (saved
    with --save-mask) is the example's true mask, and the note names it."""
    from pathlib import Path

    from pifu.segmenter import SHIPPED_SEGMENTER
    from recon.cli import main
    from recon.image import read_mask

    example = Path(__file__).parents[2] / "examples" / "digitize"
    assert SHIPPED_SEGMENTER.is_file() and SHIPPED_SEGMENTER.stat().st_size < 10 * 2**20
    used = tmp_path / "used.png"
    assert main(["digitize", str(example / "rgb.png"), "-o", str(tmp_path / "m.ply"), "--save-mask", str(used),
                 "--segmenter", "learned", "--resolution", "32", "--no-colors"]) == 0
    assert "learned person segmenter" in capsys.readouterr().err
    gt = read_mask(example / "mask.png", (512, 512))
    assert mask_iou(read_mask(used, gt.shape), gt) > 0.95


def test_auto_keeps_grabcut_where_the_learned_mask_agrees_and_the_learned_one_elsewhere(monkeypatch):
    import pifu.segmenter
    import recon.segment
    from pifu.digitize import segmenter_of
    from recon.segment import Segmentation

    net = _RedIsPerson(SegmenterConfig(base_channels=2, levels=2, head_channels=2, input_side=64)).eval()
    monkeypatch.setattr(pifu.segmenter, "shipped_segmenter", lambda path=None: net)
    rgb = np.zeros((120, 90, 3), np.float32)
    rgb[20:100, 30:60, 0] = 1.0
    truth = rgb[..., 0] > 0.5
    cut = truth.copy()
    cut[20:24] = False  # GrabCut's mask: nearly the learned one, its own edges
    monkeypatch.setattr(recon.segment, "segment_person", lambda image: Segmentation(cut.copy(), "frame colours", 0.1, 0.06))
    seg = segmenter_of("auto")(rgb)
    assert seg.source == "grabcut" and (seg.mask == cut).all() and "agrees" in seg.describe()
    assert seg.record()["chosen_by"].startswith("which the learned")
    clutter = np.zeros_like(truth)
    clutter[:, :20] = True  # GrabCut took a strip of clutter for the person
    monkeypatch.setattr(recon.segment, "segment_person", lambda image: Segmentation(clutter.copy(), "frame colours", 0.1, 0.06))
    seg = segmenter_of("auto")(rgb)
    assert seg.source == "segmenter" and mask_iou(seg.mask, truth) > 0.95 and "disagrees" in seg.describe()
    assert segmenter_of("grabcut") is recon.segment.segment_person
    with pytest.raises(InputError, match="segmenter: expected one of"):
        segmenter_of("magic")
    with pytest.raises(InputError, match="GrabCut has no weights"):
        segmenter_of("grabcut", "w.safetensors")
