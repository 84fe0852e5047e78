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
    s = load_subject(tmp_path / "big.png", tmp_path / "big_mask.png", max_side=200)
    assert s.rgb.shape[:2] == (200, 150) and s.mask.shape == (200, 150) and s.original_size == (300, 400)
    assert s.downscale == 2 and sum("downscaled to 150x200" in n for n in s.notes) == 1
    ref = cv2.resize(mask.astype(np.float32), (150, 200), interpolation=cv2.INTER_AREA) > 0.5
    assert (s.mask == ref).all()


def test_large_jpeg_is_reduced_while_decoding(tmp_path, person_image):
    """libjpeg's 1/2^k decoding, then the area resize: the same picture as decoding at full
    size and resizing, up to JPEG's own error."""
    img, mask = person_image(h=800, w=600)
    cv2.imwrite(str(tmp_path / "big.jpg"), img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    s = load_subject(tmp_path / "big.jpg", mask, max_side=180)
    assert s.rgb.shape[:2] == (180, 135) and s.downscale == pytest.approx(800 / 180) and s.original_size == (600, 800)
    full = cv2.imread(str(tmp_path / "big.jpg"))[..., ::-1].astype(np.float32) / 255
    ref = cv2.resize(full, (135, 180), interpolation=cv2.INTER_AREA)
    assert np.abs(s.rgb - ref).mean() < 0.02


def _png_claiming(width: int, height: int) -> bytes:
    """A tiny valid-looking PNG whose header claims ``width x height`` (a decompression bomb's header)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 16)) + chunk(b"IEND", b"")


def test_oversized_images_are_refused_from_their_header(tmp_path, person_image, write_image):
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png_claiming(60000, 60000))
    assert len(bomb.read_bytes()) < 100
    with pytest.raises(InputError, match=r"bomb.png: its header claims 60000x60000 = 3600 MP, more than the limit of 100 MP"):
        load_subject(bomb)
    img, mask = person_image()
    write_image(tmp_path / "rgb.png", img)
    write_image(tmp_path / "mask.png", mask.astype(np.uint8) * 255)
    with pytest.raises(InputError, match=r"rgb.png: its header claims 90x120.*--max-image-pixels"):
        load_subject(tmp_path / "rgb.png", tmp_path / "mask.png", max_pixels=5000)
    assert load_subject(tmp_path / "rgb.png", tmp_path / "mask.png", max_pixels=90 * 120).rgb.shape == (120, 90, 3)
    # past Pillow's own bomb limit too, without its exception escaping
    with pytest.raises(InputError, match="its header claims"):
        load_subject(bomb, max_pixels=10**9)


def test_opaque_alpha_is_not_a_matte(tmp_path, person_image, write_image):
    img, mask = person_image()
    rgba = np.concatenate([img, np.full(mask.shape + (1,), 255, np.uint8)], 2)
    rgba[0, 0, 3] = 0  # a stray transparent pixel: still not a matte
    s = load_subject(write_image(tmp_path / "opaque.png", rgba))
    assert s.mask_source == "grabcut" and any("not a matte" in n for n in s.notes)
    assert (s.mask & mask).sum() / (s.mask | mask).sum() > 0.8  # the person, not the whole frame


def test_too_small_subject_is_refused(tmp_path, person_image, write_image):
    write_image(tmp_path / "dot.png", np.full((1, 1, 3), 200, np.uint8))
    write_image(tmp_path / "dot_mask.png", np.full((1, 1), 255, np.uint8))
    with pytest.raises(InputError, match=r"subject too small: mask .*dot_mask.png spans 1x1 px, under the minimum of 32"):
        load_subject(tmp_path / "dot.png", tmp_path / "dot_mask.png")
    img, mask = person_image()
    small = np.zeros_like(mask)
    small[50:60, 40:45] = True
    with pytest.raises(InputError, match="spans 5x10 px"):
        load_subject(write_image(tmp_path / "rgb.png", img), small)
