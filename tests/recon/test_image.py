"""Images in (recon.image): RGB+mask, RGBA, plain RGB via GrabCut, grayscale, 16-bit,
too large, bad files."""

import cv2
import numpy as np
import pytest

from recon.errors import InputError
from recon.image import load_subject
from recon.segment import grabcut_mask


def test_mask_sources(tmp_path, person_image, write_image):
    img, mask = person_image()
    write_image(tmp_path / "rgb.png", img)
    write_image(tmp_path / "mask.png", mask.astype(np.uint8) * 255)
    a = load_subject(tmp_path / "rgb.png", tmp_path / "mask.png")
    assert a.mask_source == "file" and (a.mask == mask).all()
    rgba = np.concatenate([img, mask[..., None].astype(np.uint8) * 255], 2)
    b = load_subject(write_image(tmp_path / "rgba.png", rgba))
    assert b.mask_source == "alpha" and (b.mask == mask).all()
    np.testing.assert_allclose(b.rgb, a.rgb)
    c = load_subject(tmp_path / "rgb.png")  # no mask: GrabCut
    assert c.mask_source == "grabcut" and any("GrabCut seeded by the smooth backdrop" in n for n in c.notes)
    assert c.segmentation["seed"] == "smooth backdrop" and a.segmentation is None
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


def test_grayscale_and_16_bit_images(tmp_path, person_image, write_image):
    img16, mask = person_image(dtype=np.uint16)
    x = load_subject(write_image(tmp_path / "deep.png", img16), write_image(tmp_path / "m.png", mask.astype(np.uint8) * 255))
    img8, _ = person_image()
    y = load_subject(write_image(tmp_path / "rgb.png", img8), tmp_path / "m.png")
    np.testing.assert_allclose(x.rgb, y.rgb, atol=1 / 255)  # 16-bit scaled to [0, 1] like 8-bit
    g = load_subject(write_image(tmp_path / "grey.png", person_image(channels=1)[0]), tmp_path / "m.png")
    assert g.rgb.shape == (120, 90, 3) and np.allclose(g.rgb[..., 0], g.rgb[..., 2])


def test_bad_images_and_masks_are_named(tmp_path, person_image, write_image):
    img, mask = person_image()
    write_image(tmp_path / "rgb.png", img)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(InputError, match=r"broken.png: not a readable image"):
        load_subject(tmp_path / "broken.png")
    with pytest.raises(InputError, match="no such file"):
        load_subject(tmp_path / "missing.png")
    write_image(tmp_path / "small_mask.png", np.full((60, 45), 255, np.uint8))
    with pytest.raises(InputError, match=r"expected the image's size 90x120, got 45x60"):
        load_subject(tmp_path / "rgb.png", tmp_path / "small_mask.png")
    write_image(tmp_path / "empty_mask.png", np.zeros((120, 90), np.uint8))
    with pytest.raises(InputError, match="no person found"):
        load_subject(tmp_path / "rgb.png", tmp_path / "empty_mask.png")


def test_too_large_image_is_downscaled_with_a_note(tmp_path, person_image, write_image):
    img, mask = person_image(h=400, w=300)
    write_image(tmp_path / "big.png", img)
    write_image(tmp_path / "big_mask.png", mask.astype(np.uint8) * 255)
    with pytest.warns(UserWarning, match="downscaled"):
        s = load_subject(tmp_path / "big.png", tmp_path / "big_mask.png", max_side=200)
    assert s.rgb.shape[:2] == (200, 150) and s.mask.shape == (200, 150) and s.original_size == (300, 400)


